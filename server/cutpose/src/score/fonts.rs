//! The one font that charts and annotated images write their text with.
//!
//! Why ab_glyph and a font file rather than plotters' `ttf` feature: `ttf` goes through
//! font-kit to the system's fontconfig and freetype, which must then be present at build
//! time (`-dev` packages) and at run time (shared libraries) on every machine the binary
//! runs on, scoring or not. ab_glyph is a pure-Rust rasteriser (one small crate family,
//! shared with `imageproc`'s text drawing); all it needs is the bytes of a TrueType file.
//!
//! Which file: `--font` (`CUTPOSE_FONT`) when given, else the first of [`CANDIDATES`] that
//! exists (DejaVu Sans, which Debian's `fonts-dejavu-core` installs). When none is found,
//! or the file is not a font, charts and images are still drawn, without text, and one
//! line on stderr says so.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ab_glyph::FontRef;

/// Font files tried in order when no font is given (Debian/Ubuntu, Arch, Fedora paths).
pub const CANDIDATES: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// The family name the font is registered under for plotters.
pub const PLOT_FAMILY: &str = "sans-serif";

/// The loaded font: its bytes live for the whole process (plotters wants `&'static`).
struct Loaded {
    font: FontRef<'static>,
    bytes: &'static [u8],
}

static FONT: OnceLock<Option<Loaded>> = OnceLock::new();
static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
static PLOTTERS: OnceLock<bool> = OnceLock::new();

fn load(explicit: Option<&Path>) -> Option<Loaded> {
    let tried: Vec<PathBuf> = match explicit {
        Some(p) => vec![p.to_path_buf()],
        None => CANDIDATES.iter().map(PathBuf::from).collect(),
    };
    let found = tried.iter().find_map(|p| std::fs::read(p).ok().map(|b| (p, b)));
    let Some((path, bytes)) = found else {
        let list: Vec<String> = tried.iter().map(|p| p.display().to_string()).collect();
        eprintln!(
            "no font found (tried {}; give one with --font): plots and images are drawn without text",
            list.join(", ")
        );
        return None;
    };
    let bytes: &'static [u8] = BYTES.get_or_init(|| bytes).as_slice();
    match FontRef::try_from_slice(bytes) {
        Ok(font) => Some(Loaded { font, bytes }),
        Err(e) => {
            eprintln!(
                "{} is not a usable font ({e}): plots and images are drawn without text",
                path.display()
            );
            None
        }
    }
}

/// Chooses the font (the first call wins; later calls are ignored). Calling it is optional:
/// [`font`] falls back to the candidates.
pub fn init(explicit: Option<&Path>) {
    FONT.get_or_init(|| load(explicit));
}

/// The font, or `None` when text is to be left out.
pub fn font() -> Option<&'static FontRef<'static>> {
    FONT.get_or_init(|| load(None)).as_ref().map(|l| &l.font)
}

/// Whether plotters can draw text: registers the font as [`PLOT_FAMILY`] on first use.
pub fn plot_text() -> bool {
    *PLOTTERS.get_or_init(|| {
        FONT.get_or_init(|| load(None)).as_ref().is_some_and(|l| {
            plotters::style::register_font(PLOT_FAMILY, plotters::style::FontStyle::Normal, l.bytes).is_ok()
        })
    })
}
