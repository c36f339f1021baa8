//! Time of the two preprocessing steps of one 640×480 tomato frame: the 640×640 letterbox
//! (scale 1: a conversion) and four 256×192 RTMPose crops, and a 416×416 letterbox of the
//! same frame (a real resize), min and median of 200 runs each (`cargo run --release -p
//! cutpose-core --example preprocess_bench`).

use std::time::Instant;

use cutpose_core::formats::Preprocessing;
use cutpose_core::preprocess::{Crop, Placement, place_into};
use image::RgbImage;

/// Min and median, ms.
fn median_ms(mut f: impl FnMut(), n: usize) -> (f64, f64) {
    let mut t: Vec<f64> = (0..n)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[0], t[n / 2])
}

fn main() {
    let img = RgbImage::from_fn(640, 480, |x, y| {
        image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x ^ y) % 239) as u8])
    });
    let p = Placement::letterbox(640, 480, 640, 640);
    let mut out = vec![0.0f32; 3 * 640 * 640];
    let letterbox =
        median_ms(|| place_into(&img, &p, 640, 640, 114.0, Preprocessing::UltralyticsRgb, &mut out), 200);
    let p416 = Placement::letterbox(640, 480, 416, 416);
    let mut out416 = vec![0.0f32; 3 * 416 * 416];
    let small = median_ms(
        || place_into(&img, &p416, 416, 416, 114.0, Preprocessing::UltralyticsRgb, &mut out416),
        200,
    );
    let crops: Vec<Crop> = (0..4)
        .map(|i| {
            Crop::from_box(
                60.0 + 144.0 * f64::from(i),
                160.0,
                180.0 + 144.0 * f64::from(i),
                400.0,
                1.25,
                192,
                256,
            )
        })
        .collect();
    let mut buf = vec![0.0f32; 3 * 256 * 192];
    let warp = median_ms(
        || {
            for c in &crops {
                c.warp_into(&img, 192, 256, Preprocessing::ImagenetRgb, &mut buf);
            }
        },
        200,
    );
    for (name, (min, med)) in [
        ("letterbox 640x480 -> 640x640", letterbox),
        ("letterbox 640x480 -> 416x416", small),
        ("4 crops 256x192 (one thread)", warp),
    ] {
        println!("{name:<32} min {min:.3} ms, median {med:.3} ms");
    }
}
