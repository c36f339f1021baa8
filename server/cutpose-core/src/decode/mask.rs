//! Binary instance masks stored over their bounding region of the original image.

/// A binary mask over the region `x0..x0+w, y0..y0+h` of the original image; pixels
/// outside the region are background.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Left of the region, pixels.
    pub x0: usize,
    /// Top of the region, pixels.
    pub y0: usize,
    /// Region width, pixels.
    pub w: usize,
    /// Region height, pixels.
    pub h: usize,
    bits: Vec<bool>,
}

impl Mask {
    /// An empty mask over the given region.
    pub fn new(x0: usize, y0: usize, w: usize, h: usize) -> Self {
        Self { x0, y0, w, h, bits: vec![false; w * h] }
    }

    /// Marks image pixel `(u, v)` (ignored outside the region).
    pub fn set(&mut self, u: usize, v: usize) {
        if u >= self.x0 && v >= self.y0 && u < self.x0 + self.w && v < self.y0 + self.h {
            self.bits[(v - self.y0) * self.w + (u - self.x0)] = true;
        }
    }

    /// Whether image pixel `(u, v)` is in the mask.
    pub fn get(&self, u: usize, v: usize) -> bool {
        u >= self.x0
            && v >= self.y0
            && u < self.x0 + self.w
            && v < self.y0 + self.h
            && self.bits[(v - self.y0) * self.w + (u - self.x0)]
    }

    /// Number of mask pixels.
    pub fn area(&self) -> usize {
        self.bits.iter().filter(|b| **b).count()
    }

    /// Image pixels of the mask, row by row.
    pub fn pixels(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.bits
            .iter()
            .enumerate()
            .filter(|(_, b)| **b)
            .map(|(i, _)| (self.x0 + i % self.w.max(1), self.y0 + i / self.w.max(1)))
    }
}
