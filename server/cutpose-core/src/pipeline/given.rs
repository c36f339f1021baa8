//! Bring your own 2D (issue 13): boxes and keypoints a client found itself (on its own
//! accelerator, or a test's planted truth) go straight to P1's geometry — the depth fusion
//! and the cut pose — and no model runs.
//!
//! Keypoints come in SPEC P1 order, exactly [`KEYPOINT_ROLES`]: branch point, abscission,
//! calyx, fruit centre. Each is `[u, v, score]` in pixels of the frame; `sigma_px`
//! optionally gives each its one-sigma 2D error `[σu, σv]` (else the fusion's
//! `keypoint_sigma_px`).

use serde::Deserialize;

use super::tomato::{ImageKeypoint, KEYPOINT_ROLES, TomatoParams, build_target};
use super::{PipelineError, Timings};
use crate::boxes::{BBox, Detection};
use crate::decode::Object;
use crate::frame::Frame;
use crate::target::Target;

/// Most targets one request may bring (the fusion costs up to ~1 ms each).
pub const MAX_GIVEN_TARGETS: usize = 256;

/// One target found by the client: a box and P1's four keypoints.
#[derive(Debug, Clone, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GivenTarget {
    /// `[x1, y1, x2, y2]`, pixels of the frame (edges: `0 ≤ x1 < x2 ≤ width`), inside it.
    pub bbox: [f64; 4],
    /// Class name echoed in the answer (default `tomato`).
    #[serde(default = "default_class")]
    pub class: String,
    /// Class index echoed in the answer (default 0).
    #[serde(default)]
    pub class_id: usize,
    /// Detection confidence, `[0, 1]` (default 1).
    #[serde(default = "default_score")]
    pub score: f64,
    /// `[[u, v, score], …]`, pixels and `[0, 1]`: exactly four, branch point, abscission,
    /// calyx, fruit centre (SPEC P1 order).
    pub keypoints: Vec<[f64; 3]>,
    /// Optional `[[σu, σv], …]`, one per keypoint, pixels: each keypoint's one-sigma 2D error
    /// (e.g. a SimCC model's spread). Absent: the fusion's default (1 px).
    #[serde(default)]
    pub sigma_px: Option<Vec<[f64; 2]>>,
}

/// The class of a given target that names none.
pub const DEFAULT_CLASS: &str = "tomato";

fn default_class() -> String {
    DEFAULT_CLASS.to_string()
}

fn default_score() -> f64 {
    1.0
}

/// Why given targets are refused; the message names the target and the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GivenTargetError {
    /// More targets than [`MAX_GIVEN_TARGETS`].
    #[error("options.targets holds {0} targets, at most {MAX_GIVEN_TARGETS} are accepted")]
    TooMany(usize),
    /// One target is malformed.
    #[error("options.targets[{index}]: {what}")]
    Invalid {
        /// Position in the list.
        index: usize,
        /// What is wrong.
        what: String,
    },
}

impl GivenTarget {
    /// Checks the target against a `width × height` frame: a finite box of positive size
    /// inside the frame, four finite keypoints with scores in `[0, 1]`, one finite,
    /// non-negative sigma pair per keypoint when sigmas are given.
    pub fn check(&self, width: u32, height: u32) -> Result<(), String> {
        let [x1, y1, x2, y2] = self.bbox;
        if !self.bbox.iter().all(|c| c.is_finite()) {
            return Err(format!("bbox {:?} is not finite", self.bbox));
        }
        if !(x1 < x2 && y1 < y2) {
            return Err(format!("bbox {:?} is empty or inverted (needs x1 < x2, y1 < y2)", self.bbox));
        }
        let (w, h) = (f64::from(width), f64::from(height));
        if x1 < 0.0 || y1 < 0.0 || x2 > w || y2 > h {
            return Err(format!("bbox {:?} is outside the {width}x{height} image", self.bbox));
        }
        check_unit("score", self.score)?;
        if self.keypoints.len() != KEYPOINT_ROLES.len() {
            return Err(format!(
                "the tomato pipeline takes {} keypoints ({}), got {}",
                KEYPOINT_ROLES.len(),
                KEYPOINT_ROLES.join(", "),
                self.keypoints.len()
            ));
        }
        for (k, role) in self.keypoints.iter().zip(KEYPOINT_ROLES) {
            if !(k[0].is_finite() && k[1].is_finite()) {
                return Err(format!("keypoint '{role}' [{}, {}] is not finite", k[0], k[1]));
            }
            check_unit(&format!("keypoint '{role}' score"), k[2])?;
        }
        if let Some(sigmas) = &self.sigma_px {
            if sigmas.len() != self.keypoints.len() {
                return Err(format!(
                    "sigma_px has {} pairs for {} keypoints",
                    sigmas.len(),
                    self.keypoints.len()
                ));
            }
            let most = w.max(h);
            for (s, role) in sigmas.iter().zip(KEYPOINT_ROLES) {
                if !s.iter().all(|v| v.is_finite() && (0.0..=most).contains(v)) {
                    return Err(format!("sigma_px of '{role}' {s:?} must be finite, in [0, {most}] pixels"));
                }
            }
        }
        Ok(())
    }

