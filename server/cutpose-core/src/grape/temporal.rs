//! Across frames: the 8-frame method selection (SPEC P2 step 5, seed 001 §2.2.4).
//!
//! A plain state machine for **one** target; whoever tracks targets across a stream (the
//! tracker, [`crate::track`]) keeps one per track and feeds it that track's results. The
//! order is selector → low-pass ([`crate::temporal::LowPass`], SPEC P2 step 6): the selector
//! picks a method and a robust point over the window, the filter smooths what the robot is
//! sent.

use std::collections::VecDeque;

use nalgebra::Point3;
use serde::Serialize;

use super::{GrapeMethod, GrapeResult};
use crate::target::Target;

/// Seed 001 selects over 8 frames.
pub const DEFAULT_WINDOW_FRAMES: usize = 8;

/// The method and point chosen over the window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Selection {
    /// The highest-priority method seen in the window (with at least `min_votes` frames).
    pub method: GrapeMethod,
    /// Per-axis median of that method's points over the window, camera frame, metres.
    #[serde(skip)]
    pub point: Point3<f64>,
    /// Frames of the window in which that method produced the point.
    pub votes: usize,
    /// Frames in the window (with or without a point).
    pub frames: usize,
}

/// How well one frame's cut point is supported: its depth pixels (`cut_pose.support_px`) and
/// whether the pipeline flagged it unreliable (`extra.unreliable`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct GrapeSupport {
    /// Depth pixels behind the point.
    pub support_px: usize,
    /// Whether the point was not flagged unreliable.
    pub reliable: bool,
}

impl GrapeSupport {
    /// The support of a grape target's cut pose, if it has one (a target without the
    /// `unreliable` flag counts as reliable).
    pub fn of_target(target: &Target) -> Option<Self> {
        let pose = target.cut_pose.as_ref()?;
        let unreliable = target.extra.get("unreliable").and_then(serde_json::Value::as_bool).unwrap_or(false);
        Some(Self { support_px: pose.support_px.unwrap_or(0), reliable: !unreliable })
    }
}

/// One frame's point for the selector.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Observed {
    method: GrapeMethod,
    point: Point3<f64>,
    support: Option<GrapeSupport>,
}

/// Chooses the cut point of one target over the last N frames (default 8).
///
/// Seed 001: "the selection process is performed over 8 frames rather than a single frame
/// … to ensure stability. The priority order is AI-Cut point, G&B-Cut point, Grape-Cut
/// point." Our reading: each frame contributes the point of the best method that worked in
/// it (or nothing); the selector takes the highest-priority method that appears in at
/// least `min_votes` frames of the window (default 1, the paper's plain priority), and
/// returns the **per-axis median** of that method's points over the window, so one bad
/// frame does not move the answer. Frames without a point still count towards the window,
/// so a target that stops being seen ages out after N frames.
///
/// Well-supported points are preferred (issue 19): the choice is first made among the
/// frames whose point was not flagged unreliable, and only when none of those has enough
/// votes among all; within the chosen method the median is taken over its better-supported
/// half (points with at least the median `support_px` of that method's points), so a frame
/// where little of the stem was seen does not pull the answer.
#[derive(Debug, Clone, PartialEq)]
pub struct MultiFrameSelector {
    window_frames: usize,
    min_votes: usize,
    history: VecDeque<Option<Observed>>,
}

impl Default for MultiFrameSelector {
    fn default() -> Self {
        Self::new(DEFAULT_WINDOW_FRAMES)
    }
}

impl MultiFrameSelector {
    /// A selector over the last `window_frames` frames (at least 1), one vote needed.
    pub fn new(window_frames: usize) -> Self {
        let window_frames = window_frames.max(1);
        Self { window_frames, min_votes: 1, history: VecDeque::with_capacity(window_frames) }
    }

    /// Requires a method to appear in at least `min_votes` frames (at least 1).
    pub fn with_min_votes(mut self, min_votes: usize) -> Self {
        self.min_votes = min_votes.max(1);
        self
    }

    /// Frames currently in the window.
    pub fn len(&self) -> usize {
        self.history.len()
    }

    /// Whether no frame was pushed since the last clear.
    pub fn is_empty(&self) -> bool {
        self.history.is_empty()
    }

    /// Forgets every frame.
    pub fn clear(&mut self) {
        self.history.clear();
    }

    /// Adds one frame's outcome for this target: the method and point, or `None`. Non-finite
    /// points count as `None`.
    pub fn push(&mut self, observation: Option<(GrapeMethod, Point3<f64>)>) {
        self.push_supported(observation, None);
    }

    /// Adds one frame's outcome with its support (`None`: unknown, taken as reliable).
    pub fn push_supported(
        &mut self,
        observation: Option<(GrapeMethod, Point3<f64>)>,
        support: Option<GrapeSupport>,
    ) {
        if self.history.len() == self.window_frames {
            self.history.pop_front();
        }
        self.history.push_back(
            observation.filter(|(_, p)| p.iter().all(|v| v.is_finite())).map(|(method, point)| Observed {
                method,
                point,
                support,
            }),
        );
    }

    /// Adds one frame's result for this target.
    pub fn push_result(&mut self, result: &GrapeResult) {
        self.push_supported(result.method.zip(result.cut_point), GrapeSupport::of_target(&result.target));
    }

