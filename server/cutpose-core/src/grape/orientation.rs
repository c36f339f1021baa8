//! The stem direction from the 3D points of the segmented stem pixels.
//!
//! The principal axis of the points (largest eigenvector of their covariance, nalgebra's
//! `SymmetricEigen`), oriented upward (negative camera y). The segmenter's coarse labels
//! (a 32×32 map over the ROI) put a few rows of branch and cluster pixels at both ends of
//! a stem region; they lie within the ±5 cm window but centimetres off the stem's line and
//! tilt a plain principal axis by several degrees. [`stem_direction`] therefore fits by
//! least trimmed squares: concentration steps refit on the `TRIM_KEEP` (75 %) of the points
//! nearest the current axis until that set stops changing (at most `TRIM_ROUNDS`), then
//! one reweighting refit on every point within `TRIM_FACTOR` × the median distance (at
//! least `TRIM_FLOOR_M`). It is kept on its own so a robust line fit
//! (`fusion::fit_line_robust`) can replace it.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

/// The principal axis of a point set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrincipalAxis {
    /// Unit direction, `y ≤ 0` (upward in the camera frame).
    pub direction: Vector3<f64>,
    /// Centroid, camera frame, metres.
    pub centroid: Point3<f64>,
    /// Largest over second-largest covariance eigenvalue (∞ for collinear points is capped
    /// at `f64::MAX`): how line-like the points are.
    pub elongation: f64,
    /// Standard deviation along the axis, metres.
    pub length_std_m: f64,
}

/// The principal axis of `points`, or `None` with fewer than 2 distinct finite points.
pub fn principal_axis(points: &[Point3<f64>]) -> Option<PrincipalAxis> {
    let finite: Vec<&Point3<f64>> = points.iter().filter(|p| p.iter().all(|v| v.is_finite())).collect();
    if finite.len() < 2 {
        return None;
    }
    let n = finite.len() as f64;
    let centroid = Point3::from(finite.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords) / n);
    let mut cov = Matrix3::zeros();
    for p in &finite {
        let d = *p - centroid;
        cov += d * d.transpose();
    }
    cov /= n;
    let eig = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let (l1, l2) = (eig.eigenvalues[order[0]], eig.eigenvalues[order[1]].max(0.0));
    if l1.is_nan() || l1 <= 0.0 {
        return None;
    }
    let mut direction: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
    let norm = direction.norm();
    if !(norm > 0.0 && norm.is_finite()) {
        return None;
    }
    direction /= norm;
    if direction.y > 0.0 {
        direction = -direction;
    }
    let elongation = if l2 > 0.0 { (l1 / l2).min(f64::MAX) } else { f64::MAX };
    Some(PrincipalAxis { direction, centroid, elongation, length_std_m: l1.sqrt() })
}

/// Points further from the first axis than this many median distances are trimmed.
pub const TRIM_FACTOR: f64 = 2.5;
/// The trimming distance is never below this, metres (depth noise of a good sensor).
pub const TRIM_FLOOR_M: f64 = 0.001;
/// At most this many trimmed refits.
pub const TRIM_ROUNDS: usize = 10;
/// Share of the points each trimmed refit keeps (the nearest to the current axis).
pub const TRIM_KEEP: f64 = 0.75;

/// Distance of `p` from the line through `axis.centroid` along `axis.direction`, metres.
pub fn distance_from_axis_m(axis: &PrincipalAxis, p: &Point3<f64>) -> f64 {
    let d = p - axis.centroid;
    (d - axis.direction * d.dot(&axis.direction)).norm()
}

