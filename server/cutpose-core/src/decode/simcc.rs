//! SimCC heads (RTMPose): per keypoint, the peak over the x and y bins divided by the split
//! ratio, refined to a fraction of a bin, and the spread of the response around it.
//!
//! Score rule: `min(max_x, max_y)`, as MMPose's `get_simcc_maximum` computes it (current
//! rtmlib averages the two instead). A keypoint whose score is not positive is reported with
//! score 0 (MMPose sets its location to −1).
//!
//! **Sub-bin peak.** The argmax bin `i` moved by the vertex of the parabola through bins
//! `i − 1, i, i + 1` (at most half a bin; none at the ends, on a flat top or a lone spike).
//! **Spread.** Per axis, the second moment about the refined peak of the response above the
//! axis's median (its background), over the contiguous bins around the peak that exceed it;
//! at least `1/√12` bin (one bin's quantisation). For a Gaussian-shaped response it is the
//! Gaussian's sigma. It measures how sure the model is, which the depth fusion uses as the
//! keypoint's sigma; it is not calibrated against a model's real errors.
//!
//! **Flip test** ([`flip_average`], MMPose's `flip_test`). The model also sees each crop
//! mirrored left-right; its `simcc_x` is mapped back and averaged with the original's before
//! decoding (the tomato keypoints have no left/right pairs to swap). The crop samples input
//! pixel `j` at crop coordinate `j`, so the mirror shows a feature at `x` at `W − 1 − x`:
//! original bin `i` reads the mirror's bin `r·(W − 1) − i` (`r` the split ratio; linear
//! interpolation between bins when it is fractional). MMPose reverses the bins
//! (`i → r·W − 1 − i`), which moves the peak `r − 1` bins (half an input pixel at `r = 2`).

use ndarray::{Array3, ArrayView1, ArrayView3, Axis, Slice};

use super::{DecodeError, f32_output};
use crate::engine::{NamedTensors, Tensor};
use crate::formats::ModelFormat;

/// One decoded keypoint in the crop's input pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimccKeypoint {
    /// x, input pixels of the crop.
    pub x: f64,
    /// y, input pixels of the crop.
    pub y: f64,
    /// `min(max_x, max_y)`, clamped at 0.
    pub score: f64,
    /// One-sigma spread of the response along x and y, input pixels of the crop.
    pub sigma: [f64; 2],
}

fn argmax(v: ArrayView1<'_, f32>) -> (usize, f32) {
    let mut best = (0, f32::NEG_INFINITY);
    for (i, &x) in v.iter().enumerate() {
        if x > best.1 {
            best = (i, x);
        }
    }
    best
}

/// One axis: the refined peak (bins), its value, and the spread (bins).
fn peak(v: ArrayView1<'_, f32>) -> (f64, f32, f64) {
    let (i, top) = argmax(v);
    let at = |k: usize| f64::from(v[k]);
    let mut x = i as f64;
    if i > 0 && i + 1 < v.len() && top.is_finite() {
        let (l, c, r) = (at(i - 1), at(i), at(i + 1));
        let curvature = l - 2.0 * c + r;
        if curvature < 0.0 && curvature.is_finite() {
            x += (0.5 * (l - r) / curvature).clamp(-0.5, 0.5);
        }
    }
    let quantum = 1.0 / 12f64.sqrt();
    let mut sorted: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if sorted.is_empty() || !top.is_finite() {
        return (x, top, quantum);
    }
    let mid = sorted.len() / 2;
    let floor = f64::from(*sorted.select_nth_unstable_by(mid, f32::total_cmp).1);
    let (mut lo, mut hi) = (i, i);
    while lo > 0 && at(lo - 1) > floor {
        lo -= 1;
    }
    while hi + 1 < v.len() && at(hi + 1) > floor {
        hi += 1;
    }
    let (mut mass, mut moment) = (0.0, 0.0);
    for k in lo..=hi {
        let w = at(k) - floor;
        if w > 0.0 {
            mass += w;
            moment += w * (k as f64 - x).powi(2);
        }
    }
    let spread = if mass > 0.0 { (moment / mass).sqrt() } else { 0.0 };
    (x, top, if spread.is_finite() { spread.max(quantum) } else { quantum })
}