    /// The choice over the window, or `None` when no method has enough votes.
    pub fn select(&self) -> Option<Selection> {
        let reliable = |o: &Observed| o.support.is_none_or(|s| s.reliable);
        let all: Vec<Observed> = self.history.iter().flatten().copied().collect();
        let good: Vec<Observed> = all.iter().copied().filter(reliable).collect();
        let pick = |pool: &[Observed]| {
            GrapeMethod::BY_PRIORITY
                .into_iter()
                .find(|m| pool.iter().filter(|o| o.method == *m).count() >= self.min_votes)
        };
        let (pool, method) = match pick(&good) {
            Some(m) => (good, m),
            None => {
                let m = pick(&all)?;
                (all, m)
            }
        };
        let mine: Vec<Observed> = pool.into_iter().filter(|o| o.method == method).collect();
        let mut supports: Vec<usize> = mine.iter().map(|o| o.support.map_or(0, |s| s.support_px)).collect();
        supports.sort_unstable();
        let floor = supports[(supports.len() - 1) / 2];
        let points: Vec<Point3<f64>> = mine
            .iter()
            .filter(|o| o.support.is_none_or(|s| s.support_px >= floor))
            .map(|o| o.point)
            .collect();
        let median = |axis: usize| {
            let mut v: Vec<f64> = points.iter().map(|p| p[axis]).collect();
            v.sort_unstable_by(f64::total_cmp);
            let n = v.len();
            if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
        };
        Some(Selection {
            method,
            point: Point3::new(median(0), median(1), median(2)),
            votes: mine.len(),
            frames: self.history.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn selector_prefers_segmented_and_takes_the_median() {
        let mut s = MultiFrameSelector::default();
        assert!(s.select().is_none());
        let p = |x: f64| Point3::new(x, 0.0, 0.5);
        s.push(Some((GrapeMethod::GrapeOnly, p(9.0))));
        s.push(Some((GrapeMethod::GrapeBranch, p(5.0))));
        s.push(None);
        let sel = s.select().expect("selection");
        assert_eq!((sel.method, sel.votes, sel.frames), (GrapeMethod::GrapeBranch, 1, 3));
        s.push(Some((GrapeMethod::Segmented, p(1.0))));
        s.push(Some((GrapeMethod::Segmented, p(3.0))));
        s.push(Some((GrapeMethod::Segmented, p(100.0)))); // one bad frame
        let sel = s.select().expect("selection");
        assert_eq!(sel.method, GrapeMethod::Segmented);
        assert_eq!(sel.votes, 3);
        assert!(close(sel.point.x, 3.0));
        s.push(Some((GrapeMethod::Segmented, p(2.0))));
        assert!(close(s.select().expect("selection").point.x, 2.5), "even count: mean of the middle two");
    }

    #[test]
    fn selector_prefers_reliable_and_well_supported_points() {
        let mut s = MultiFrameSelector::default();
        let p = |x: f64| Point3::new(x, 0.0, 0.5);
        let sup = |n: usize, reliable: bool| Some(GrapeSupport { support_px: n, reliable });
        // An unreliable segmented point loses to a reliable grape & branch one.
        s.push_supported(Some((GrapeMethod::Segmented, p(9.0))), sup(4, false));
        s.push_supported(Some((GrapeMethod::GrapeBranch, p(5.0))), sup(200, true));
        assert_eq!(s.select().expect("selection").method, GrapeMethod::GrapeBranch);
        // Reliable segmented points: the median of the better-supported half (60, 80, 90).
        s.push_supported(Some((GrapeMethod::Segmented, p(1.0))), sup(80, true));
        s.push_supported(Some((GrapeMethod::Segmented, p(7.0))), sup(12, true));
        s.push_supported(Some((GrapeMethod::Segmented, p(2.0))), sup(90, true));
        s.push_supported(Some((GrapeMethod::Segmented, p(3.0))), sup(60, true));
        let sel = s.select().expect("selection");
        assert_eq!((sel.method, sel.votes), (GrapeMethod::Segmented, 4));
        assert!(close(sel.point.x, 2.0), "{}", sel.point.x);
        // Only unreliable points: still a selection, from all of them.
        let mut u = MultiFrameSelector::default();
        u.push_supported(Some((GrapeMethod::GrapeOnly, p(4.0))), sup(50, false));
        assert_eq!(u.select().expect("selection").method, GrapeMethod::GrapeOnly);
    }

    #[test]
    fn selector_window_ages_out_old_frames_and_counts_votes() {
        let mut s = MultiFrameSelector::new(3).with_min_votes(2);
        let p = Point3::new(0.0, 0.0, 0.5);
        s.push(Some((GrapeMethod::Segmented, p)));
        s.push(Some((GrapeMethod::GrapeOnly, p)));
        s.push(Some((GrapeMethod::GrapeOnly, p)));
        // One segmented vote is not enough: grape-only has two.
        assert_eq!(s.select().expect("selection").method, GrapeMethod::GrapeOnly);
        s.push(Some((GrapeMethod::Segmented, p)));
        s.push(Some((GrapeMethod::Segmented, p)));
        assert_eq!(s.select().expect("selection").method, GrapeMethod::Segmented);
        s.push(None);
        s.push(None);
        s.push(None);
        assert_eq!(s.len(), 3);
        assert!(s.select().is_none(), "a target unseen for N frames has no selection");
        s.push(Some((GrapeMethod::Segmented, Point3::new(f64::NAN, 0.0, 0.0))));
        assert!(s.select().is_none(), "non-finite points are not votes");
    }
}
