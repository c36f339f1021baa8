//! PNG decoders side by side on one colour and one 16-bit depth PNG: `image` (what the
//! server used first), the `png` crate on its own (the decoder `image` wraps, fdeflate
//! inflate, without `image`'s copy into a `DynamicImage` and out of it) and `zune-png`.
//!
//! `cargo run --release -p cutpose --example png_bench -- DIR [ROUNDS]` with `DIR/rgb.png`
//! and `DIR/depth.png` (scripts/bench_load's noisy frame, or `examples/frame/`). Each
//! round decodes both images with every decoder in turn (A/B/C alternated, so that they
//! share the machine's state); medians over the rounds. Every decoder's pixels are
//! checked equal to `image`'s first.

use std::io::Cursor;
use std::time::Instant;

/// The server's allocator (`src/main.rs`), so that allocation costs are the server's.
#[global_allocator]
static GLOBAL: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// `image`: the whole decode as `image::load_from_memory` gives it, 8-bit RGB or u16 grey.
fn with_image(bytes: &[u8]) -> Vec<u16> {
    let img = image::load_from_memory(bytes).expect("image decodes");
    match img {
        image::DynamicImage::ImageLuma16(g) => g.into_raw(),
        other => other.into_rgb8().into_raw().into_iter().map(u16::from).collect(),
    }
}

/// The `png` crate alone.
fn with_png(bytes: &[u8]) -> Vec<u16> {
    png_decode(bytes, false)
}

/// The `png` crate alone, chunk CRCs not checked (Adler-32 is skipped by default).
fn with_png_unchecked(bytes: &[u8]) -> Vec<u16> {
    png_decode(bytes, true)
}

fn png_decode(bytes: &[u8], unchecked: bool) -> Vec<u16> {
    let mut d = png::Decoder::new(Cursor::new(bytes));
    d.ignore_checksums(unchecked);
    d.set_transformations(png::Transformations::EXPAND);
    let mut r = d.read_info().expect("png header");
    let mut buf = vec![0u8; r.output_buffer_size().expect("size")];
    let info = r.next_frame(&mut buf).expect("png decodes");
    buf.truncate(info.buffer_size());
    match info.bit_depth {
        png::BitDepth::Sixteen => buf.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect(),
        _ => buf.into_iter().map(u16::from).collect(),
    }
}

/// `zune-png`.
fn with_zune(bytes: &[u8]) -> Vec<u16> {
    let mut d = zune_png::PngDecoder::new(zune_png::zune_core::bytestream::ZCursor::new(bytes));
    match d.decode().expect("zune decodes") {
        zune_png::zune_core::result::DecodingResult::U8(v) => v.into_iter().map(u16::from).collect(),
        zune_png::zune_core::result::DecodingResult::U16(v) => v,
        _ => panic!("unexpected zune output"),
    }
}

/// A decoder under test: PNG bytes to samples (8-bit values widened, 16-bit as they are).
type Decode = fn(&[u8]) -> Vec<u16>;

/// Time of one decode, ms (the output is kept alive past the clock).
fn time(f: Decode, bytes: &[u8]) -> f64 {
    let t = Instant::now();
    let out = f(bytes);
    let ms = t.elapsed().as_secs_f64() * 1e3;
    std::hint::black_box(out);
    ms
}

fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "examples/frame".into()));
    let rounds: usize = std::env::args().nth(2).and_then(|a| a.parse().ok()).unwrap_or(50);
    let decoders: [(&str, Decode); 4] = [
        ("image 0.25", with_image),
        ("png 0.18 alone", with_png),
        ("png, no CRC", with_png_unchecked),
        ("zune-png 0.5", with_zune),
    ];
    for name in ["rgb.png", "depth.png"] {
        let bytes = std::fs::read(dir.join(name)).expect("read the PNG");
        let reference = with_image(&bytes);
        for (label, f) in decoders {
            assert!(f(&bytes) == reference, "{label} decodes {name} to other pixels than image");
        }
        let mut ms: Vec<Vec<f64>> = vec![Vec::new(); decoders.len()];
        for _ in 0..rounds {
            for ((_, f), out) in decoders.iter().zip(&mut ms) {
                out.push(time(*f, &bytes));
            }
        }
        println!("{name} ({} bytes), {rounds} decodes each: min / median ms (vs image)", bytes.len());
        let (base_min, base_med) =
            (ms[0].iter().copied().fold(f64::INFINITY, f64::min), median(&mut ms[0].clone()));
        for ((label, _), v) in decoders.iter().zip(&mut ms) {
            let m = median(v);
            let lo = v[0];
            println!("  {label:<16} {lo:>7.3} / {m:>7.3} ms  ({:.2}x / {:.2}x)", base_min / lo, base_med / m);
        }
    }
}
