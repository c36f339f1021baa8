//! Cost of the SimCC flip test: the tomato pipeline's keypoint stage (crop preprocessing,
//! the keypoint model's run, SimCC decoding) with and without `flip_test`, side by side.
//!
//! `python models/generate.py --bench && cargo run --release -p cutpose-engine --example
//! flip_bench -- [ITERATIONS]` (`CUTPOSE_PROVIDER=cuda` for a GPU). The realistic-size bench
//! repository: the YOLOv8n-like detector with four planted boxes (four crops per frame) and
//! the SimCC-like model (1.62 GFLOPs per crop). Flip off and on alternate, request by
//! request, so that both see the same machine; medians over the iterations.

use cutpose_core::frame::Frame;
use cutpose_core::pipeline::Timings;
use cutpose_core::pipeline::tomato::{TomatoModels, TomatoParams, run_tomato};
use cutpose_engine::{EngineOptions, OrtEngine};

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let iterations: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(30);
    let provider = std::env::var("CUTPOSE_PROVIDER").ok().map(|p| p.parse()).transpose()?;
    let opts = EngineOptions { provider: provider.unwrap_or_default(), ..EngineOptions::default() };
    let engine = OrtEngine::open(&root.join("models/bench"), &opts)?;
    engine.warm_up()?;
    let (det, kp) = (engine.spec("yolov8n-like-4"), engine.spec("simcc-like"));
    let (Some(det), Some(kp)) = (det, kp) else {
        return Err("models/bench lacks yolov8n-like-4 / simcc-like".into());
    };
    let models = TomatoModels { detector: det, keypoints: Some(kp) };
    let mut rgb = image::RgbImage::new(640, 480);
    for (x, y, p) in rgb.enumerate_pixels_mut() {
        *p = image::Rgb([(x % 256) as u8, (y % 256) as u8, ((x + y) % 256) as u8]);
    }
    let frame = Frame::rgb_only(rgb)?;
    let stage = format!("infer:{}", kp.name);
    // [flip][preprocess, infer, postprocess, keypoint stage total]
    let mut ms = [[(); 4].map(|_| Vec::new()), [(); 4].map(|_| Vec::new())];
    let mut crops = 0;
    for i in 0..iterations + 3 {
        for flip in [false, true] {
            let params = TomatoParams { flip_test: flip, ..TomatoParams::for_models(&models) };
            let mut t = Timings::default();
            let targets = run_tomato(&frame, &models, &params, &engine, &mut t)?;
            crops = targets.len();
            if i < 3 {
                continue; // warm-up
            }
            // The detector's preprocess / postprocess come first in each stage's total;
            // the keypoint stage's are what the detector-only run does not have.
            let kp_pre = t.total_of("preprocess");
            let kp_post = t.total_of("postprocess");
            let run = [kp_pre, t.total_of(&stage), kp_post];
            for (k, v) in run.iter().enumerate() {
                ms[usize::from(flip)][k].push(*v);
            }
            ms[usize::from(flip)][3].push(run.iter().sum());
        }
    }
    println!("{crops} crops per frame, {iterations} frames per mode, medians (ms; preprocess and");
    println!("postprocess include the detector's, the same in both modes):\n");
    println!("| flip_test | preprocess | infer:{} | postprocess | sum |", kp.name);
    println!("|---|---|---|---|---|");
    for (flip, row) in ms.iter_mut().enumerate() {
        let m: Vec<String> = row.iter_mut().map(|v| format!("{:.2}", median(v))).collect();
        println!("| {} | {} |", flip == 1, m.join(" | "));
    }
    Ok(())
}