    fn keypoints(&self) -> Vec<ImageKeypoint> {
        let sigma = |i: usize| self.sigma_px.as_ref().and_then(|s| s.get(i).copied());
        self.keypoints
            .iter()
            .enumerate()
            .map(|(i, &[u, v, score])| ImageKeypoint { u, v, score, sigma_px: sigma(i) })
            .collect()
    }

    fn object(&self) -> Object {
        let [x1, y1, x2, y2] = self.bbox.map(|c| c as f32);
        Object {
            detection: Detection {
                bbox: BBox { x1, y1, x2, y2 },
                score: self.score as f32,
                class_id: self.class_id,
                index: 0,
            },
            keypoints: Vec::new(),
            mask: None,
        }
    }
}

fn check_unit(what: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(format!("{what} {v} must be in [0, 1]"))
    }
}

/// Checks every given target against a `width × height` frame (and their number).
pub fn check_given(targets: &[GivenTarget], width: u32, height: u32) -> Result<(), GivenTargetError> {
    if targets.len() > MAX_GIVEN_TARGETS {
        return Err(GivenTargetError::TooMany(targets.len()));
    }
    for (index, t) in targets.iter().enumerate() {
        t.check(width, height).map_err(|what| GivenTargetError::Invalid { index, what })?;
    }
    Ok(())
}

