//! Times the grape pipeline's own work per 640×480 frame: ROI preprocessing and everything
//! after the model (labels, regions, depth statistic, fallbacks, orientation). The model is
//! the colour-segmenter fake; the time spent inside it is measured separately by the
//! pipeline (its `infer:<model>` stage) and left out of the figures.
//!
//! `cargo run --release -p cutpose-core --example grape_bench [-- ITERATIONS]`

use std::time::Instant;

use cutpose_core::grape::synthetic::{ColourSegmenter, SceneKind, planted_spec, standard_scene};
use cutpose_core::grape::{GrapeParams, grape_cut_points};
use cutpose_core::pipeline::Timings;

fn percentile_ms(sorted_s: &[f64], q: f64) -> f64 {
    let i = ((sorted_s.len() - 1) as f64 * q).round() as usize;
    sorted_s[i] * 1e3
}

fn main() {
    let iterations: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(200);
    let engine = ColourSegmenter::new();
    let spec = planted_spec("grape-stem-semantic", 8);
    let params = GrapeParams::default();
    println!("grape P2 post-processing per 640x480 frame, {iterations} iterations, fake segmenter excluded");
    println!(
        "{:<13} {:>7} {:>13} {:>9} {:>9} {:>9} {:>9} {:>9} {:>11}",
        "scene", "targets", "method", "pre p50", "post p50", "own min", "own p50", "own p90", "fake model"
    );
    for (name, kind) in [
        ("segmented", SceneKind::StemAndBranch),
        ("grape-branch", SceneKind::BranchOnly),
        ("grape-only", SceneKind::ClusterOnly),
    ] {
        for targets in [1usize, 4] {
            let (frame, det) = standard_scene(kind);
            let dets = vec![det; targets];
            let mut runs: Vec<Timings> = Vec::with_capacity(iterations);
            let mut method = String::new();
            for i in 0..iterations + 5 {
                let mut t = Timings::default();
                let results = match grape_cut_points(&frame, &dets, &spec, &engine, &params, &mut t) {
                    Ok(r) => r,
                    Err(e) => {
                        eprintln!("pipeline failed: {e}");
                        std::process::exit(1);
                    }
                };
                if i == 0 {
                    method = results[0].method.map_or("none", |m| m.as_str()).to_string();
                }
                if i >= 5 {
                    runs.push(t);
                }
            }
            // Timings are in milliseconds; the percentiles below take seconds.
            let stage_s =
                |stage: &str| -> Vec<f64> { runs.iter().map(|t| t.total_of(stage) / 1e3).collect() };
            let mut pre = stage_s("preprocess");
            let mut post = stage_s("postprocess");
            let mut own: Vec<f64> = pre.iter().zip(&post).map(|(a, b)| a + b).collect();
            let mut model = stage_s(&format!("infer:{}", spec.name));
            for v in [&mut pre, &mut post, &mut own, &mut model] {
                v.sort_unstable_by(f64::total_cmp);
            }
            println!(
                "{:<13} {:>7} {:>13} {:>7.3}ms {:>7.3}ms {:>7.3}ms {:>7.3}ms {:>7.3}ms {:>9.3}ms",
                name,
                targets,
                method,
                percentile_ms(&pre, 0.5),
                percentile_ms(&post, 0.5),
                percentile_ms(&own, 0.0),
                percentile_ms(&own, 0.5),
                percentile_ms(&own, 0.9),
                percentile_ms(&model, 0.5),
            );
        }
    }
    let started = Instant::now();
    let (frame, det) = standard_scene(SceneKind::StemAndBranch);
    let _ = grape_cut_points(&frame, &[det], &spec, &engine, &params, &mut Timings::default());
    println!("one cold call (scene already built): {:.3} ms", started.elapsed().as_secs_f64() * 1e3);
}
