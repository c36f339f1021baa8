//! The row reference frame (seed 002, §2.4): camera images → column images by the vertical
//! offsets, columns chained by the horizontal offsets; origin at the lower-left corner of
//! the first image, x along the row, y up, image pixels of the lowest kept camera.
//!
//! Every fruit is seen from several images (the seed notes the double counting this
//! causes); observations from different images whose centres fall within
//! `merge_frac × radius` of each other in the row frame are one fruit here.

use serde::{Deserialize, Serialize};

use super::fruit::{FruitObs, RibbonObs};
use super::register::{GrayF32, Offset};

/// Where each image sits in the row.
#[derive(Debug, Clone, PartialEq)]
pub struct RowLayout {
    /// Offset of each kept camera (slot 0 = the lowest) in the column frame, which is the
    /// lowest camera's image; slot 0 is `(0, 0)`.
    pub camera_offsets: Vec<Offset>,
    /// Offset of each column (stop) in the first column's frame; column 0 is `(0, 0)`.
    pub column_offsets: Vec<Offset>,
    /// Height of the first image (lowest camera), pixels: row y = height − image y.
    pub first_height_px: f64,
}

impl RowLayout {
    /// Row-frame `(x, y)` of pixel `(u, v)` of camera `slot` at stop `column`.
    pub fn to_row(&self, column: usize, slot: usize, u: f64, v: f64) -> (f64, f64) {
        let cam = self.camera_offsets.get(slot).copied().unwrap_or(Offset { dx: 0.0, dy: 0.0 });
        let col = self.column_offsets.get(column).copied().unwrap_or(Offset { dx: 0.0, dy: 0.0 });
        (u + cam.dx + col.dx, self.first_height_px - (v + cam.dy + col.dy))
    }
}

/// Component-wise median of offsets (`None` when empty).
pub fn median_offset(offsets: &[Offset]) -> Option<Offset> {
    let med = |mut v: Vec<f64>| -> Option<f64> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
    };
    Some(Offset {
        dx: med(offsets.iter().map(|o| o.dx).collect())?,
        dy: med(offsets.iter().map(|o| o.dy).collect())?,
    })
}

/// A column image: the camera images of one stop pasted at their (rounded) offsets,
/// averaged where they overlap. `origin` is the column-frame position of pixel (0, 0).
#[derive(Debug, Clone, PartialEq)]
pub struct ColumnImage {
    /// The pixels.
    pub image: GrayF32,
    /// Column-frame `(x, y)` of pixel (0, 0).
    pub origin: (i64, i64),
}

/// Composes a column from the images of one stop (`None` = missing, left empty) and the
/// camera offsets; all columns of a row get the same extent, so column pixel offsets are
/// column-frame offsets.
pub fn compose_column(
    images: &[Option<&GrayF32>],
    camera_offsets: &[Offset],
    image_w: usize,
    image_h: usize,
) -> ColumnImage {
    let placed: Vec<(i64, i64)> =
        camera_offsets.iter().map(|o| (o.dx.round() as i64, o.dy.round() as i64)).collect();
    let x0 = placed.iter().map(|p| p.0).min().unwrap_or(0).min(0);
    let y0 = placed.iter().map(|p| p.1).min().unwrap_or(0).min(0);
    let x1 = placed.iter().map(|p| p.0 + image_w as i64).max().unwrap_or(image_w as i64);
    let y1 = placed.iter().map(|p| p.1 + image_h as i64).max().unwrap_or(image_h as i64);
    let (w, h) = ((x1 - x0) as usize, (y1 - y0) as usize);
    let mut sum = vec![0.0f32; w * h];
    let mut count = vec![0u16; w * h];
    for (img, (px, py)) in images.iter().zip(&placed) {
        let Some(img) = img else { continue };
        for y in 0..img.h.min(image_h) {
            let row = ((py - y0) as usize + y) * w;
            for x in 0..img.w.min(image_w) {
                let i = row + (px - x0) as usize + x;
                sum[i] += img.at(x, y);
                count[i] += 1;
            }
        }
    }
    let data = sum.iter().zip(&count).map(|(s, c)| if *c > 0 { s / f32::from(*c) } else { 0.0 }).collect();
    ColumnImage { image: GrayF32 { w, h, data }, origin: (x0, y0) }
}