/// The flip test's averaging: `outputs` hold `2n` crops, the `n` crops then their mirrored
/// copies in the same order; returns the SimCC outputs of the `n` crops, each bin the mean
/// of the crop's and of its mirror's response at the same place (`input_w`: the crop's
/// width in input pixels). A bin whose mirror place falls outside the mirror's bins keeps
/// the crop's own value.
pub fn flip_average(
    outputs: &NamedTensors,
    input_w: usize,
    split_ratio: f32,
) -> Result<NamedTensors, DecodeError> {
    let format = ModelFormat::Simcc;
    let err = |reason: String| DecodeError { format, reason };
    let view = |name: &str| -> Result<ArrayView3<'_, f32>, DecodeError> {
        let a = f32_output(outputs, name, format)?;
        let a = a.view().into_dimensionality::<ndarray::Ix3>().map_err(|e| err(e.to_string()))?;
        if a.shape()[0] % 2 != 0 {
            return Err(err(format!(
                "flip test: {name} has {} crops, not originals and mirrors",
                a.shape()[0]
            )));
        }
        Ok(a)
    };
    let (sx, sy) = (view("simcc_x")?, view("simcc_y")?);
    if sx.shape()[..2] != sy.shape()[..2] || sx.shape()[2] == 0 {
        return Err(err(format!("flip test: simcc_x {:?} vs simcc_y {:?}", sx.shape(), sy.shape())));
    }
    let n = sx.shape()[0] / 2;
    let (k, bins) = (sx.shape()[1], sx.shape()[2]);
    let ratio = f64::from(split_ratio);
    let mirror_of = |i: usize| ratio * (input_w as f64 - 1.0) - i as f64;
    let mut x = Array3::<f32>::zeros((n, k, bins));
    for ((b, j, i), out) in x.indexed_iter_mut() {
        let own = sx[[b, j, i]];
        let p = mirror_of(i);
        let lo = p.floor();
        *out = if p < 0.0 || p > (bins - 1) as f64 {
            own
        } else {
            let (l, t) = (lo as usize, (p - lo) as f32);
            let hi = (l + 1).min(bins - 1);
            let mirrored = sx[[n + b, j, l]] * (1.0 - t) + sx[[n + b, j, hi]] * t;
            0.5 * (own + mirrored)
        };
    }
    let y = (&sy.slice_axis(Axis(0), Slice::from(..n)) + &sy.slice_axis(Axis(0), Slice::from(n..))) * 0.5;
    Ok(vec![
        ("simcc_x".to_string(), Tensor::F32(x.into_dyn())),
        ("simcc_y".to_string(), Tensor::F32(y.into_dyn())),
    ])
}

