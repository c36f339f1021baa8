//! Across frames: the 8-frame method selection and the first-order low-pass filter
//! (SPEC P2 steps 5–6, seed 001 §2.2.4 eqs 12–17).
//!
//! Both are plain state machines for **one** target; whoever tracks targets across a stream
//! (the gRPC stream tracker) keeps one of each per track and feeds it that track's results.
//! The intended order is selector → low-pass: the selector picks a method and a robust point
//! over the window, the filter smooths what the robot is sent.

use std::collections::VecDeque;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use super::{GrapeMethod, GrapeResult};
use crate::target::Target;

/// Sampling period used when timestamps are missing or not increasing, seconds (30 Hz).
pub const DEFAULT_PERIOD_S: f64 = 0.033;
/// Seed 001's time constant, seconds.
pub const DEFAULT_TAU_S: f64 = 0.066;
/// Seed 001 selects over 8 frames.
pub const DEFAULT_WINDOW_FRAMES: usize = 8;

/// The first-order low-pass of SPEC P2 step 6 ([`crate::temporal::LowPass`], shared with the
/// stream tracker) driven by frame timestamps:
///
/// `out_k = (T·(in_k + in_{k−1}) − (T − 2τ)·out_{k−1}) / (T + 2τ)`
///
/// with `T` the time since the previous sample (from timestamps; [`DEFAULT_PERIOD_S`] when
/// a timestamp is missing or not after the previous one). The first sample passes through.
///
/// The bilinear pole `(T − 2τ)/(T + 2τ)` tends to −1 as `T` grows, so after a pause the
/// filter would ring; a gap longer than `reset_gap_s` restarts it at the new sample instead.
/// Non-finite samples are ignored (the state is kept) so no NaN ever comes out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LowPass {
    /// Time constant τ, seconds.
    pub tau_s: f64,
    /// Period used without usable timestamps, seconds.
    pub default_period_s: f64,
    /// Gap after which the filter restarts, seconds.
    pub reset_gap_s: f64,
    #[serde(skip)]
    state: Option<(crate::temporal::LowPass<3>, Option<f64>)>,
}

impl Default for LowPass {
    fn default() -> Self {
        Self::new(DEFAULT_TAU_S)
    }
}

impl LowPass {
    /// A filter with time constant `tau_s`, the 30 Hz fallback period and a 0.5 s reset gap.
    pub fn new(tau_s: f64) -> Self {
        Self { tau_s, default_period_s: DEFAULT_PERIOD_S, reset_gap_s: 0.5, state: None }
    }

    /// Forgets the past: the next sample passes through.
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// The last output, if any.
    pub fn output(&self) -> Option<Point3<f64>> {
        self.state.as_ref().and_then(|(f, _)| f.output()).map(Point3::from)
    }

    /// The sampling period between the previous sample and one at `timestamp_s`, seconds.
    fn period_s(&self, previous: Option<f64>, timestamp_s: Option<f64>) -> f64 {
        match (previous, timestamp_s) {
            (Some(a), Some(b)) if (b - a).is_finite() && b > a => b - a,
            _ => self.default_period_s,
        }
    }

    /// Feeds one sample (camera frame, metres) taken at `timestamp_s` and returns the
    /// filtered point; `None` only when the sample is not finite and nothing came before.
    pub fn update(&mut self, input: Point3<f64>, timestamp_s: Option<f64>) -> Option<Point3<f64>> {
        if !input.iter().all(|v| v.is_finite()) {
            return self.output();
        }
        let timestamp_s = timestamp_s.filter(|t| t.is_finite());
        let sample = [input.x, input.y, input.z];
        let (t, restart) = match &self.state {
            None => (self.default_period_s, true),
            Some((_, previous)) => {
                let t = self.period_s(*previous, timestamp_s);
                (t, t > self.reset_gap_s)
            }
        };
        if restart {
            let mut f = crate::temporal::LowPass::<3>::new(self.tau_s);
            f.update(sample, t);
            self.state = Some((f, timestamp_s));
            return Some(input);
        }
        let (filter, previous) = self.state.as_mut()?;
        let out = filter.update(sample, t);
        *previous = timestamp_s.or(previous.map(|p| p + t));
        Some(Point3::from(out))
    }
}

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
    fn low_pass_matches_the_formula_by_hand() {
        // T = 0.033, τ = 0.066: T + 2τ = 0.165, T − 2τ = −0.099.
        let mut f = LowPass::default();
        let p = |x: f64| Point3::new(x, 2.0 * x, -x);
        assert_eq!(f.update(p(0.0), Some(0.0)), Some(p(0.0)));
        // out_1 = (0.033·(1 + 0) + 0.099·0)/0.165 = 0.2
        let o1 = f.update(p(1.0), Some(0.033)).expect("out");
        assert!(close(o1.x, 0.2) && close(o1.y, 0.4) && close(o1.z, -0.2));
        // out_2 = (0.033·(1 + 1) + 0.099·0.2)/0.165 = (0.066 + 0.0198)/0.165 = 0.52
        let o2 = f.update(p(1.0), Some(0.066)).expect("out");
        assert!(close(o2.x, 0.52), "{}", o2.x);
        // out_3 with T = 0.066 from timestamps: (0.066·2 − (0.066 − 0.132)·0.52)/(0.066 + 0.132)
        let o3 = f.update(p(1.0), Some(0.132)).expect("out");
        assert!(close(o3.x, (0.132 + 0.066 * 0.52) / 0.198), "{}", o3.x);
    }

    #[test]
    fn low_pass_falls_back_to_the_default_period_and_converges() {
        let mut f = LowPass::default();
        f.update(Point3::origin(), None);
        let o = f.update(Point3::new(1.0, 0.0, 0.0), None).expect("out");
        assert!(close(o.x, 0.2));
        // Timestamps going backwards use the default period too.
        let mut g = LowPass::default();
        g.update(Point3::origin(), Some(5.0));
        assert!(close(g.update(Point3::new(1.0, 0.0, 0.0), Some(4.0)).expect("out").x, 0.2));
        for _ in 0..200 {
            g.update(Point3::new(1.0, 0.0, 0.0), None);
        }
        assert!((g.output().expect("out").x - 1.0).abs() < 1e-9);
    }

    #[test]
    fn low_pass_restarts_after_a_pause_and_ignores_nan() {
        let mut f = LowPass::default();
        f.update(Point3::origin(), Some(0.0));
        let o = f.update(Point3::new(1.0, 1.0, 1.0), Some(10.0)).expect("out");
        assert_eq!(o, Point3::new(1.0, 1.0, 1.0));
        assert_eq!(f.update(Point3::new(f64::NAN, 0.0, 0.0), Some(10.03)), Some(o));
        assert_eq!(LowPass::default().update(Point3::new(f64::INFINITY, 0.0, 0.0), None), None);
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