/// The observations of one image, as the row assembly reads them.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageObservations {
    /// Which image (its key).
    pub image: String,
    /// Stop index along the row.
    pub column: usize,
    /// Camera slot (0 = the lowest kept camera).
    pub slot: usize,
    /// Fruit kept by the per-image stage.
    pub fruit: Vec<FruitObs>,
    /// Ribbons seen.
    pub ribbons: Vec<RibbonObs>,
}

/// One fruit in the row frame, merged over the images that saw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RowFruit {
    /// Index in the row.
    pub id: usize,
    /// Row-frame x of the centre, pixels.
    pub x_px: f64,
    /// Row-frame y of the centre, pixels (up).
    pub y_px: f64,
    /// Radius, pixels (median over the observations the frame does not cut).
    pub r_px: f64,
    /// Radius, millimetres (same observations).
    pub r_mm: f64,
    /// Depth of the centre, metres (median).
    pub depth_m: f64,
    /// Images that saw it.
    pub observations: usize,
    /// The first image that saw it.
    pub image: String,
    /// Plot index (0 = before the first ribbon).
    pub plot: usize,
    /// Truss index, when in a truss.
    pub truss: Option<usize>,
}

/// A ribbon observation placed in the row frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RowRibbonObs {
    /// Row-frame x, pixels.
    pub x_px: f64,
    /// Row-frame y, pixels.
    pub y_px: f64,
    /// Class name.
    pub class: String,
}

