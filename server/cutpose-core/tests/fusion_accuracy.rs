//! Accuracy of the depth fusion on synthetic tomatoes: `sample` versus `fit`, at depth
//! noise 0, 0.5, 1 and 2 % of depth, split by whether the fruit hides the calyx.
//!
//! Prints the table (`cargo test -p cutpose-core --test fusion_accuracy -- --nocapture`),
//! writes it to `$CARGO_TARGET_TMPDIR/fusion_accuracy.md`, and asserts the goals for `fit`
//! at 1 % noise (median direction error ≤ 3°, 90th percentile ≤ 8°, median cut-point
//! error ≤ 2 mm) and at zero noise (median ≤ 0.5°). No timing here: see
//! `examples/fusion_bench.rs`.

mod common;

use std::fmt::Write as _;

use common::scene::{DepthNoise, Scene};
use cutpose_core::fusion::{DepthFusion, FusionParams, fuse_pedicel};

/// Scenes per noise level; every third one hides its calyx.
const SCENES: u64 = 150;
const NOISE_PERCENT: [f64; 4] = [0.0, 0.5, 1.0, 2.0];
const MODES: [(DepthFusion, &str); 2] = [(DepthFusion::Sample, "sample"), (DepthFusion::Fit, "fit")];

/// One fused target's errors.
#[derive(Debug, Clone, Copy)]
struct Outcome {
    hidden: bool,
    direction_err_deg: f64,
    cut_err_mm: f64,
    direction_std_deg: f64,
    unreliable: bool,
    hidden_judged: Option<bool>,
}

/// Errors per (mode, noise level); `None` where the fusion returned an error.
type Results = Vec<Vec<Vec<Option<Outcome>>>>;

fn run_all() -> (Results, f64) {
    let params = FusionParams { keypoint_sigma_px: 0.0, ..FusionParams::default() };
    let work = |range: std::ops::Range<u64>| {
        let mut out: Results = vec![vec![Vec::new(); NOISE_PERCENT.len()]; MODES.len()];
        let mut holes = 0.0;
        for s in range {
            let scene = Scene::generate(1000 + s, s % 3 == 0);
            for (k, &percent) in NOISE_PERCENT.iter().enumerate() {
                let depth = scene.depth(&DepthNoise::realsense(percent), 7919 * s + k as u64);
                if k == 2 {
                    holes += scene.box_hole_fraction(&depth);
                }
                for (m, (mode, _)) in MODES.iter().enumerate() {
                    let fused = fuse_pedicel(&depth, &scene.camera, &scene.obs, *mode, &params);
                    out[m][k].push(fused.ok().map(|f| {
                        assert!(f.is_finite(), "non-finite output in scene {s}");
                        let t = &scene.truth;
                        Outcome {
                            hidden: t.calyx_hidden,
                            direction_err_deg: f
                                .direction
                                .dot(&t.direction)
                                .clamp(-1.0, 1.0)
                                .acos()
                                .to_degrees(),
                            cut_err_mm: (f.cut_point - t.cut_point).norm() * 1e3,
                            direction_std_deg: f.direction_std_deg,
                            unreliable: f.unreliable.is_some(),
                            hidden_judged: f.calyx_hidden,
                        }
                    }));
                }
            }
        }
        (out, holes)
    };
    // Two halves on two threads (the suite runs in debug builds).
    let half = SCENES / 2;
    let ((mut a, ha), (b, hb)) = std::thread::scope(|s| {
        let first = s.spawn(|| work(0..half));
        let second = work(half..SCENES);
        (first.join().expect("worker"), second)
    });
    for (am, bm) in a.iter_mut().zip(b) {
        for (ak, bk) in am.iter_mut().zip(bm) {
            ak.extend(bk);
        }
    }
    (a, (ha + hb) / SCENES as f64)
}

fn percentile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let pos = q * (values.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    values[lo] + (values[hi] - values[lo]) * (pos - lo as f64)
}

#[derive(Debug, Clone, Copy)]
struct Stats {
    n: usize,
    failed: usize,
    dir_median: f64,
    dir_p90: f64,
    cut_median: f64,
    cut_p90: f64,
    unreliable: usize,
    calibrated: f64,
    hidden_correct: f64,
}

