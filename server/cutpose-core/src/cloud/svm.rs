//! The linear SVM on voxel colour (seed 000 §2.2): tomato or other, and its training.
//!
//! The classifier is `w · [r, g, b] + b > 0` with channels in `[0, 1]`; its weights live
//! in the model repository as a small JSON file (`role = "color_classifier"`):
//!
//! ```json
//! {"kind": "linear-svm", "features": "rgb", "weights": [9.1, -7.4, -3.0], "bias": -1.2}
//! ```
//!
//! Training is the dual coordinate descent of Hsieh et al. (ICML 2008), the solver of
//! LIBLINEAR for the L2-regularised hinge loss, with the bias as a constant feature and each
//! class's cost scaled by its share so that a frame of mostly leaves still learns tomatoes.
//! Hand-written (about 40 lines) rather than `linfa-svm`: that crate is a kernel SMO solver
//! over a second `ndarray` major version, slow for the 10⁵–10⁶ pixels of a few labelled
//! images, where the linear dual converges in a few passes.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

/// What kind of classifier a file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClassifierKind {
    /// A linear SVM: `w · x + b`.
    LinearSvm,
}

/// Which features of a voxel the weights apply to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ColorFeatures {
    /// Mean red, green, blue, each in `[0, 1]`.
    Rgb,
}

/// A linear colour classifier: tomato where `w · rgb + bias > 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColorClassifier {
    /// Always `linear-svm`.
    pub kind: ClassifierKind,
    /// Always `rgb`.
    pub features: ColorFeatures,
    /// `w` for red, green, blue.
    pub weights: [f64; 3],
    /// `b`.
    pub bias: f64,
}

/// Why a classifier file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClassifierError {
    /// Not the JSON above.
    #[error("colour classifier: {0}")]
    Parse(String),
    /// NaN, infinite or all-zero weights.
    #[error("colour classifier: weights and bias must be finite, weights not all zero")]
    Degenerate,
}

impl ColorClassifier {
    /// A linear SVM with these weights and bias.
    pub fn linear(weights: [f64; 3], bias: f64) -> Self {
        Self { kind: ClassifierKind::LinearSvm, features: ColorFeatures::Rgb, weights, bias }
    }

    /// Parses and checks the JSON file.
    pub fn from_json(bytes: &[u8]) -> Result<Self, ClassifierError> {
        let c: Self = serde_json::from_slice(bytes).map_err(|e| ClassifierError::Parse(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    /// The JSON file.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Finite weights, not all zero.
    pub fn validate(&self) -> Result<(), ClassifierError> {
        let finite = self.weights.iter().chain([&self.bias]).all(|v| v.is_finite());
        if !finite || self.weights.iter().all(|&w| w == 0.0) {
            return Err(ClassifierError::Degenerate);
        }
        Ok(())
    }

    /// The signed score `w · rgb + b` (positive: tomato), channels in `[0, 1]`.
    #[inline]
    pub fn decision(&self, rgb01: [f32; 3]) -> f64 {
        self.weights[0] * f64::from(rgb01[0])
            + self.weights[1] * f64::from(rgb01[1])
            + self.weights[2] * f64::from(rgb01[2])
            + self.bias
    }

    /// True when `rgb01` is on the tomato side.
    #[inline]
    pub fn is_tomato(&self, rgb01: [f32; 3]) -> bool {
        self.decision(rgb01) > 0.0
    }
}

/// One labelled colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ColorSample {
    /// 8-bit RGB.
    pub rgb: [u8; 3],
    /// True for tomato.
    pub tomato: bool,
}

/// Constants of [`train_linear_svm`].
#[derive(Debug, Clone, PartialEq)]
pub struct TrainParams {
    /// The SVM cost `C` (1.0, LIBLINEAR's default).
    pub c: f64,
    /// Most passes over the samples (200).
    pub max_epochs: usize,
    /// Stop when the projected gradient's spread falls under this (0.01).
    pub tolerance: f64,
    /// Seed of the pass order.
    pub seed: u64,
}

impl Default for TrainParams {
    fn default() -> Self {
        Self { c: 1.0, max_epochs: 200, tolerance: 0.01, seed: 0x5eed }
    }
}

/// How training went.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainReport {
    /// Passes made.
    pub epochs: usize,
    /// Samples with a non-zero dual weight.
    pub support_vectors: usize,
    /// Share of the training samples classified right.
    pub accuracy: f64,
}

/// Why training could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrainError {
    /// Training needs both labels.
    #[error("training needs samples of both classes (got {tomato} tomato, {other} other)")]
    OneClass {
        /// Tomato samples.
        tomato: usize,
        /// Other samples.
        other: usize,
    },
}