struct Placed {
    x: f64,
    y: f64,
    obs: FruitObs,
    image: usize,
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        0.0
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Places every fruit observation in the row frame and merges those of one fruit.
pub fn merge_fruit(images: &[ImageObservations], layout: &RowLayout, merge_frac: f64) -> Vec<RowFruit> {
    let mut placed: Vec<Placed> = Vec::new();
    for (i, img) in images.iter().enumerate() {
        for f in &img.fruit {
            let (x, y) = layout.to_row(img.column, img.slot, f.u, f.v);
            placed.push(Placed { x, y, obs: *f, image: i });
        }
    }
    placed.sort_by(|a, b| a.x.total_cmp(&b.x));
    let max_r = placed.iter().map(|p| p.obs.r_px).fold(0.0, f64::max);
    let mut parent: Vec<usize> = (0..placed.len()).collect();
    for i in 0..placed.len() {
        for j in i + 1..placed.len() {
            if placed[j].x - placed[i].x > merge_frac * max_r {
                break;
            }
            let (a, b) = (&placed[i], &placed[j]);
            let limit = merge_frac * a.obs.r_px.min(b.obs.r_px);
            if a.image != b.image && (a.x - b.x).hypot(a.y - b.y) <= limit {
                let (ra, rb) = (find(&mut parent, i), find(&mut parent, j));
                parent[ra.max(rb)] = ra.min(rb);
            }
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<usize>> = std::collections::BTreeMap::new();
    for i in 0..placed.len() {
        let root = find(&mut parent, i);
        groups.entry(root).or_default().push(i);
    }
    let mut fruit: Vec<RowFruit> = groups
        .values()
        .map(|members| {
            let whole: Vec<&Placed> =
                members.iter().map(|i| &placed[*i]).filter(|p| !p.obs.at_border).collect();
            let chosen: Vec<&Placed> =
                if whole.is_empty() { members.iter().map(|i| &placed[*i]).collect() } else { whole };
            let n = chosen.len() as f64;
            let first = members.iter().map(|i| placed[*i].image).min().unwrap_or(0);
            RowFruit {
                id: 0,
                x_px: chosen.iter().map(|p| p.x).sum::<f64>() / n,
                y_px: chosen.iter().map(|p| p.y).sum::<f64>() / n,
                r_px: median(chosen.iter().map(|p| p.obs.r_px).collect()),
                r_mm: median(chosen.iter().map(|p| p.obs.r_mm).collect()),
                depth_m: median(chosen.iter().map(|p| p.obs.depth_m).collect()),
                observations: members.len(),
                image: images[first].image.clone(),
                plot: 0,
                truss: None,
            }
        })
        .collect();
    fruit.sort_by(|a, b| a.x_px.total_cmp(&b.x_px).then(a.y_px.total_cmp(&b.y_px)));
    for (i, f) in fruit.iter_mut().enumerate() {
        f.id = i;
    }
    fruit
}

/// Every ribbon observation in the row frame.
pub fn place_ribbons(images: &[ImageObservations], layout: &RowLayout) -> Vec<RowRibbonObs> {
    images
        .iter()
        .flat_map(|img| {
            img.ribbons.iter().map(move |r| {
                let (x_px, y_px) = layout.to_row(img.column, img.slot, r.u, r.v);
                RowRibbonObs { x_px, y_px, class: r.class.clone() }
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(u: f64, v: f64, at_border: bool) -> FruitObs {
        FruitObs { u, v, r_px: 10.0, r_mm: 30.0, depth_m: 0.5, arc_fraction: 1.0, at_border }
    }

    #[test]
    fn row_frame_origin_is_the_lower_left_of_the_first_image() {
        let layout = RowLayout {
            camera_offsets: vec![Offset { dx: 0.0, dy: 0.0 }, Offset { dx: 2.0, dy: -100.0 }],
            column_offsets: vec![Offset { dx: 0.0, dy: 0.0 }, Offset { dx: 50.0, dy: 1.0 }],
            first_height_px: 120.0,
        };
        assert_eq!(layout.to_row(0, 0, 0.0, 120.0), (0.0, 0.0));
        assert_eq!(layout.to_row(1, 1, 10.0, 20.0), (62.0, 199.0));
    }

    #[test]
    fn one_fruit_seen_twice_is_merged_and_the_uncut_view_wins() {
        let layout = RowLayout {
            camera_offsets: vec![Offset { dx: 0.0, dy: 0.0 }],
            column_offsets: vec![Offset { dx: 0.0, dy: 0.0 }, Offset { dx: 50.0, dy: 0.0 }],
            first_height_px: 100.0,
        };
        let mut cut = obs(1.0, 40.0, true);
        cut.r_px = 7.0;
        let images = vec![
            ImageObservations {
                image: "a".into(),
                column: 0,
                slot: 0,
                fruit: vec![obs(60.0, 40.0, false), obs(20.0, 40.0, false)],
                ribbons: vec![],
            },
            ImageObservations {
                image: "b".into(),
                column: 1,
                slot: 0,
                fruit: vec![obs(11.0, 41.0, false), cut],
                ribbons: vec![],
            },
        ];
        let fruit = merge_fruit(&images, &layout, 0.5);
        assert_eq!(fruit.len(), 3, "{fruit:?}");
        let merged = fruit.iter().find(|f| f.observations == 2).expect("merged");
        assert!((merged.x_px - 60.5).abs() < 1e-9 && merged.image == "a");
        let lone_cut = fruit.iter().find(|f| (f.x_px - 51.0).abs() < 1e-9).expect("cut fruit");
        assert_eq!(lone_cut.r_px, 7.0);
    }

    #[test]
    fn columns_average_overlaps() {
        let a = GrayF32 { w: 4, h: 4, data: vec![1.0; 16] };
        let b = GrayF32 { w: 4, h: 4, data: vec![0.0; 16] };
        let col = compose_column(
            &[Some(&a), Some(&b)],
            &[Offset { dx: 0.0, dy: 0.0 }, Offset { dx: 0.0, dy: -2.0 }],
            4,
            4,
        );
        assert_eq!((col.image.w, col.image.h, col.origin), (4, 6, (0, -2)));
        assert_eq!(col.image.at(0, 0), 0.0);
        assert_eq!(col.image.at(0, 2), 0.5);
        assert_eq!(col.image.at(0, 5), 1.0);
        let m = median_offset(&[
            Offset { dx: 1.0, dy: 5.0 },
            Offset { dx: 3.0, dy: 4.0 },
            Offset { dx: 2.0, dy: 9.0 },
        ]);
        assert_eq!(m, Some(Offset { dx: 2.0, dy: 5.0 }));
    }
}
