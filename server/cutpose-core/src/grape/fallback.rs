//! The two fallbacks when no cut point is segmented (SPEC P2 step 5, seed 001 §2.2.4).
//!
//! # Grape-only
//! "15 mm above the Y-coordinate value of the top point of the harvest grape bunch"; X the
//! bunch's X; Z the bunch's Z plus 45 mm. The bunch's X and Z are its depth statistic
//! (`depth_stats`) over the target's grape pixels; its top point is the topmost of those
//! pixels whose depth lies in the statistic's ±5 cm window, deprojected at the bunch's Z
//! (a lone pixel's own depth at the bunch's silhouette is the least reliable one there is).
//!
//! # Grape & branch
//! Branch pixels → 3D points → statistical outlier removal → Euclidean clustering → for
//! each branch cluster, its point nearest (3D) to the bunch's top point `T`. A cluster is
//! dropped when that nearest point is lower than `T` (larger camera y), or when the line
//! from `T` to it is more than 45° off vertical. We read the paper's "slope … exceeds 45
//! degrees" as the angle from vertical, measured in the camera x–y plane — the same rule as
//! the cut-point regions: a bunch hangs below the branch bearing it, so the branch directly
//! above (a vertical line) is the one wanted, not one to drop. Of the clusters left, the
//! nearest is the "near branch" `N`, and the cut point is the midpoint of `N` and `T`: the
//! paper's "midpoint of the predicted branch" read as the middle of the stem that spans
//! from the bunch's top to the near branch (the branch itself is no place to cut).
//!
//! Statistical outlier removal follows PCL's `StatisticalOutlierRemoval`: each point's mean
//! distance to its `k` nearest neighbours; points further than `mean + std_ratio·std` (sample
//! standard deviation over all points) are dropped. Euclidean clustering follows PCL's
//! `EuclideanClusterExtraction`: region growing over neighbours within `tolerance_m`,
//! clusters of fewer than `min_points` dropped. Both use `kiddo`'s k-d tree.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;
use serde::Serialize;

use super::regions::angle_from_vertical_deg;

/// The grape-only cut point: `up_m` above the bunch's top point, `behind_m` behind its Z, at
/// its X (camera frame, metres; "up" is −y).
pub fn grape_only_cut_point(
    cluster_x_m: f64,
    top_y_m: f64,
    cluster_z_m: f64,
    up_m: f64,
    behind_m: f64,
) -> Point3<f64> {
    Point3::new(cluster_x_m, top_y_m - up_m, cluster_z_m + behind_m)
}

/// Indices of the points kept by statistical outlier removal (see the module doc).
///
/// With fewer than 3 points nothing is removed (no statistic to speak of); `k` is capped at
/// `points.len() − 1`.
pub fn statistical_outlier_removal(points: &[[f64; 3]], k: usize, std_ratio: f64) -> Vec<usize> {
    let n = points.len();
    if n < 3 || k == 0 {
        return (0..n).collect();
    }
    let k = k.min(n - 1);
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(points) else {
        return (0..n).collect();
    };
    let Some(k_plus_self) = NonZeroUsize::new(k + 1) else {
        return (0..n).collect();
    };
    let mean_dist: Vec<f64> = points
        .iter()
        .map(|p| {
            let nn = tree.query(p).nearest_n::<SquaredEuclidean<f64>>(k_plus_self).execute();
            // The query point itself comes first (distance 0); a duplicate may stand in for
            // it, at the same distance, so dropping the first result is exact either way.
            let sum: f64 = nn.iter().skip(1).map(|r| r.distance.max(0.0).sqrt()).sum();
            sum / nn.len().saturating_sub(1).max(1) as f64
        })
        .collect();
    let mean = mean_dist.iter().sum::<f64>() / n as f64;
    let var = mean_dist.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let threshold = mean + std_ratio * var.sqrt();
    (0..n).filter(|&i| mean_dist[i] <= threshold).collect()
}

/// Euclidean clusters of `points` (indices), largest first; clusters smaller than
/// `min_points` are dropped.
pub fn euclidean_clusters(points: &[[f64; 3]], tolerance_m: f64, min_points: usize) -> Vec<Vec<usize>> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(points) else {
        return Vec::new();
    };
    let r2 = tolerance_m * tolerance_m;
    let mut visited = vec![false; n];
    let mut clusters = Vec::new();
    for seed in 0..n {
        if visited[seed] {
            continue;
        }
        visited[seed] = true;
        let mut cluster = vec![seed];
        let mut i = 0;
        while i < cluster.len() {
            let p = &points[cluster[i]];
            for r in tree.query(p).within::<SquaredEuclidean<f64>>(r2).unsorted().execute() {
                let j = r.item as usize;
                if j < n && !visited[j] {
                    visited[j] = true;
                    cluster.push(j);
                }
            }
            i += 1;
        }
        if cluster.len() >= min_points.max(1) {
            clusters.push(cluster);
        }
    }
    clusters.sort_by_key(|c| std::cmp::Reverse(c.len()));
    clusters
}

/// Why a branch cluster was or was not taken as the near branch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BranchVerdict {
    /// Its nearest point is the nearest of all kept clusters: the near branch.
    NearBranch,
    /// Kept by the filters but another cluster is nearer.
    Farther,
    /// Its nearest point is lower than the bunch's top point.
    Lower,
    /// The line from the top point to its nearest point is too far off vertical.
    TooSlanted,
}

/// One branch cluster's nearest point to the bunch's top point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BranchCandidate {
    /// The nearest point, camera frame, metres.
    pub nearest_m: [f64; 3],
    /// Its distance to the top point, metres.
    pub distance_m: f64,
    /// Points in the cluster.
    pub points: usize,
    /// The verdict.
    pub verdict: BranchVerdict,
}