/// The stem direction (unit, upward) from its 3D points (module doc: trimmed refits),
/// when they are line-like enough: at least `min_points` points and an elongation of at
/// least `min_elongation`, both after trimming.
pub fn stem_direction(
    points: &[Point3<f64>],
    min_points: usize,
    min_elongation: f64,
) -> Option<PrincipalAxis> {
    let min_points = min_points.max(2);
    if points.len() < min_points {
        return None;
    }
    let mut axis = principal_axis(points)?;
    // Least-trimmed-squares concentration steps: refit on the `TRIM_KEEP` share of points
    // nearest the current axis until that set stops changing.
    let keep = ((TRIM_KEEP * points.len() as f64).ceil() as usize).clamp(min_points, points.len());
    let mut order: Vec<usize> = (0..points.len()).collect();
    let mut previous: Vec<usize> = Vec::new();
    for _ in 0..TRIM_ROUNDS {
        let dist: Vec<f64> = points.iter().map(|p| distance_from_axis_m(&axis, p)).collect();
        order.sort_unstable_by(|&a, &b| dist[a].total_cmp(&dist[b]));
        let mut subset = order[..keep].to_vec();
        subset.sort_unstable();
        if subset == previous {
            break;
        }
        let chosen: Vec<Point3<f64>> = subset.iter().map(|&i| points[i]).collect();
        axis = principal_axis(&chosen)?;
        previous = subset;
    }
    // Reweighting: every point within `TRIM_FACTOR` median distances of that axis.
    let mut dist: Vec<f64> = points.iter().map(|p| distance_from_axis_m(&axis, p)).collect();
    let mid = dist.len() / 2;
    let (_, median, _) = dist.select_nth_unstable_by(mid, f64::total_cmp);
    let threshold = (TRIM_FACTOR * *median).max(TRIM_FLOOR_M);
    let inliers: Vec<Point3<f64>> =
        points.iter().filter(|p| distance_from_axis_m(&axis, p) <= threshold).copied().collect();
    if inliers.len() >= min_points {
        axis = principal_axis(&inliers)?;
    }
    (axis.elongation >= min_elongation).then_some(axis)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_of_a_tilted_line_is_found_and_points_up() {
        let dir = Vector3::new(0.3, -0.9, 0.2).normalize();
        // Points listed bottom to top and top to bottom give the same upward answer.
        let pts: Vec<Point3<f64>> = (0..21)
            .map(|i| Point3::new(0.0, 0.0, 0.5) + dir * (i as f64 - 10.0) * 0.002)
            .chain((0..21).map(|i| Point3::new(0.0005, 0.0, 0.5) + dir * (10.0 - i as f64) * 0.002))
            .collect();
        let a = principal_axis(&pts).expect("axis");
        assert!((a.direction - dir).norm() < 1e-3, "{:?}", a.direction);
        assert!(a.direction.y <= 0.0);
        assert!(a.elongation > 100.0);
    }

    #[test]
    fn trimming_removes_off_line_ends() {
        // A vertical stem 10 mm wide, 40 mm long at z = 0.52, with a row of branch points
        // 2 cm behind at its top and cluster points 2 cm in front at its bottom.
        let mut pts: Vec<Point3<f64>> = (0..40)
            .flat_map(|j| (0..10).map(move |i| Point3::new(i as f64 * 0.001, -(j as f64) * 0.001, 0.52)))
            .collect();
        pts.extend((0..10).flat_map(|i| {
            (0..3).map(move |j| Point3::new(i as f64 * 0.001, -0.041 - j as f64 * 0.001, 0.54))
        }));
        pts.extend((0..10).flat_map(|i| {
            (0..3).map(move |j| Point3::new(i as f64 * 0.001, 0.001 + j as f64 * 0.001, 0.50))
        }));
        let plain = principal_axis(&pts).expect("axis").direction;
        let trimmed = stem_direction(&pts, 5, 2.0).expect("axis").direction;
        let up = Vector3::new(0.0, -1.0, 0.0);
        assert!(plain.angle(&up).to_degrees() > 5.0, "the ends tilt the plain axis");
        assert!(trimmed.angle(&up).to_degrees() < 1.0, "{trimmed:?}");
    }

    #[test]
    fn blobs_and_tiny_sets_give_no_direction() {
        assert!(principal_axis(&[Point3::new(0.0, 0.0, 0.5)]).is_none());
        assert!(principal_axis(&[Point3::new(0.0, 0.0, 0.5); 5]).is_none());
        let square: Vec<Point3<f64>> = (0..5)
            .flat_map(|i| (0..5).map(move |j| Point3::new(i as f64 * 0.001, j as f64 * 0.001, 0.5)))
            .collect();
        let a = principal_axis(&square).expect("axis");
        assert!(a.elongation < 1.01);
        assert!(stem_direction(&square, 3, 2.0).is_none());
        let line: Vec<Point3<f64>> = (0..5).map(|j| Point3::new(0.0, j as f64 * 0.01, 0.5)).collect();
        let d = stem_direction(&line, 3, 2.0).expect("direction").direction;
        assert!((d - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-9);
        assert!(stem_direction(&line, 6, 2.0).is_none());
    }
}
