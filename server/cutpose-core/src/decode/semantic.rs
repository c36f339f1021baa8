//! Semantic segmentation logits [B, C, h, w] → a label map by argmax over C.

use ndarray::{ArrayView3, Axis};

/// Per-pixel class labels at the model's output resolution.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelMap {
    /// Width, pixels of the output.
    pub w: usize,
    /// Height, pixels of the output.
    pub h: usize,
    /// Row-major labels.
    pub labels: Vec<u8>,
}

impl LabelMap {
    /// Label at `(x, y)`, `None` outside.
    pub fn get(&self, x: usize, y: usize) -> Option<u8> {
        (x < self.w && y < self.h).then(|| self.labels[y * self.w + x])
    }
}

/// Argmax over the class axis of one image's logits `[C, h, w]` (ties → the lower class).
pub fn argmax_labels(logits: ArrayView3<f32>) -> LabelMap {
    let (c, h, w) = logits.dim();
    let mut best = vec![f32::NEG_INFINITY; h * w];
    let mut labels = vec![0u8; h * w];
    for (k, plane) in logits.axis_iter(Axis(0)).enumerate().take(c.min(256)) {
        for ((y, x), &v) in plane.indexed_iter() {
            let i = y * w + x;
            if v > best[i] {
                best[i] = v;
                labels[i] = k as u8;
            }
        }
    }
    LabelMap { w, h, labels }
}

#[cfg(test)]
mod tests {
    use ndarray::Array3;

    use super::*;

    #[test]
    fn argmax_picks_the_largest_logit() {
        let mut l = Array3::<f32>::zeros((3, 2, 2));
        l[[2, 0, 1]] = 1.0;
        l[[1, 1, 0]] = 0.5;
        let m = argmax_labels(l.view());
        assert_eq!(m.labels, vec![0, 2, 1, 0]);
        assert_eq!(m.get(1, 0), Some(2));
        assert_eq!(m.get(2, 0), None);
    }
}