/// The near branch among `clusters` (each a list of points) for the bunch's top point `top`,
/// and every cluster's candidate (same order as `clusters`).
pub fn near_branch(
    clusters: &[Vec<Point3<f64>>],
    top: &Point3<f64>,
    max_angle_deg: f64,
) -> (Option<usize>, Vec<BranchCandidate>) {
    let mut candidates: Vec<BranchCandidate> = Vec::with_capacity(clusters.len());
    for cluster in clusters {
        let Some(nearest) =
            cluster.iter().min_by(|a, b| (*a - top).norm_squared().total_cmp(&(*b - top).norm_squared()))
        else {
            continue;
        };
        let verdict = if nearest.y > top.y {
            BranchVerdict::Lower
        } else if angle_from_vertical_deg([top.x, top.y], [nearest.x, nearest.y]) > max_angle_deg {
            BranchVerdict::TooSlanted
        } else {
            BranchVerdict::Farther
        };
        candidates.push(BranchCandidate {
            nearest_m: [nearest.x, nearest.y, nearest.z],
            distance_m: (nearest - top).norm(),
            points: cluster.len(),
            verdict,
        });
    }
    let best = (0..candidates.len())
        .filter(|&i| candidates[i].verdict == BranchVerdict::Farther)
        .min_by(|&a, &b| candidates[a].distance_m.total_cmp(&candidates[b].distance_m));
    if let Some(i) = best {
        candidates[i].verdict = BranchVerdict::NearBranch;
    }
    (best, candidates)
}

/// The grape & branch cut point: the midpoint of the near branch's nearest point and `top`.
pub fn grape_branch_cut_point(near: &BranchCandidate, top: &Point3<f64>) -> Point3<f64> {
    nalgebra::center(&Point3::from(near.nearest_m), top)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grape_only_offsets() {
        let p = grape_only_cut_point(0.01, -0.05, 0.5, 0.015, 0.045);
        assert_eq!(p, Point3::new(0.01, -0.065, 0.545));
    }

    #[test]
    fn outlier_removal_drops_the_far_point() {
        // A 5×5 grid of 1 cm spacing and one point 50 cm away.
        let mut pts: Vec<[f64; 3]> =
            (0..5).flat_map(|i| (0..5).map(move |j| [i as f64 * 0.01, j as f64 * 0.01, 0.5])).collect();
        pts.push([0.5, 0.5, 1.0]);
        let kept = statistical_outlier_removal(&pts, 4, 1.0);
        assert!(!kept.contains(&25));
        assert!(kept.contains(&12), "the grid centre stays");
        // Hand-checkable: 3 points on a line at 0, 1, 10 with k = 1: mean NN distances 1, 1, 9;
        // mean 11/3, sample std = sqrt(((8/3)²·2 + (16/3)²)/2) = 4.6188; threshold 8.285 → the
        // far point (9) goes.
        let line = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [10.0, 0.0, 0.0]];
        assert_eq!(statistical_outlier_removal(&line, 1, 1.0), vec![0, 1]);
        assert_eq!(statistical_outlier_removal(&line, 1, 2.0), vec![0, 1, 2]);
        assert_eq!(statistical_outlier_removal(&line[..2], 1, 1.0), vec![0, 1]);
    }

    #[test]
    fn clustering_splits_by_tolerance_and_drops_small_clusters() {
        let mut pts: Vec<[f64; 3]> = (0..10).map(|i| [i as f64 * 0.005, 0.0, 0.5]).collect(); // 0..45 mm
        pts.extend((0..6).map(|i| [0.2 + i as f64 * 0.005, 0.0, 0.5])); // a second branch
        pts.push([0.5, 0.5, 0.5]); // a lone point
        let c = euclidean_clusters(&pts, 0.006, 3);
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].len(), 10);
        let mut second = c[1].clone();
        second.sort_unstable();
        assert_eq!(second, (10..16).collect::<Vec<_>>());
        // Tolerance below the spacing: every point alone, all dropped.
        assert!(euclidean_clusters(&pts, 0.004, 2).is_empty());
        assert_eq!(euclidean_clusters(&pts, 0.004, 1).len(), 17);
    }

    #[test]
    fn near_branch_filters_lower_and_slanted_and_takes_the_nearest() {
        let top = Point3::new(0.0, 0.0, 0.5);
        let bar = |x0: f64, y: f64| -> Vec<Point3<f64>> {
            (0..5).map(|i| Point3::new(x0 + i as f64 * 0.01, y, 0.5)).collect()
        };
        let clusters = vec![
            bar(-0.02, -0.06), // straight above, nearest point (0, −0.06): 6 cm
            bar(-0.02, -0.03), // straight above, 3 cm: the near branch
            bar(-0.02, 0.02),  // below the top point
            bar(0.10, -0.02),  // above but 79° off vertical
        ];
        let (best, cands) = near_branch(&clusters, &top, 45.0);
        assert_eq!(best, Some(1));
        let verdicts: Vec<BranchVerdict> = cands.iter().map(|c| c.verdict).collect();
        assert_eq!(
            verdicts,
            vec![
                BranchVerdict::Farther,
                BranchVerdict::NearBranch,
                BranchVerdict::Lower,
                BranchVerdict::TooSlanted
            ]
        );
        let cut = grape_branch_cut_point(&cands[1], &top);
        assert!((cut - Point3::new(0.0, -0.015, 0.5)).norm() < 1e-12);
        let (none, _) = near_branch(&clusters[2..], &top, 45.0);
        assert_eq!(none, None);
    }
}
