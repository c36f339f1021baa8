//! Benchmark of the depth fusion per target, `sample` versus `fit`, on the accuracy suite's
//! synthetic scenes (`cargo run --release -p cutpose-core --example fusion_bench`).
//!
//! `--dump NOISE_PERCENT` instead prints one line per scene (errors and diagnostics) for
//! investigating the accuracy suite; `--keypoint-noise [DEPTH_PERCENT]` prints the accuracy
//! table under 2D keypoint noise (σ = 1, 2, 3 px plus 5 % gross errors; `docs/fusion.md`);
//! `--mask` the `fit` with and without the visible fruit's mask (a `yolov8-seg` detector's).

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Instant;

use common::accuracy::{HEADER, KEYPOINT_MODES, case_label, keypoint_sweep, stats};
use common::scene::{self as scene, DepthNoise, KeypointNoise, Scene};
use cutpose_core::fusion::{DepthFusion, FusionParams, fuse_pedicel};

/// The accuracy table under keypoint noise, 150 scenes per case.
fn keypoint_noise_table(depth_percent: f64) {
    let cases = [
        KeypointNoise::exact(1.0),
        KeypointNoise::with_gross(1.0),
        KeypointNoise::with_gross(2.0),
        KeypointNoise { gross_prob: 0.0, ..KeypointNoise::with_gross(2.0) },
        KeypointNoise::with_gross(3.0),
    ];
    let results = keypoint_sweep(150, depth_percent, &cases);
    println!("150 scenes per case (50 hidden calyxes), {depth_percent} % depth noise.\n\n{HEADER}");
    for (c, case) in cases.iter().enumerate() {
        for (m, (name, _, _)) in KEYPOINT_MODES.iter().enumerate() {
            for (label, group) in [("all", None), ("visible", Some(false)), ("hidden", Some(true))] {
                println!("{}", stats(&results[c][m], group).row(name, &case_label(case), label));
            }
        }
    }
}

