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

use ndarray::{ArrayView1, Axis};

use super::{DecodeError, f32_output};
use crate::engine::NamedTensors;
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
}