/// Decodes every crop of a batched SimCC output: `result[b][k]`.
pub fn decode_simcc(
    outputs: &NamedTensors,
    split_ratio: f32,
) -> Result<Vec<Vec<SimccKeypoint>>, DecodeError> {
    let format = ModelFormat::Simcc;
    let sx = f32_output(outputs, "simcc_x", format)?;
    let sy = f32_output(outputs, "simcc_y", format)?;
    if sx.ndim() != 3 || sy.ndim() != 3 || sx.shape()[..2] != sy.shape()[..2] {
        return Err(DecodeError {
            format,
            reason: format!("simcc_x {:?} vs simcc_y {:?}", sx.shape(), sy.shape()),
        });
    }
    let err = |e: ndarray::ShapeError| DecodeError { format, reason: e.to_string() };
    let sx = sx.view().into_dimensionality::<ndarray::Ix3>().map_err(err)?;
    let sy = sy.view().into_dimensionality::<ndarray::Ix3>().map_err(err)?;
    let ratio = f64::from(split_ratio);
    Ok(sx
        .axis_iter(Axis(0))
        .zip(sy.axis_iter(Axis(0)))
        .map(|(bx, by)| {
            bx.axis_iter(Axis(0))
                .zip(by.axis_iter(Axis(0)))
                .map(|(kx, ky)| {
                    let (ix, vx, sx) = peak(kx);
                    let (iy, vy, sy) = peak(ky);
                    let score = f64::from(vx.min(vy));
                    SimccKeypoint {
                        x: ix / ratio,
                        y: iy / ratio,
                        score: if score.is_finite() && score > 0.0 { score } else { 0.0 },
                        sigma: [sx / ratio, sy / ratio],
                    }
                })
                .collect()
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use ndarray::Array3;

    use super::*;
    use crate::engine::Tensor;

    #[test]
    fn argmax_over_split_bins_and_min_score() {
        let mut x = Array3::<f32>::zeros((2, 1, 384));
        let mut y = Array3::<f32>::zeros((2, 1, 512));
        x[[0, 0, 193]] = 0.9;
        y[[0, 0, 300]] = 0.7;
        x[[1, 0, 0]] = -1.0; // all non-positive → score 0
        y[[1, 0, 0]] = -1.0;
        let outputs = vec![
            ("simcc_x".to_string(), Tensor::F32(x.into_dyn())),
            ("simcc_y".to_string(), Tensor::F32(y.into_dyn())),
        ];
        let kps = decode_simcc(&outputs, 2.0).expect("decodes");
        assert_eq!(kps[0][0].x, 96.5);
        assert_eq!(kps[0][0].y, 150.0);
        assert!((kps[0][0].score - 0.7).abs() < 1e-6);
        assert_eq!(kps[1][0].score, 0.0);
        // A lone spike: no sub-bin shift, the spread of one bin's quantisation.
        assert!((kps[0][0].sigma[0] - 0.5 / 12f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn gaussian_response_gives_sub_bin_peak_and_its_sigma() {
        // A Gaussian of sigma 6 bins centred at bin 200.3 on x, 4 bins at 101.75 on y, over
        // a background of 0.01; split ratio 2.
        let gauss = |n: usize, mu: f64, s: f64| {
            (0..n).map(|i| (0.01 + 0.8 * (-(i as f64 - mu).powi(2) / (2.0 * s * s)).exp()) as f32).collect()
        };
        let x = Array3::from_shape_vec((1, 1, 384), gauss(384, 200.3, 6.0)).expect("shape");
        let y = Array3::from_shape_vec((1, 1, 512), gauss(512, 101.75, 4.0)).expect("shape");
        let outputs = vec![
            ("simcc_x".to_string(), Tensor::F32(x.into_dyn())),
            ("simcc_y".to_string(), Tensor::F32(y.into_dyn())),
        ];
        let k = decode_simcc(&outputs, 2.0).expect("decodes")[0][0];
        assert!((k.x - 100.15).abs() < 0.02, "x {}", k.x);
        assert!((k.y - 50.875).abs() < 0.02, "y {}", k.y);
        assert!((k.sigma[0] - 3.0).abs() < 0.1, "sigma x {}", k.sigma[0]);
        assert!((k.sigma[1] - 2.0).abs() < 0.1, "sigma y {}", k.sigma[1]);
    }

    /// SimCC outputs of one keypoint: `x` over `crops_x` crops, `y` over `crops_y`.
    fn simcc_of(x: Vec<f32>, crops_x: usize, y: Vec<f32>, crops_y: usize) -> NamedTensors {
        let (bx, by) = (x.len() / crops_x, y.len() / crops_y);
        let x = Array3::from_shape_vec((crops_x, 1, bx), x).expect("x");
        let y = Array3::from_shape_vec((crops_y, 1, by), y).expect("y");
        vec![
            ("simcc_x".to_string(), Tensor::F32(x.into_dyn())),
            ("simcc_y".to_string(), Tensor::F32(y.into_dyn())),
        ]
    }

    fn simcc(x: Vec<f32>, y: Vec<f32>, crops: usize) -> NamedTensors {
        simcc_of(x, crops, y, crops)
    }

    fn gauss(n: usize, mu: f64, s: f64) -> Vec<f32> {
        (0..n).map(|i| (0.01 + 0.8 * (-(i as f64 - mu).powi(2) / (2.0 * s * s)).exp()) as f32).collect()
    }

    #[test]
    fn flip_average_maps_the_mirror_back_and_cancels_a_horizontal_bias() {
        // A 192-px-wide crop, split ratio 2: a feature at x = 100.15 px is bin 200.3; in
        // the mirror it sits at 191 − 100.15 px, bin 181.7.
        let (w, truth) = (192usize, 200.3);
        let mirror = 2.0 * (w as f64 - 1.0) - truth;
        let y = [gauss(512, 101.75, 4.0), gauss(512, 101.75, 4.0)].concat();
        let exact = simcc([gauss(384, truth, 6.0), gauss(384, mirror, 6.0)].concat(), y.clone(), 2);
        let k = decode_simcc(&flip_average(&exact, w, 2.0).expect("averages"), 2.0).expect("decodes")[0][0];
        assert!((k.x - truth / 2.0).abs() < 0.02, "x {}", k.x);
        assert!((k.y - 101.75 / 2.0).abs() < 0.02, "y {}", k.y);
        // A model that answers 3 bins right of every feature: alone it is 1.5 px off; with
        // its mirror (3 bins right of the mirrored feature, 3 bins left once mapped back)
        // the bias cancels.
        let biased = simcc([gauss(384, truth + 3.0, 6.0), gauss(384, mirror + 3.0, 6.0)].concat(), y, 2);
        let alone = decode_simcc(&biased, 2.0).expect("decodes")[0][0];
        assert!((alone.x - (truth + 3.0) / 2.0).abs() < 0.02, "x {}", alone.x);
        let k = decode_simcc(&flip_average(&biased, w, 2.0).expect("averages"), 2.0).expect("decodes")[0][0];
        assert!((k.x - truth / 2.0).abs() < 0.05, "x {}", k.x);
        // The two modes' disagreement widens the spread.
        assert!(k.sigma[0] > alone.sigma[0], "{} vs {}", k.sigma[0], alone.sigma[0]);
    }

    #[test]
    fn flip_average_needs_originals_and_mirrors() {
        let odd = simcc(gauss(3 * 384, 10.0, 2.0), gauss(3 * 512, 10.0, 2.0), 3);
        assert!(flip_average(&odd, 192, 2.0).is_err());
        let mismatch = simcc_of(gauss(2 * 384, 10.0, 2.0), 2, gauss(4 * 512, 10.0, 2.0), 4);
        assert!(flip_average(&mismatch, 192, 2.0).is_err());
    }
}
