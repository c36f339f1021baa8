//! Circle per fruit: an algebraic fit on the fruit's contour, on the longest circular arc
//! when the fruit is partly hidden (seed 002, §2.3.1: "in the case of occluded tomatoes,
//! only the longest circular portion of the object contour is used for this fitting").

use image::GrayImage;
use imageproc::contours::{BorderType, find_contours};
use nalgebra::{Matrix3, Vector3};

/// Contour pixels are the centres of the mask's boundary pixels, which lie inside the true
/// edge of a digitised disc by about half a pixel on average; the fit adds this back.
/// Measured by `fitted_radius_of_digitised_discs_is_unbiased` over radii 6–40 px.
pub const CONTOUR_RADIUS_OFFSET_PX: f64 = 0.5;

/// Relative band of the first arc search (see [`fit_longest_arc`]).
const WIDE_TOL_FRAC: f64 = 0.32;

/// A circle in image pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    /// Centre x, pixels.
    pub cx: f64,
    /// Centre y, pixels.
    pub cy: f64,
    /// Radius, pixels.
    pub r: f64,
}

/// A circle fitted to a fruit contour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContourFit {
    /// The circle (radius corrected by [`CONTOUR_RADIUS_OFFSET_PX`]).
    pub circle: Circle,
    /// Share of the contour on the circular arc that was fitted (1 = the whole outline).
    pub arc_fraction: f64,
    /// Whether the outline touches the image border (the fruit is cut by the frame).
    pub at_border: bool,
}

/// Parameters of the longest-arc fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcParams {
    /// A contour point is on the circle when `|d − r| ≤ max(tol_px, tol_frac·r)`.
    pub tol_px: f64,
    /// See `tol_px`.
    pub tol_frac: f64,
    /// Fewest contour points to fit.
    pub min_points: usize,
    /// Refits on the longest arc at most this often.
    pub iterations: usize,
}

impl Default for ArcParams {
    fn default() -> Self {
        // 1 px absorbs digitisation; 8 % of r keeps slightly oval fruit on one arc.
        Self { tol_px: 1.0, tol_frac: 0.08, min_points: 8, iterations: 8 }
    }
}

/// Kåsa's algebraic fit: least squares of `x² + y² + D·x + E·y + F = 0` (points centred
/// first for conditioning). `None` for fewer than 3 points or collinear points.
pub fn fit_circle_algebraic(points: &[(f64, f64)]) -> Option<Circle> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
    let (mx, my) = (mx / n, my / n);
    let mut ata = Matrix3::<f64>::zeros();
    let mut atb = Vector3::<f64>::zeros();
    for &(x, y) in points {
        let (x, y) = (x - mx, y - my);
        let row = Vector3::new(x, y, 1.0);
        ata += row * row.transpose();
        atb -= row * (x * x + y * y);
    }
    let sol = ata.lu().solve(&atb)?;
    let (cx, cy) = (-sol[0] / 2.0, -sol[1] / 2.0);
    let r2 = cx * cx + cy * cy - sol[2];
    (r2.is_finite() && r2 > 0.0).then(|| Circle { cx: cx + mx, cy: cy + my, r: r2.sqrt() })
}

/// The longest run of consecutive `true` in a closed sequence: `(start, len)`.
fn longest_circular_run(flags: &[bool]) -> (usize, usize) {
    let n = flags.len();
    if flags.iter().all(|f| *f) {
        return (0, n);
    }
    let Some(first_false) = flags.iter().position(|f| !*f) else { return (0, 0) };
    let (mut best, mut cur_start, mut cur_len) = ((0, 0), 0, 0);
    for k in 1..=n {
        let i = (first_false + k) % n;
        if flags[i] {
            if cur_len == 0 {
                cur_start = i;
            }
            cur_len += 1;
            if cur_len > best.1 {
                best = (cur_start, cur_len);
            }
        } else {
            cur_len = 0;
        }
    }
    best
}

/// Fits a circle to an ordered closed contour: points on the image border (hidden by the
/// frame) never count; then the longest arc of points within tolerance of the current fit
/// is refitted until it stops growing.
pub fn fit_longest_arc(
    contour: &[(f64, f64)],
    image_w: u32,
    image_h: u32,
    params: &ArcParams,
) -> Option<ContourFit> {
    let (w, h) = (f64::from(image_w) - 1.0, f64::from(image_h) - 1.0);
    let on_border = |p: &(f64, f64)| p.0 <= 0.0 || p.1 <= 0.0 || p.0 >= w || p.1 >= h;
    let at_border = contour.iter().any(on_border);
    let visible: Vec<bool> = contour.iter().map(|p| !on_border(p)).collect();
    let usable: Vec<(f64, f64)> =
        contour.iter().zip(&visible).filter(|(_, v)| **v).map(|(p, _)| *p).collect();
    if usable.len() < params.min_points {
        return None;
    }
    let mut circle = fit_circle_algebraic(&usable)?;
    let mut arc_len = usable.len();
    for i in 0..params.iterations {
        // A wide band first (a fit over an occluded outline is pulled well off the arc),
        // halved each round down to the tolerance.
        let frac = params.tol_frac.max(WIDE_TOL_FRAC * 0.5f64.powi(i as i32));
        let tol = params.tol_px.max(frac * circle.r);
        let on_arc: Vec<bool> = contour
            .iter()
            .zip(&visible)
            .map(|(p, v)| *v && ((p.0 - circle.cx).hypot(p.1 - circle.cy) - circle.r).abs() <= tol)
            .collect();
        let (start, len) = longest_circular_run(&on_arc);
        if len < params.min_points {
            break;
        }
        let arc: Vec<(f64, f64)> = (0..len).map(|k| contour[(start + k) % contour.len()]).collect();
        let Some(refit) = fit_circle_algebraic(&arc) else { break };
        let done = len == arc_len && frac <= params.tol_frac;
        circle = refit;
        arc_len = len;
        if done {
            break;
        }
    }
    circle.r += CONTOUR_RADIUS_OFFSET_PX;
    Some(ContourFit { circle, arc_fraction: arc_len as f64 / contour.len() as f64, at_border })
}