/// P1's geometry on the client's targets: each target's keypoints are lifted to 3D by the
/// depth fusion and give its cut pose, exactly as the models' keypoints would
/// (`params.nms` and `params.crop_padding` play no part). Targets are checked first
/// ([`check_given`]); a target whose geometry fails carries the reason.
pub fn run_tomato_given(
    frame: &Frame,
    targets: &[GivenTarget],
    params: &TomatoParams,
    timings: &mut Timings,
) -> Result<Vec<Target>, PipelineError> {
    check_given(targets, frame.width(), frame.height())
        .map_err(|e| PipelineError::BadFrame(e.to_string()))?;
    let names: Vec<String> = KEYPOINT_ROLES.iter().map(|r| r.to_string()).collect();
    Ok(timings.time("fusion", || {
        targets
            .iter()
            .map(|t| {
                let mut target = build_target(
                    frame,
                    t.class.clone(),
                    &t.object(),
                    &t.keypoints(),
                    &names,
                    &[0, 1, 2, 3],
                    params,
                );
                target.bbox = t.bbox;
                target.score = t.score;
                target
            })
            .collect()
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fusion::DepthFusion;
    use crate::pose::CutPose;
    use crate::testing::{test_camera, tilted_plane_frame};

    fn target() -> GivenTarget {
        GivenTarget {
            bbox: [260.0, 100.0, 380.0, 340.0],
            class: DEFAULT_CLASS.to_string(),
            class_id: 0,
            score: 0.9,
            keypoints: vec![
                [330.0, 120.0, 0.9],
                [320.0, 150.5, 0.9],
                [316.0, 180.0, 0.9],
                [318.0, 250.0, 0.9],
            ],
            sigma_px: None,
        }
    }

    #[test]
    fn given_keypoints_give_the_analytic_pose_and_no_model_runs() {
        let mut params = TomatoParams::given(0.3);
        params.depth_fusion = DepthFusion::Sample;
        let mut timings = Timings::default();
        let out = run_tomato_given(&tilted_plane_frame(), &[target()], &params, &mut timings).expect("runs");
        let t = &out[0];
        assert_eq!((t.class.as_str(), t.bbox, t.score), ("tomato", [260.0, 100.0, 380.0, 340.0], 0.9));
        assert_eq!(t.keypoints.iter().map(|k| k.name.as_str()).collect::<Vec<_>>(), KEYPOINT_ROLES);
        // On the plane the 5×5 median is the centre pixel's depth.
        let z = |v: f64| 0.5 + 0.0005 * (v.round() - 240.0);
        let cam = test_camera();
        let pa = cam.deproject(320.0, 150.5, z(150.5));
        let pc = cam.deproject(316.0, 180.0, z(180.0));
        let want = CutPose::from_pedicel(&pa, &pc, crate::pose::PoseMethod::KeypointsFit).expect("pose");
        let got = t.cut_pose.as_ref().expect("a cut pose");
        for i in 0..3 {
            assert!((got.position[i] - want.position[i]).abs() < 1e-4, "position {i}: {got:?}");
            assert!((got.direction[i] - want.direction[i]).abs() < 1e-3, "direction {i}");
        }
        let stages: Vec<&str> = timings.stages.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(stages, ["fusion"], "only the geometry runs");
    }

    #[test]
    fn malformed_targets_are_refused_with_the_field_named() {
        let check = |t: GivenTarget| check_given(&[target(), t], 640, 480).map_err(|e| e.to_string());
        let cases: Vec<(GivenTarget, &str)> = vec![
            (GivenTarget { keypoints: target().keypoints[..3].to_vec(), ..target() }, "takes 4 keypoints"),
            (GivenTarget { bbox: [0.0, 0.0, 641.0, 10.0], ..target() }, "outside the 640x480 image"),
            (GivenTarget { bbox: [-1.0, 0.0, 10.0, 10.0], ..target() }, "outside"),
            (GivenTarget { bbox: [10.0, 0.0, 10.0, 10.0], ..target() }, "empty or inverted"),
            (GivenTarget { bbox: [f64::NAN, 0.0, 10.0, 10.0], ..target() }, "not finite"),
            (GivenTarget { score: 1.5, ..target() }, "score 1.5"),
            (
                GivenTarget { keypoints: vec![[f64::INFINITY, 1.0, 0.9]; 4], ..target() },
                "keypoint 'branch_point' [inf, 1] is not finite",
            ),
            (GivenTarget { keypoints: vec![[1.0, 1.0, f64::NAN]; 4], ..target() }, "score NaN"),
            (GivenTarget { sigma_px: Some(vec![[1.0, 1.0]; 3]), ..target() }, "3 pairs for 4"),
            (GivenTarget { sigma_px: Some(vec![[1.0, -1.0]; 4]), ..target() }, "sigma_px of 'branch_point'"),
        ];
        for (t, want) in cases {
            let err = check(t).expect_err(want);
            assert!(err.starts_with("options.targets[1]: ") && err.contains(want), "{err} lacks {want}");
        }
        assert!(check(GivenTarget { sigma_px: Some(vec![[2.0, 1.5]; 4]), ..target() }).is_ok());
        let many = vec![target(); MAX_GIVEN_TARGETS + 1];
        assert_eq!(check_given(&many, 640, 480), Err(GivenTargetError::TooMany(MAX_GIVEN_TARGETS + 1)));
        assert!(check_given(&many[1..], 640, 480).is_ok());
        let err = run_tomato_given(
            &tilted_plane_frame(),
            &many,
            &TomatoParams::given(0.3),
            &mut Timings::default(),
        );
        assert!(matches!(err, Err(PipelineError::BadFrame(m)) if m.contains("at most 256")));
    }

    #[test]
    fn sigmas_reach_the_answer_and_the_json_defaults_apply() {
        let json = r#"{"bbox": [260, 100, 380, 340], "keypoints": [[330, 120, 0.9], [320, 150.5, 0.9],
            [316, 180, 0.9], [318, 250, 0.9]], "sigma_px": [[1, 1], [2, 1.5], [2, 2], [3, 3]]}"#;
        let t: GivenTarget = serde_json::from_str(json).expect("parses");
        assert_eq!((t.class.as_str(), t.class_id, t.score), ("tomato", 0, 1.0));
        let out =
            run_tomato_given(&tilted_plane_frame(), &[t], &TomatoParams::given(0.3), &mut Timings::default())
                .expect("runs");
        assert_eq!(out[0].keypoints[1].sigma_px, Some([2.0, 1.5]));
        assert!(
            serde_json::from_str::<GivenTarget>(r#"{"bbox": [0, 0, 1, 1], "keypoints": [], "kp": 1}"#)
                .is_err()
        );
    }
}
