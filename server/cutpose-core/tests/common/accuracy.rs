//! Error statistics of fused pedicels against the scenes' truth, shared by the accuracy
//! suite (`tests/fusion_accuracy.rs`) and its sweeps in `examples/fusion_bench.rs`.

#![allow(dead_code)]

use cutpose_core::fusion::{DepthFusion, FusedPedicel, FusionParams, fuse_pedicel};
use nalgebra::{Point3, Vector3};

use super::scene::{DepthNoise, KeypointNoise, Scene};

/// One fused target's errors.
#[derive(Debug, Clone, Copy)]
pub struct Outcome {
    pub hidden: bool,
    pub direction_err_deg: f64,
    pub cut_err_mm: f64,
    pub direction_std_deg: f64,
    pub position_std_mm: f64,
    pub unreliable: bool,
    pub hidden_judged: Option<bool>,
}

impl Outcome {
    /// The errors of `f` against the true direction and cut point.
    pub fn of(f: &FusedPedicel, direction: &Vector3<f64>, cut_point: &Point3<f64>, hidden: bool) -> Self {
        assert!(f.is_finite(), "non-finite fusion output");
        Self {
            hidden,
            direction_err_deg: f.direction.dot(direction).clamp(-1.0, 1.0).acos().to_degrees(),
            cut_err_mm: (f.cut_point - cut_point).norm() * 1e3,
            direction_std_deg: f.direction_std_deg,
            position_std_mm: f.position_std_m * 1e3,
            unreliable: f.unreliable.is_some(),
            hidden_judged: f.calyx_hidden,
        }
    }
}

pub fn percentile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let pos = q * (values.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    values[lo] + (values[hi] - values[lo]) * (pos - lo as f64)
}

#[derive(Debug, Clone, Copy)]
pub struct Stats {
    pub n: usize,
    pub failed: usize,
    pub dir_median: f64,
    pub dir_p90: f64,
    pub cut_median: f64,
    pub cut_p90: f64,
    pub unreliable: usize,
    /// Share of targets whose direction error is within twice `direction_std_deg`.
    pub calibrated: f64,
    /// Share of targets whose cut-point error is within twice `position_std_m`.
    pub cut_calibrated: f64,
    pub hidden_correct: f64,
}

/// Statistics of one group: `hidden` `None` for all, else scenes whose index says the
/// calyx is (not) hidden (scene `s` hides it when `s % 3 == 0`; failed targets keep their
/// group by index).
pub fn stats(outcomes: &[Option<Outcome>], hidden: Option<bool>) -> Stats {
    let group: Vec<&Option<Outcome>> = outcomes
        .iter()
        .enumerate()
        .filter(|(s, _)| hidden.is_none_or(|h| (*s as u64).is_multiple_of(3) == h))
        .map(|(_, o)| o)
        .collect();
    let ok: Vec<Outcome> = group.iter().filter_map(|o| **o).collect();
    let mut dir: Vec<f64> = ok.iter().map(|o| o.direction_err_deg).collect();
    let mut cut: Vec<f64> = ok.iter().map(|o| o.cut_err_mm).collect();
    let within = ok.iter().filter(|o| o.direction_err_deg <= 2.0 * o.direction_std_deg).count();
    let cut_within = ok.iter().filter(|o| o.cut_err_mm <= 2.0 * o.position_std_mm).count();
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
        cut_calibrated: cut_within as f64 / ok.len().max(1) as f64,
        hidden_correct: if judged.is_empty() { f64::NAN } else { correct as f64 / judged.len() as f64 },
    }
}

/// The table header matching [`Stats::row`].
pub const HEADER: &str = "| method | noise | calyx | n | dir. median ° | dir. p90 ° | cut median mm | cut p90 mm | failed | unreliable | dir. err ≤ 2σ | cut err ≤ 2σ | hidden judged right |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|";

impl Stats {
    /// One markdown row.
    pub fn row(&self, method: &str, noise: &str, calyx: &str) -> String {
        let judged = if self.hidden_correct.is_nan() {
            "–".to_string()
        } else {
            format!("{:.0} %", 100.0 * self.hidden_correct)
        };
        format!(
            "| {method} | {noise} | {calyx} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {:.0} % | {:.0} % | {judged} |",
            self.n,
            self.dir_median,
            self.dir_p90,
            self.cut_median,
            self.cut_p90,
            self.failed,
            self.unreliable,
            100.0 * self.calibrated,
            100.0 * self.cut_calibrated,
        )
    }
}

/// The fusions compared under keypoint noise: `sample`, the `fit` on the keypoint rays
/// (before issue 13) and the `fit` that refines the stem's line from its pixels.
pub const KEYPOINT_MODES: [(&str, DepthFusion, bool); 3] = [
    ("sample", DepthFusion::Sample, false),
    ("fit (keypoint rays)", DepthFusion::Fit, false),
    ("fit (refined line)", DepthFusion::Fit, true),
];

/// Per keypoint-noise case, per [`KEYPOINT_MODES`] entry: the outcomes of `scenes` scenes
/// (every third hides its calyx) at `depth_percent` % depth noise. Two threads.
pub fn keypoint_sweep(
    scenes: u64,
    depth_percent: f64,
    cases: &[KeypointNoise],
) -> Vec<Vec<Vec<Option<Outcome>>>> {
    let work = |range: std::ops::Range<u64>| {
        let mut out = vec![vec![Vec::new(); KEYPOINT_MODES.len()]; cases.len()];
        for s in range {
            let scene = Scene::generate(1000 + s, s % 3 == 0);
            let depth = scene.depth(&DepthNoise::realsense(depth_percent), 7919 * s + 2);
            let t = &scene.truth;
            for (c, noise) in cases.iter().enumerate() {
                let obs = scene.noisy_obs(noise, 104_729 * s + c as u64);
                for (m, (_, mode, refine)) in KEYPOINT_MODES.iter().enumerate() {
                    let params = FusionParams { refine_keypoints: *refine, ..FusionParams::default() };
                    let fused = fuse_pedicel(&depth, &scene.camera, &obs, *mode, &params);
                    out[c][m].push(
                        fused.ok().map(|f| Outcome::of(&f, &t.direction, &t.cut_point, t.calyx_hidden)),
                    );
                }
            }
        }
        out
    };
    let half = scenes / 2;
    let (mut a, b) = std::thread::scope(|s| {
        let first = s.spawn(|| work(0..half));
        let second = work(half..scenes);
        (first.join().expect("worker"), second)
    });
    for (ac, bc) in a.iter_mut().zip(b) {
        for (am, bm) in ac.iter_mut().zip(bc) {
            am.extend(bm);
        }
    }
    a
}

/// A short label of a keypoint-noise case.
pub fn case_label(n: &KeypointNoise) -> String {
    let gross =
        if n.gross_prob > 0.0 { format!(" + {:.0} % gross", 100.0 * n.gross_prob) } else { String::new() };
    if n.sigma_px == 0.0 && n.gross_prob == 0.0 {
        format!("exact (σ {:.0} px claimed)", n.reported_sigma_px)
    } else {
        format!("σ {:.0} px{gross}", n.sigma_px)
    }
}
