//! SimCC heads (RTMPose): per keypoint, argmax over the x and y bins divided by the split
//! ratio.
//!
//! Score rule: `min(max_x, max_y)`, as MMPose's `get_simcc_maximum` computes it (current
//! rtmlib averages the two instead). A keypoint whose score is not positive is reported with
//! score 0 (MMPose sets its location to −1).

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
                    let (ix, vx) = argmax(kx);
                    let (iy, vy) = argmax(ky);
                    let score = f64::from(vx.min(vy));
                    SimccKeypoint {
                        x: ix as f64 / ratio,
                        y: iy as f64 / ratio,
                        score: if score.is_finite() && score > 0.0 { score } else { 0.0 },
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
    }
}
