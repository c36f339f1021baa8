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

use common::accuracy::{HEADER, Outcome, stats};
use common::scene::{DepthNoise, KeypointNoise, Scene};
use cutpose_core::fusion::{DepthFusion, FusionParams, fuse_pedicel};

/// Scenes per noise level; every third one hides its calyx.
const SCENES: u64 = 150;
const NOISE_PERCENT: [f64; 4] = [0.0, 0.5, 1.0, 2.0];
const MODES: [(DepthFusion, &str); 2] = [(DepthFusion::Sample, "sample"), (DepthFusion::Fit, "fit")];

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
                    let t = &scene.truth;
                    out[m][k].push(
                        fused.ok().map(|f| Outcome::of(&f, &t.direction, &t.cut_point, t.calyx_hidden)),
                    );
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
    let _ = writeln!(table, "{HEADER}");
    let mut at = std::collections::HashMap::new();
    for (m, (_, name)) in MODES.iter().enumerate() {
        for (k, percent) in NOISE_PERCENT.iter().enumerate() {
            for (label, group) in [("all", None), ("visible", Some(false)), ("hidden", Some(true))] {
                let s = stats(&results[m][k], group);
                let _ = writeln!(table, "{}", s.row(name, &format!("{percent:.1} %"), label));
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

/// Keypoint noise (issue 13): with σ = 2 px per axis plus 5 % gross errors at 1 % depth
/// noise, refining the stem's line from its pixels beats fitting on the keypoint rays, and
/// with exact keypoints it costs nothing. (The full sweep, σ = 1–3 px on 150 scenes, is
/// `fusion_bench --keypoint-noise`.)
#[test]
fn refining_the_stem_line_beats_the_keypoint_rays() {
    let cases = [KeypointNoise::with_gross(2.0), KeypointNoise::exact(1.0)];
    let results = common::accuracy::keypoint_sweep(48, 1.0, &cases);
    let [sample, rays, refined] = [0, 1, 2].map(|m| stats(&results[0][m], None));
    println!("{HEADER}");
    for (s, (name, _, _)) in [sample, rays, refined].iter().zip(common::accuracy::KEYPOINT_MODES) {
        println!("{}", s.row(name, "σ 2 px + 5 % gross, 1 %", "all"));
    }
    assert!(refined.dir_median < rays.dir_median, "refined {refined:?} vs rays {rays:?}");
    assert!(refined.failed * 25 <= refined.n, "refined fit fails on {} of {}", refined.failed, refined.n);
    let [exact_rays, exact_refined] = [1, 2].map(|m| stats(&results[1][m], None));
    assert!(
        exact_refined.dir_median <= exact_rays.dir_median * 1.1 + 0.05,
        "exact keypoints: refined {exact_refined:?} vs rays {exact_rays:?}"
    );
}

/// The refined line's reported uncertainty covers its error: with keypoints as noisy as they
/// say (σ = 2 px), the direction error is within twice `direction_std_deg` for most targets
/// (these 48 scenes: 98 %, and 85 % before the calyx's error along the line entered the
/// uncertainty; the 150 of docs/fusion.md: 95 %, 79 % before).
#[test]
fn the_refined_lines_uncertainty_covers_its_error() {
    let noisy = KeypointNoise { gross_prob: 0.0, ..KeypointNoise::with_gross(2.0) };
    let results = common::accuracy::keypoint_sweep(48, 1.0, &[noisy]);
    let refined = stats(&results[0][2], None);
    println!("{HEADER}\n{}", refined.row("fit (refined line)", "σ 2 px, 1 %", "all"));
    assert!(
        refined.calibrated >= 0.9,
        "direction within 2σ for {:.0} %: {refined:?}",
        refined.calibrated * 100.0
    );
    assert!(
        refined.cut_calibrated >= 0.85,
        "cut point within 2σ for {:.0} %: {refined:?}",
        refined.cut_calibrated * 100.0
    );
}