/// Trains the classifier by dual coordinate descent (module doc).
pub fn train_linear_svm(
    samples: &[ColorSample],
    params: &TrainParams,
) -> Result<(ColorClassifier, TrainReport), TrainError> {
    let tomato = samples.iter().filter(|s| s.tomato).count();
    let other = samples.len() - tomato;
    if tomato == 0 || other == 0 {
        return Err(TrainError::OneClass { tomato, other });
    }
    let n = samples.len() as f64;
    // Balanced costs: each class weighs as much as the other in total.
    let cost = |t: bool| params.c * n / (2.0 * if t { tomato } else { other } as f64);
    let x = |s: &ColorSample| {
        let f = |v: u8| f64::from(v) / 255.0;
        [f(s.rgb[0]), f(s.rgb[1]), f(s.rgb[2]), 1.0]
    };
    let mut w = [0.0f64; 4];
    let mut alpha = vec![0.0f64; samples.len()];
    let mut order: Vec<usize> = (0..samples.len()).collect();
    let mut rng = Pcg64::seed_from_u64(params.seed);
    let mut epochs = 0;
    while epochs < params.max_epochs {
        epochs += 1;
        order.shuffle(&mut rng);
        let (mut max_pg, mut min_pg) = (f64::NEG_INFINITY, f64::INFINITY);
        for &i in &order {
            let s = &samples[i];
            let (xi, yi, u) = (x(s), if s.tomato { 1.0 } else { -1.0 }, cost(s.tomato));
            let g = yi * (0..4).map(|k| w[k] * xi[k]).sum::<f64>() - 1.0;
            let pg = if alpha[i] <= 0.0 {
                g.min(0.0)
            } else if alpha[i] >= u {
                g.max(0.0)
            } else {
                g
            };
            max_pg = max_pg.max(pg);
            min_pg = min_pg.min(pg);
            if pg.abs() > 1e-12 {
                let qii: f64 = xi.iter().map(|v| v * v).sum();
                let old = alpha[i];
                alpha[i] = (old - g / qii).clamp(0.0, u);
                let step = (alpha[i] - old) * yi;
                for k in 0..4 {
                    w[k] += step * xi[k];
                }
            }
        }
        if max_pg - min_pg < params.tolerance {
            break;
        }
    }
    let classifier = ColorClassifier::linear([w[0], w[1], w[2]], w[3]);
    let right = samples
        .iter()
        .filter(|s| {
            let c = |v: u8| f32::from(v) / 255.0;
            classifier.is_tomato([c(s.rgb[0]), c(s.rgb[1]), c(s.rgb[2])]) == s.tomato
        })
        .count();
    let report = TrainReport {
        epochs,
        support_vectors: alpha.iter().filter(|&&a| a > 0.0).count(),
        accuracy: right as f64 / n,
    };
    Ok((classifier, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_round_trips_and_bad_files_are_refused() {
        let c = ColorClassifier::linear([8.0, -6.0, -2.0], -1.0);
        assert_eq!(ColorClassifier::from_json(c.to_json().as_bytes()).expect("parse"), c);
        assert!(matches!(
            ColorClassifier::from_json(b"{\"weights\": [1, 2]}"),
            Err(ClassifierError::Parse(_))
        ));
        let zero = ColorClassifier::linear([0.0; 3], 1.0);
        assert_eq!(ColorClassifier::from_json(zero.to_json().as_bytes()), Err(ClassifierError::Degenerate));
    }

    #[test]
    fn training_separates_red_from_green_and_grey() {
        // A separable set: reds on one side, greens and greys on the other.
        let mut samples = Vec::new();
        for i in 0..40u8 {
            samples.push(ColorSample { rgb: [180 + i, 20 + i, 30], tomato: true });
            samples.push(ColorSample { rgb: [40 + i, 120 + i, 40], tomato: false });
            samples.push(ColorSample { rgb: [90 + i, 90 + i, 90 + i], tomato: false });
        }
        let (c, report) = train_linear_svm(&samples, &TrainParams::default()).expect("train");
        assert_eq!(report.accuracy, 1.0, "{c:?} {report:?}");
        assert!(c.weights[0] > 0.0 && c.weights[1] < 0.0, "red up, green down: {c:?}");
        assert!(c.is_tomato([0.8, 0.15, 0.1]) && !c.is_tomato([0.3, 0.6, 0.2]));
        let one = [ColorSample { rgb: [1, 2, 3], tomato: true }];
        assert_eq!(
            train_linear_svm(&one, &TrainParams::default()),
            Err(TrainError::OneClass { tomato: 1, other: 0 })
        );
    }
}