/// The outer contour of a binary mask image (non-zero = inside), the longest one when the
/// mask has several parts, as pixel centres in order.
pub fn outer_contour(mask: &GrayImage) -> Vec<(f64, f64)> {
    find_contours::<i32>(mask)
        .into_iter()
        .filter(|c| c.border_type == BorderType::Outer)
        .max_by_key(|c| c.points.len())
        .map(|c| c.points.iter().map(|p| (f64::from(p.x), f64::from(p.y))).collect())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(w: u32, h: u32, cx: f64, cy: f64, r: f64) -> GrayImage {
        GrayImage::from_fn(w, h, |x, y| {
            let d = (f64::from(x) - cx).hypot(f64::from(y) - cy);
            image::Luma([if d <= r { 255 } else { 0 }])
        })
    }

    #[test]
    fn algebraic_fit_recovers_exact_points() {
        let pts: Vec<(f64, f64)> = (0..20)
            .map(|i| {
                let a = f64::from(i) * 0.3;
                (10.0 + 5.0 * a.cos(), -3.0 + 5.0 * a.sin())
            })
            .collect();
        let c = fit_circle_algebraic(&pts).expect("fit");
        assert!((c.cx - 10.0).abs() < 1e-9 && (c.cy + 3.0).abs() < 1e-9 && (c.r - 5.0).abs() < 1e-9);
        assert!(fit_circle_algebraic(&[(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)]).is_none());
    }

    #[test]
    fn fitted_radius_of_digitised_discs_is_unbiased() {
        let mut worst: f64 = 0.0;
        for r in [6.0, 9.5, 14.2, 22.0, 40.0] {
            let img = disc(100, 100, 50.3, 49.6, r);
            let fit = fit_longest_arc(&outer_contour(&img), 100, 100, &ArcParams::default()).expect("fit");
            worst = worst.max((fit.circle.r - r).abs() / r);
            assert!((fit.circle.cx - 50.3).abs() < 0.2 && (fit.circle.cy - 49.6).abs() < 0.2);
            assert!(!fit.at_border && fit.arc_fraction > 0.95);
        }
        assert!(worst < 0.03, "worst relative radius error {worst}");
    }

    #[test]
    fn fruit_cut_by_the_frame_uses_the_visible_arc() {
        let img = disc(60, 60, 10.0, 30.0, 15.0);
        let fit = fit_longest_arc(&outer_contour(&img), 60, 60, &ArcParams::default()).expect("fit");
        assert!(fit.at_border);
        assert!((fit.circle.r - 15.0).abs() < 0.6, "r = {}", fit.circle.r);
        assert!((fit.circle.cx - 10.0).abs() < 0.6);
    }

    #[test]
    fn occluded_fruit_uses_the_longest_circular_arc() {
        // A disc with a rectangular bite taken out by an occluder.
        let mut img = disc(80, 80, 40.0, 40.0, 20.0);
        for y in 0..80 {
            for x in 45..80 {
                img.put_pixel(x, y, image::Luma([0]));
            }
        }
        let fit = fit_longest_arc(&outer_contour(&img), 80, 80, &ArcParams::default()).expect("fit");
        assert!((fit.circle.r - 20.0).abs() < 0.8, "r = {}", fit.circle.r);
        assert!((fit.circle.cx - 40.0).abs() < 0.8, "cx = {}", fit.circle.cx);
        assert!(fit.arc_fraction < 0.9);
        // A plain fit over the whole outline would be pulled well inside.
        let all = fit_circle_algebraic(&outer_contour(&img)).expect("fit");
        assert!((all.r - 20.0).abs() > 1.5);
    }

    #[test]
    fn circular_runs_wrap_around() {
        assert_eq!(longest_circular_run(&[true, false, true, true, false, true, true]), (5, 3));
        assert_eq!(longest_circular_run(&[true; 3]), (0, 3));
        assert_eq!(longest_circular_run(&[false; 3]), (0, 0));
    }
}
