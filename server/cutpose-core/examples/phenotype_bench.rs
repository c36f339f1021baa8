//! Phase-correlation registration alone (pipeline P5): time per pair at the FFT sizes a
//! row meets — the example row's vertical (320×45) and column (200×676) overlaps, and a
//! seed-size 720×1280 camera at the default registration scale ½ (640×360 images; columns
//! of three with ~150 px vertical overlaps; 40 cm stops at ~1/3 of the width).
//!
//! `cargo run --release -p cutpose-core --example phenotype_bench`

use std::time::Instant;

use cutpose_core::phenotype::register::{GrayF32, Offset, PhaseCorrelator};

/// A smooth texture so the correlation has a peak to find.
fn texture(w: usize, h: usize) -> GrayF32 {
    let mut img = GrayF32::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f32, y as f32);
            img.data[y * w + x] = 0.5
                + 0.2 * (fx * 0.11 + (fy * 0.07).sin() * 3.0).sin()
                + 0.2 * (fy * 0.13 + (fx * 0.05).cos() * 2.0).cos()
                + 0.1 * ((fx * 0.37).sin() * (fy * 0.29).cos());
        }
    }
    img
}

fn crop(img: &GrayF32, x0: usize, y0: usize, w: usize, h: usize) -> GrayF32 {
    let mut out = GrayF32::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            out.data[y * w + x] = img.at(x0 + x, y0 + y);
        }
    }
    out
}

fn main() {
    // (label, image w, h, true shift x, y) — the overlap is (w − |dx|) × (h − |dy|).
    let cases = [
        ("example row, vertical pair", 320, 256, 2, 211),
        ("example row, column pair", 320, 676, 120, 0),
        ("720x1280 at scale 1/2, vertical pair", 640, 360, 3, 210),
        ("720x1280 at scale 1/2, column pair", 640, 780, 213, 1),
    ];
    let mut pc = PhaseCorrelator::new();
    println!("| pair | overlap (FFT size) | ms per pair | error px |");
    println!("|---|---|---|---|");
    for (label, w, h, dx, dy) in cases {
        let world = texture(w + dx + 8, h + dy + 8);
        let target = crop(&world, 4, 4, w, h);
        let moving = crop(&world, 4 + dx, 4 + dy, w, h);
        let predicted = Offset { dx: dx as f64 + 6.0, dy: dy as f64 - 4.0 };
        let r = pc.register(&target, &moving, predicted, (16, 16)).expect("registers");
        let n = 20;
        let start = Instant::now();
        for _ in 0..n {
            std::hint::black_box(pc.register(&target, &moving, predicted, (16, 16)).expect("registers"));
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 / f64::from(n);
        let err = (r.offset.dx - dx as f64).hypot(r.offset.dy - dy as f64);
        println!("| {label} | {}×{} | {ms:.2} | {err:.2} |", r.fft_size.0, r.fft_size.1);
    }
}
