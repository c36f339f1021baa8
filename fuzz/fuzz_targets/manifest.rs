//! `manifest.toml`: both parsers (`Manifest::parse`, which stops at the first problem,
//! and `parse_report`, which goes on for `models check`) on any text, and the messages of
//! what they refuse. Never a panic.
#![no_main]

use cutpose_engine::manifest::{Manifest, parse_report};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Err(e) = Manifest::parse(text) {
        assert!(!e.to_string().is_empty());
    }
    match parse_report(text) {
        Ok(r) => {
            for (label, entry) in &r.models {
                if let Err(e) = entry {
                    assert!(e.to_string().contains(label.as_str()), "'{e}' does not name {label}");
                }
            }
        }
        Err(e) => assert!(!e.to_string().is_empty()),
    }
});
