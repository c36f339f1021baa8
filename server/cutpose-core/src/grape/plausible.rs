//! Is a segmented cut-point region plausible for **this** cluster? (issue 19)
//!
//! Seed 001's filters (below the centre, 45° from the top point) keep any stem-class region
//! up and roughly above the cluster, including a neighbour's stem and a mislabelled patch;
//! where a leaf hides the cluster's own stem such a region wins and the answer is a
//! confident `segmented` point centimetres off. A region also has to be:
//!
//! 1. **connected towards the cluster's top**: its nearest pixel lies within the upper-centre
//!    band's half-width (where along the top the stem may attach,
//!    [`super::regions::upper_centre_top`]) plus one label-map cell of the top point;
//! 2. **at the cluster's depth**: the stem hangs over the cluster, so its depth lies between
//!    one half-width `r` in front of the cluster's front face (the cluster's depth statistic,
//!    `Z_c`; a stem leaning towards the camera) and its back face plus `r`: `[Z_c − r,
//!    Z_c + 3r]`, taking the cluster as deep as it is wide (`2r`);
//! 3. **near the top, for the cluster's size**: the region's cut point lies within the
//!    cluster's larger side (metres, at `Z_c`) of the top point in 3D.
//!
//! Checks 2 and 3 need the cluster's depth; without it only check 1 applies.

use nalgebra::Point3;

use super::regions::{Region, nearest_distance_px};

/// What the checks compare against, for one cluster.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClusterBounds {
    /// The cluster's top point, image pixels.
    pub top_px: [f64; 2],
    /// Farthest the region's nearest pixel may be from `top_px`, pixels.
    pub max_gap_px: f64,
    /// The cluster's depth statistic and its 3D top point, with its half-width and larger
    /// side, metres; `None` without cluster depth.
    pub metric: Option<MetricBounds>,
}

/// The 3D part of [`ClusterBounds`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricBounds {
    /// The cluster's Z (front face), metres.
    pub z_m: f64,
    /// The top point, camera frame, metres.
    pub top_m: Point3<f64>,
    /// Half the cluster's width, metres.
    pub half_width_m: f64,
    /// The cluster's larger side, metres.
    pub size_m: f64,
}

/// Why a region is not this cluster's stem.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Implausible {
    /// Not connected towards the top point.
    Detached {
        /// Gap from the top point, pixels.
        gap_px: f64,
        /// Limit, pixels.
        max_px: f64,
    },
    /// At another depth than the cluster.
    OtherDepth {
        /// Region Z minus cluster Z, metres.
        dz_m: f64,
        /// Allowed range of that difference, metres.
        range_m: [f64; 2],
    },
    /// Too far from the top point for the cluster's size.
    TooFar {
        /// 3D distance to the top point, metres.
        distance_m: f64,
        /// Limit, metres.
        max_m: f64,
    },
}

impl std::fmt::Display for Implausible {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Detached { gap_px, max_px } => {
                write!(f, "{gap_px:.0} px from the cluster's top (at most {max_px:.0} px)")
            }
            Self::OtherDepth { dz_m, range_m } => write!(
                f,
                "{:+.0} mm off the cluster's depth (allowed {:+.0} to {:+.0} mm)",
                dz_m * 1e3,
                range_m[0] * 1e3,
                range_m[1] * 1e3
            ),
            Self::TooFar { distance_m, max_m } => {
                write!(f, "{:.0} mm from the cluster's top (at most {:.0} mm)", distance_m * 1e3, max_m * 1e3)
            }
        }
    }
}

impl Implausible {
    /// A short key for `extra.stem_regions_dropped`.
    pub fn key(&self) -> &'static str {
        match self {
            Self::Detached { .. } => "detached",
            Self::OtherDepth { .. } => "other_depth",
            Self::TooFar { .. } => "too_far",
        }
    }
}

/// Checks a region whose cut point (depth statistic) is `point` (module doc).
pub fn check(
    region: &Region,
    point: Option<&Point3<f64>>,
    bounds: &ClusterBounds,
) -> Result<(), Implausible> {
    let gap_px = nearest_distance_px(region, bounds.top_px);
    if gap_px > bounds.max_gap_px {
        return Err(Implausible::Detached { gap_px, max_px: bounds.max_gap_px });
    }
    let (Some(m), Some(p)) = (&bounds.metric, point) else {
        return Ok(());
    };
    let dz_m = p.z - m.z_m;
    let range_m = [-m.half_width_m, 3.0 * m.half_width_m];
    if !(range_m[0]..=range_m[1]).contains(&dz_m) {
        return Err(Implausible::OtherDepth { dz_m, range_m });
    }
    let distance_m = (p - m.top_m).norm();
    if distance_m > m.size_m {
        return Err(Implausible::TooFar { distance_m, max_m: m.size_m });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bounds() -> ClusterBounds {
        ClusterBounds {
            top_px: [100.0, 100.0],
            max_gap_px: 20.0,
            metric: Some(MetricBounds {
                z_m: 0.5,
                top_m: Point3::new(0.0, 0.0, 0.5),
                half_width_m: 0.04,
                size_m: 0.12,
            }),
        }
    }

    #[test]
    fn each_check_by_hand() {
        let near = Region::new(vec![(100, 90), (100, 60)]);
        let b = bounds();
        assert_eq!(check(&near, Some(&Point3::new(0.0, -0.03, 0.53)), &b), Ok(()));
        // 30 px above the top: detached.
        let far = Region::new(vec![(100, 70), (100, 40)]);
        assert!(matches!(check(&far, None, &b), Err(Implausible::Detached { .. })));
        // 13 cm behind the front face (limit 3 · 4 cm): another depth; 5 cm in front too.
        let behind = check(&near, Some(&Point3::new(0.0, -0.03, 0.63)), &b);
        assert!(matches!(behind, Err(Implausible::OtherDepth { .. })), "{behind:?}");
        assert!(check(&near, Some(&Point3::new(0.0, -0.03, 0.45)), &b).is_err());
        // 13 cm up at the right depth: too far for a 12 cm cluster.
        let up = check(&near, Some(&Point3::new(0.0, -0.13, 0.52)), &b);
        assert!(matches!(up, Err(Implausible::TooFar { .. })), "{up:?}");
        // Without cluster depth only the gap counts.
        let flat = ClusterBounds { metric: None, ..b };
        assert_eq!(check(&near, Some(&Point3::new(0.0, -0.13, 0.9)), &flat), Ok(()));
        assert!(up.expect_err("too far").to_string().contains("mm from the cluster's top"));
    }
}