/// `fit` (refined line) with and without the fruit's instance mask, 150 scenes per case at
/// 1 % depth noise.
fn mask_table() {
    // Each case with the keypoint seeds of `--keypoint-noise`'s case of the same noise (the
    // index into its list), so that the "box" rows are that table's refined-line rows.
    let cases = [
        (KeypointNoise::exact(0.0), 0),
        (KeypointNoise { gross_prob: 0.0, ..KeypointNoise::with_gross(2.0) }, 3),
        (KeypointNoise::with_gross(2.0), 2),
    ];
    println!("150 scenes per case (50 hidden calyxes), 1 % depth noise, fit (refined line).\n\n{HEADER}");
    let params = FusionParams::default();
    for (case, c) in &cases {
        let mut outcomes = [Vec::new(), Vec::new()];
        for s in 0..150u64 {
            let scene = Scene::generate(1000 + s, s % 3 == 0);
            let depth = scene.depth(&DepthNoise::realsense(1.0), 7919 * s + 2);
            let t = &scene.truth;
            let obs = scene.noisy_obs(case, 104_729 * s + c);
            for (k, mask) in [None, Some(scene.fruit_mask.clone())].into_iter().enumerate() {
                let obs = cutpose_core::fusion::PedicelObservation { mask, ..obs.clone() };
                let fused = fuse_pedicel(&depth, &scene.camera, &obs, DepthFusion::Fit, &params);
                outcomes[k].push(
                    fused.ok().map(|f| {
                        common::accuracy::Outcome::of(&f, &t.direction, &t.cut_point, t.calyx_hidden)
                    }),
                );
            }
        }
        for (k, name) in ["box (no mask)", "mask"].iter().enumerate() {
            for (label, group) in [("all", None), ("visible", Some(false)), ("hidden", Some(true))] {
                println!("{}", stats(&outcomes[k], group).row(name, &case_label(case), label));
            }
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scenes: u64 = 60;
    let mut params = FusionParams { keypoint_sigma_px: 0.0, ..FusionParams::default() };
    if let Ok(v) = std::env::var("CALYX_SIGMA") {
        params.calyx_model_sigma_m = v.parse().unwrap_or(0.001);
    }
    if let Ok(v) = std::env::var("FRUIT_MAX") {
        params.fruit_max_points = v.parse().unwrap_or(2000);
    }
    let no_branch = std::env::var("NO_BRANCH").is_ok();
    if let Some(k) = args.iter().position(|a| a == "--keypoint-noise") {
        keypoint_noise_table(args.get(k + 1).and_then(|s| s.parse().ok()).unwrap_or(1.0));
        return;
    }
    if args.iter().any(|a| a == "--mask") {
        mask_table();
        return;
    }
    if let Some(k) = args.iter().position(|a| a == "--dump") {
        let percent: f64 = args.get(k + 1).and_then(|s| s.parse().ok()).unwrap_or(1.0);
        let base: u64 = std::env::var("SEED_BASE").ok().and_then(|v| v.parse().ok()).unwrap_or(1000);
        for s in 0..150u64 {
            let mut scene = Scene::generate(base + s, s % 3 == 0);
            if no_branch {
                scene.obs.branch_uv = None;
            }
            let depth = scene.depth(&DepthNoise::realsense(percent), 7919 * s + 2);
            let t = &scene.truth;
            let line = |mode| match fuse_pedicel(&depth, &scene.camera, &scene.obs, mode, &params) {
                Ok(f) => format!(
                    "dR {:5.2} dcz {:5.2} dzC {:6.2} dzA {:6.2} dir {:6.2}° cut {:5.2} mm std {:5.2}° hid {:?} p_hid {:.2} ped {} pdn {} noise {:.4} r {:.2}/{:.2} mm {}",
                    f.fruit.map_or(f64::NAN, |s| (s.radius_m - t.fruit_radius_m) * 1e3),
                    f.fruit.map_or(f64::NAN, |s| (s.center.z - t.fruit_center.z) * 1e3),
                    (f.calyx.z - t.calyx.z) * 1e3,
                    (f.abscission.z - t.abscission.z) * 1e3,
                    f.direction.dot(&t.direction).clamp(-1.0, 1.0).acos().to_degrees(),
                    (f.cut_point - t.cut_point).norm() * 1e3,
                    f.direction_std_deg,
                    f.calyx_hidden,
                    f.diagnostics.hidden_probability.unwrap_or(f64::NAN),
                    f.diagnostics.pedicel_px,
                    f.diagnostics.peduncle_px,
                    f.diagnostics.depth_noise_frac.unwrap_or(f64::NAN),
                    f.diagnostics.pedicel_radius_m.unwrap_or(f64::NAN) * 1e3,
                    t.pedicel_radius_m * 1e3,
                    f.diagnostics.fallback.unwrap_or_default(),
                ),
                Err(e) => format!("error {e}"),
            };
            println!(
                "{s:3} hidden {:5} z {:.2} L {:4.1} mm | fit {} | sample {}",
                t.calyx_hidden,
                t.fruit_center.z,
                t.pedicel_length_m * 1e3,
                line(DepthFusion::Fit),
                line(DepthFusion::Sample).split(" std").next().unwrap_or(""),
            );
        }
        return;
    }
    let start = Instant::now();
    // Keypoints with σ = 2 px errors (5 % gross), which the observation reports.
    let prepared: Vec<(
        scene::Scene,
        cutpose_core::depth::DepthImage,
        cutpose_core::fusion::PedicelObservation,
    )> = (0..scenes)
        .map(|s| {
            let scene = Scene::generate(1000 + s, s % 3 == 0);
            let depth = scene.depth(&DepthNoise::realsense(1.0), s);
            let obs = scene.noisy_obs(&KeypointNoise::with_gross(2.0), s);
            (scene, depth, obs)
        })
        .collect();
    println!("rendered {scenes} scenes in {:.1} ms", start.elapsed().as_secs_f64() * 1e3);
    // The box is shared (other builds run beside us): each target's time is the best of
    // REPEATS runs, which estimates the unloaded cost; the plain median of all runs is
    // printed too.
    let repeats: usize = std::env::var("REPEATS").ok().and_then(|v| v.parse().ok()).unwrap_or(10);
    for (name, mode, refine) in KEYPOINT_MODES {
        let params = FusionParams { refine_keypoints: refine, ..params.clone() };
        let mut best_us = Vec::new();
        let mut all_us = Vec::new();
        for (scene, depth, obs) in &prepared {
            let mut best = f64::INFINITY;
            for _ in 0..repeats {
                let t0 = Instant::now();
                let fused = fuse_pedicel(depth, &scene.camera, obs, mode, &params);
                let us = t0.elapsed().as_secs_f64() * 1e6;
                std::hint::black_box(&fused);
                best = best.min(us);
                all_us.push(us);
            }
            best_us.push(best);
        }
        let pct = |v: &mut Vec<f64>, q: f64| {
            v.sort_by(f64::total_cmp);
            v[((v.len() - 1) as f64 * q).round() as usize]
        };
        println!(
            "{name:>20}: best-of-{repeats} per target: median {:7.1} µs, p90 {:7.1} µs, max {:7.1} µs | all runs: median {:7.1} µs",
            pct(&mut best_us, 0.5),
            pct(&mut best_us, 0.9),
            pct(&mut best_us, 1.0),
            pct(&mut all_us, 0.5),
        );
    }
}