fn stats(outcomes: &[Option<Outcome>], hidden: Option<bool>) -> Stats {
    let group: Vec<&Option<Outcome>> = outcomes
        .iter()
        .enumerate()
        // Scene s hides its calyx when s % 3 == 0; failed targets keep their group by index.
        .filter(|(s, _)| hidden.is_none_or(|h| (*s as u64).is_multiple_of(3) == h))
        .map(|(_, o)| o)
        .collect();
    let ok: Vec<Outcome> = group.iter().filter_map(|o| **o).collect();
    let mut dir: Vec<f64> = ok.iter().map(|o| o.direction_err_deg).collect();
    let mut cut: Vec<f64> = ok.iter().map(|o| o.cut_err_mm).collect();
    let within = ok.iter().filter(|o| o.direction_err_deg <= 2.0 * o.direction_std_deg).count();
    let judged: Vec<&Outcome> = ok.iter().filter(|o| o.hidden_judged.is_some()).collect();
    let correct = judged.iter().filter(|o| o.hidden_judged == Some(o.hidden)).count();
    Stats {
        n: group.len(),
        failed: group.len() - ok.len(),
        dir_median: percentile(&mut dir, 0.5),
        dir_p90: percentile(&mut dir, 0.9),
        cut_median: percentile(&mut cut, 0.5),
        cut_p90: percentile(&mut cut, 0.9),
        unreliable: ok.iter().filter(|o| o.unreliable).count(),
        calibrated: within as f64 / ok.len().max(1) as f64,
        hidden_correct: if judged.is_empty() { f64::NAN } else { correct as f64 / judged.len() as f64 },
    }
}

#[test]
fn fit_fusion_meets_the_accuracy_goals() {
    let (results, hole_fraction) = run_all();
    let mut table = String::new();
    let _ = writeln!(
        table,
        "{SCENES} scenes per noise level ({} hidden calyxes), exact 2D keypoints; holes ≈ {:.1} % of the box pixels.\n",
        SCENES.div_ceil(3),
        100.0 * hole_fraction
    );
    let _ = writeln!(
        table,
        "| method | noise | calyx | n | dir. median ° | dir. p90 ° | cut median mm | cut p90 mm | failed | unreliable | err ≤ 2σ | hidden judged right |"
    );
    let _ = writeln!(table, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut at = std::collections::HashMap::new();
    for (m, (_, name)) in MODES.iter().enumerate() {
        for (k, percent) in NOISE_PERCENT.iter().enumerate() {
            for (label, group) in [("all", None), ("visible", Some(false)), ("hidden", Some(true))] {
                let s = stats(&results[m][k], group);
                let judged = if s.hidden_correct.is_nan() {
                    "–".to_string()
                } else {
                    format!("{:.0} %", 100.0 * s.hidden_correct)
                };
                let _ = writeln!(
                    table,
                    "| {name} | {percent:.1} % | {label} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {:.0} % | {judged} |",
                    s.n,
                    s.dir_median,
                    s.dir_p90,
                    s.cut_median,
                    s.cut_p90,
                    s.failed,
                    s.unreliable,
                    100.0 * s.calibrated,
                );
                at.insert((*name, k, label), s);
            }
        }
    }
    println!("{table}");
    let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("fusion_accuracy.md");
    let _ = std::fs::write(&path, &table);

    for label in ["all", "visible", "hidden"] {
        let one = at[&("fit", 2, label)];
        assert!(
            one.dir_median <= 3.0,
            "fit, 1 %, {label}: median direction error {:.2}° > 3°",
            one.dir_median
        );
        assert!(one.dir_p90 <= 8.0, "fit, 1 %, {label}: p90 direction error {:.2}° > 8°", one.dir_p90);
        assert!(
            one.cut_median <= 2.0,
            "fit, 1 %, {label}: median cut-point error {:.2} mm > 2 mm",
            one.cut_median
        );
        let zero = at[&("fit", 0, label)];
        assert!(
            zero.dir_median <= 0.5,
            "fit, 0 %, {label}: median direction error {:.2}° > 0.5°",
            zero.dir_median
        );
    }
    for k in 0..NOISE_PERCENT.len() {
        let s = at[&("fit", k, "all")];
        assert!(s.failed * 50 <= s.n, "fit fails on {} of {} targets", s.failed, s.n);
        // The fit beats the naive sampler wherever there is noise.
        if k > 0 {
            assert!(s.dir_median < at[&("sample", k, "all")].dir_median);
        }
    }
}
