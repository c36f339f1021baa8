//! Tracking targets across the frames of a stream (SPEC P2 step 6, seed 001's temporal
//! filter): a stable `track_id` per target, a low-pass filtered cut point per track, the
//! consecutive-frame confirmation count, and tracks dropped once unseen for a while.
//!
//! # Association
//! Each frame's observations are matched to the live tracks of the same class, greedily by
//! ascending cost (the cheapest pair first, then the cheapest among what is left; ties go
//! to the older track). The cost of a pair is
//! - `d / max_distance_m` when both sides have a 3D cut point `d` metres apart, allowed
//!   only when `d ≤ max_distance_m`;
//! - `1 − IoU` of the boxes when either side lacks a 3D cut point, allowed only when
//!   `IoU ≥ min_iou`.
//!
//! Greedy matching is what the gates make sufficient here: targets of one plant sit a few
//! centimetres apart at most, and a 5 cm gate leaves few pairs to compete. An unmatched
//! observation starts a new track; ids are never reused within a tracker.
//!
//! # Time
//! The tracker keeps its own clock. The first frame is at 0 s; each later frame advances it
//! by the difference of consecutive frame timestamps when both are given and increasing,
//! else by `default_dt_s`. A track unseen for longer than `max_unseen_s` is dropped before
//! matching. A track's filter is fed with `T` = the time since its own last 3D sample, and
//! restarts (first sample = output) after a 3D gap longer than `max_unseen_s`.
//!
//! Points can be in any frame, as long as one tracker sees one frame: the service tracks
//! in the robot base frame when the request gives `base_from_camera` (so a camera moving
//! with the arm does not move the tracks), else in the camera frame.

use nalgebra::{Isometry3, Point3};

use crate::grape::temporal::DEFAULT_WINDOW_FRAMES;
use crate::grape::{GrapeMethod, GrapeSupport, MultiFrameSelector};
use crate::target::Target;
use crate::temporal::{DEFAULT_DT_S, DEFAULT_TAU_S, LowPass};

/// Gates and time constants of a [`Tracker`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    /// Largest distance between 3D cut points for a match, metres.
    pub max_distance_m: f64,
    /// Smallest box IoU for a match when either side has no 3D cut point, `(0, 1]`.
    pub min_iou: f64,
    /// A track unseen for longer than this is dropped, seconds.
    pub max_unseen_s: f64,
    /// Time constant τ of the cut-point low-pass, seconds (0: no filtering).
    pub tau_s: f64,
    /// Sample period assumed when timestamps are missing or not increasing, seconds.
    pub default_dt_s: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            max_distance_m: 0.05,
            min_iou: 0.3,
            max_unseen_s: 0.5,
            tau_s: DEFAULT_TAU_S,
            default_dt_s: DEFAULT_DT_S,
        }
    }
}

/// Why a [`TrackerConfig`] was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackerConfigError {
    /// A value is NaN or infinite.
    #[error("tracker.{0} must be a finite number")]
    NonFinite(&'static str),
    /// A value is outside its range.
    #[error("tracker.{name} must be {range}, got {got}")]
    OutOfRange {
        /// The field.
        name: &'static str,
        /// The allowed range, in words.
        range: &'static str,
        /// The value given.
        got: f64,
    },
}

impl TrackerConfig {
    /// Checks every value is finite and in range.
    pub fn validate(&self) -> Result<(), TrackerConfigError> {
        let fields = [
            ("max_distance_m", self.max_distance_m),
            ("min_iou", self.min_iou),
            ("max_unseen_s", self.max_unseen_s),
            ("tau_s", self.tau_s),
            ("default_dt_s", self.default_dt_s),
        ];
        for (name, v) in fields {
            if !v.is_finite() {
                return Err(TrackerConfigError::NonFinite(name));
            }
        }
        let out = |name, range, got| Err(TrackerConfigError::OutOfRange { name, range, got });
        if self.max_distance_m <= 0.0 {
            return out("max_distance_m", "> 0", self.max_distance_m);
        }
        if self.min_iou <= 0.0 || self.min_iou > 1.0 {
            return out("min_iou", "in (0, 1]", self.min_iou);
        }
        if self.max_unseen_s <= 0.0 {
            return out("max_unseen_s", "> 0", self.max_unseen_s);
        }
        if self.tau_s < 0.0 {
            return out("tau_s", ">= 0", self.tau_s);
        }
        if self.default_dt_s <= 0.0 {
            return out("default_dt_s", "> 0", self.default_dt_s);
        }
        Ok(())
    }
}

/// One target of one frame, as the tracker sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Class index: only targets of one class are matched.
    pub class_id: usize,
    /// `[x1, y1, x2, y2]`, pixels.
    pub bbox: [f64; 4],
    /// The 3D cut point, metres (in the tracker's frame), when the target has one.
    pub point: Option<[f64; 3]>,
    /// The grape method that produced the point (P2). Grape tracks select their point over
    /// the last 8 frames (seed 001: the highest-priority method seen, the per-axis median
    /// of its points; [`MultiFrameSelector`]) before the low-pass; other targets are
    /// filtered as they come.
    pub grape_method: Option<GrapeMethod>,
    /// How well the grape point is supported ([`GrapeSupport::of_target`]); the selection
    /// prefers reliable, well-supported points. `None`: unknown, taken as reliable.
    pub grape_support: Option<GrapeSupport>,
}

impl Observation {
    /// A pipeline's target as the tracker sees it: class, box, the tracked point (cut point,
    /// else grasp point; [`Target::tracked_point`]) in the camera frame or, `in_base`, the
    /// robot base frame, and for grape targets the method and support of the cut pose.
    pub fn from_target(target: &Target, in_base: bool) -> Self {
        Self {
            class_id: target.class_id,
            bbox: target.bbox,
            point: target.tracked_point(in_base),
            grape_method: target.cut_pose.as_ref().and_then(|p| p.method.grape()),
            grape_support: GrapeSupport::of_target(target),
        }
    }
}

/// What the tracker says about one observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackEstimate {
    /// Stable identity within this tracker.
    pub track_id: u64,
    /// Consecutive frames, this one included, in which the track was matched.
    pub consecutive_frames: u32,
    /// Frames in which the track was matched since it started.
    pub frames_seen: u32,
    /// Seconds since the track started (tracker clock).
    pub age_s: f64,
    /// The low-pass filtered cut point, once the track has had a 3D sample.
    pub point: Option<[f64; 3]>,
    /// This frame's unfiltered cut point (the observation's).
    pub point_raw: Option<[f64; 3]>,
    /// True when this observation started the track.
    pub is_new: bool,
}

impl TrackEstimate {
    /// The filtered point as `(camera frame, base frame)`. A tracker fed base-frame points
    /// ([`Observation::from_target`] with `in_base`) is given the `base_from_camera` of the
    /// frame, and the camera-frame point is its inverse image; without it the tracker's
    /// points are in the camera frame and there is no base-frame point.
    pub fn filtered_point(
        &self,
        base_from_camera: Option<&Isometry3<f64>>,
    ) -> (Option<[f64; 3]>, Option<[f64; 3]>) {
        match (self.point, base_from_camera) {
            (None, _) => (None, None),
            (Some(p), None) => (Some(p), None),
            (Some(p), Some(base)) => {
                let c = base.inverse_transform_point(&Point3::from(p));
                (Some([c.x, c.y, c.z]), Some(p))
            }
        }
    }
}

/// One live track.
#[derive(Debug, Clone)]
struct Track {
    id: u64,
    class_id: usize,
    bbox: [f64; 4],
    /// Last 3D cut point observed (unfiltered).
    last_point: Option<[f64; 3]>,
    filter: LowPass<3>,
    /// The grape multi-frame selection over this track's last frames.
    selector: MultiFrameSelector,
    /// Clock time of the last 3D sample fed to the filter.
    last_sample_s: Option<f64>,
    last_seen_s: f64,
    started_s: f64,
    consecutive: u32,
    frames_seen: u32,
    matched_last_frame: bool,
}

/// Associates targets across frames into stable tracks and filters their cut points.
#[derive(Debug, Clone)]
pub struct Tracker {
    config: TrackerConfig,
    tracks: Vec<Track>,
    next_id: u64,
    now_s: f64,
    last_timestamp_s: Option<f64>,
    frames: u64,
}

fn finite_point(p: Option<[f64; 3]>) -> Option<[f64; 3]> {
    p.filter(|p| p.iter().all(|v| v.is_finite()))
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

/// IoU of two `[x1, y1, x2, y2]` boxes; 0 for empty or non-finite boxes.
fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let area = |r: &[f64; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    let v = if union > 0.0 { inter / union } else { 0.0 };
    if v.is_finite() { v } else { 0.0 }
}

impl Tracker {
    /// A tracker with no tracks. The config should have passed [`TrackerConfig::validate`].
    pub fn new(config: TrackerConfig) -> Self {
        Self { config, tracks: Vec::new(), next_id: 1, now_s: 0.0, last_timestamp_s: None, frames: 0 }
    }

    /// The config.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// The tracker's clock at the last frame, seconds (0 at the first frame).
    pub fn now_s(&self) -> f64 {
        self.now_s
    }

    /// Live tracks (seen within `max_unseen_s` of the last frame).
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    /// True when there is no live track.
    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// Drops every track; ids go on increasing, so none is reused.
    pub fn clear(&mut self) {
        self.tracks.clear();
    }

    /// Advances the clock for a frame taken at `timestamp_s` (module doc).
    fn advance(&mut self, timestamp_s: Option<f64>) {
        let ts = timestamp_s.filter(|t| t.is_finite());
        if self.frames > 0 {
            let dt = match (ts, self.last_timestamp_s) {
                (Some(t), Some(prev)) if t > prev => t - prev,
                _ => self.config.default_dt_s,
            };
            self.now_s += dt;
        }
        if ts.is_some() {
            self.last_timestamp_s = ts;
        }
        self.frames += 1;
    }

    /// The cost of matching `track` to `obs`, or `None` when a gate forbids it.
    fn cost(&self, track: &Track, obs: &Observation) -> Option<f64> {
        if track.class_id != obs.class_id {
            return None;
        }
        match (track.last_point, finite_point(obs.point)) {
            (Some(a), Some(b)) => {
                let d = distance(&a, &b);
                (d <= self.config.max_distance_m).then(|| d / self.config.max_distance_m)
            }
            _ => {
                let v = iou(&track.bbox, &obs.bbox);
                (v >= self.config.min_iou).then_some(1.0 - v)
            }
        }
    }

    /// Feeds a frame's observations (taken at `timestamp_s`, seconds, when known) and
    /// returns one estimate per observation, in the same order.
    pub fn update(&mut self, timestamp_s: Option<f64>, observations: &[Observation]) -> Vec<TrackEstimate> {
        self.advance(timestamp_s);
        let now = self.now_s;
        let max_unseen = self.config.max_unseen_s;
        self.tracks.retain(|t| now - t.last_seen_s <= max_unseen);

        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ti, track) in self.tracks.iter().enumerate() {
            for (oi, obs) in observations.iter().enumerate() {
                if let Some(c) = self.cost(track, obs) {
                    pairs.push((c, ti, oi));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut track_of: Vec<Option<usize>> = vec![None; observations.len()];
        let mut taken = vec![false; self.tracks.len()];
        for (_, ti, oi) in pairs {
            if !taken[ti] && track_of[oi].is_none() {
                taken[ti] = true;
                track_of[oi] = Some(ti);
            }
        }

        let mut estimates = Vec::with_capacity(observations.len());
        let mut new_tracks = Vec::new();
        for (oi, obs) in observations.iter().enumerate() {
            let point = finite_point(obs.point);
            let estimate = match track_of[oi] {
                Some(ti) => {
                    let track = &mut self.tracks[ti];
                    track.consecutive =
                        if track.matched_last_frame { track.consecutive.saturating_add(1) } else { 1 };
                    track.frames_seen = track.frames_seen.saturating_add(1);
                    track.last_seen_s = now;
                    track.bbox = obs.bbox;
                    Self::feed(track, point, obs.grape_method.zip(Some(obs.grape_support)), now, max_unseen);
                    Self::estimate(track, point, now, false)
                }
                None => {
                    let mut track = Track {
                        id: self.next_id,
                        class_id: obs.class_id,
                        bbox: obs.bbox,
                        last_point: None,
                        filter: LowPass::new(self.config.tau_s),
                        selector: MultiFrameSelector::new(DEFAULT_WINDOW_FRAMES),
                        last_sample_s: None,
                        last_seen_s: now,
                        started_s: now,
                        consecutive: 1,
                        frames_seen: 1,
                        matched_last_frame: true,
                    };
                    self.next_id += 1;
                    Self::feed(
                        &mut track,
                        point,
                        obs.grape_method.zip(Some(obs.grape_support)),
                        now,
                        max_unseen,
                    );
                    let e = Self::estimate(&track, point, now, true);
                    new_tracks.push(track);
                    e
                }
            };
            estimates.push(estimate);
        }
        for (ti, track) in self.tracks.iter_mut().enumerate() {
            track.matched_last_frame = taken[ti];
            if !taken[ti] {
                track.consecutive = 0;
            }
        }
        self.tracks.extend(new_tracks);
        estimates
    }

    /// Feeds a 3D sample (if any) to the track's filter; a grape sample goes through the
    /// track's multi-frame selection first.
    fn feed(
        track: &mut Track,
        point: Option<[f64; 3]>,
        method: Option<(GrapeMethod, Option<GrapeSupport>)>,
        now: f64,
        max_gap_s: f64,
    ) {
        let point = match method {
            Some((m, support)) => {
                track.selector.push_supported(point.map(|p| (m, Point3::from(p))), support);
                track.selector.select().map(|s| [s.point.x, s.point.y, s.point.z]).or(point)
            }
            None => point,
        };
        let Some(p) = point else { return };
        let dt = match track.last_sample_s {
            Some(last) if now - last <= max_gap_s => now - last,
            _ => {
                track.filter.reset();
                0.0
            }
        };
        track.filter.update(p, dt);
        track.last_point = Some(p);
        track.last_sample_s = Some(now);
    }

    fn estimate(track: &Track, point: Option<[f64; 3]>, now: f64, is_new: bool) -> TrackEstimate {
        TrackEstimate {
            track_id: track.id,
            consecutive_frames: track.consecutive,
            frames_seen: track.frames_seen,
            age_s: now - track.started_s,
            point: track.filter.output(),
            point_raw: point,
            is_new,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::temporal::low_pass_step;

    fn obs(x: f64, class_id: usize) -> Observation {
        // A 40 px box whose image position follows the 3D x, as a camera would see it.
        let u = 300.0 + x * 1000.0;
        Observation {
            class_id,
            bbox: [u, 100.0, u + 40.0, 160.0],
            point: Some([x, 0.0, 0.5]),
            grape_method: None,
            grape_support: None,
        }
    }

    fn boxed(u: f64) -> Observation {
        Observation {
            class_id: 0,
            bbox: [u, 100.0, u + 40.0, 160.0],
            point: None,
            grape_method: None,
            grape_support: None,
        }
    }

    #[test]
    fn grape_tracks_select_over_their_last_frames_before_filtering() {
        // τ = 0: the filter passes its input, so the output is the selection itself.
        let mut tracker = Tracker::new(TrackerConfig { tau_s: 0.0, ..TrackerConfig::default() });
        let grape = |x: f64, m: GrapeMethod| Observation { grape_method: Some(m), ..obs(x, 0) };
        let frames = [
            grape(0.010, GrapeMethod::Segmented),
            grape(0.030, GrapeMethod::GrapeOnly),
            grape(0.012, GrapeMethod::Segmented),
            grape(0.028, GrapeMethod::GrapeOnly),
        ];
        let mut outs = Vec::new();
        for (k, o) in frames.iter().enumerate() {
            let e = tracker.update(Some(k as f64 / 30.0), std::slice::from_ref(o));
            outs.push(e[0].point.map(|p| p[0]));
        }
        // A grape-only frame never displaces a segmented point seen in the window; with two
        // segmented points the per-axis median is the mean of the middle two.
        assert_eq!(outs[1], Some(0.010));
        assert_eq!(outs[3], outs[2]);
        assert!(outs[3].is_some_and(|x| (x - 0.011).abs() < 1e-12), "{outs:?}");
    }

    #[test]
    fn a_slowly_moving_target_keeps_its_id_and_is_filtered() {
        let mut t = Tracker::new(TrackerConfig::default());
        let mut id = None;
        let mut filtered = 0.0;
        let mut prev_in = 0.0;
        for k in 0..10 {
            let x = 0.002 * k as f64;
            let e = t.update(Some(k as f64 * 0.033), &[obs(x, 0)])[0];
            assert_eq!(*id.get_or_insert(e.track_id), e.track_id, "frame {k}");
            assert_eq!(e.consecutive_frames, k + 1);
            assert_eq!(e.is_new, k == 0);
            // The filter's own formula with T = 0.033.
            filtered = if k == 0 { x } else { low_pass_step(0.066, 0.033, x, prev_in, filtered) };
            prev_in = x;
            let p = e.point.expect("filtered");
            assert!((p[0] - filtered).abs() < 1e-9, "frame {k}: {} vs {filtered}", p[0]);
            assert_eq!(e.point_raw, Some([x, 0.0, 0.5]));
            if k > 0 {
                assert!(p[0] < x, "the filter lags a ramp");
            }
        }
        assert_eq!(t.len(), 1);
    }

    #[test]
    fn two_targets_keep_their_ids_whatever_the_order() {
        let mut t = Tracker::new(TrackerConfig::default());
        let first = t.update(None, &[obs(0.0, 0), obs(0.1, 0)]);
        let (a, b) = (first[0].track_id, first[1].track_id);
        assert_ne!(a, b);
        let second = t.update(None, &[obs(0.101, 0), obs(0.001, 0)]);
        assert_eq!((second[0].track_id, second[1].track_id), (b, a));
    }

    #[test]
    fn a_track_that_drops_out_is_forgotten_and_a_new_one_appears() {
        let mut t = Tracker::new(TrackerConfig::default());
        let a = t.update(None, &[obs(0.0, 0)])[0].track_id;
        // Gone for 5 frames (0.165 s): still live, comes back with the same id.
        for _ in 0..5 {
            assert!(t.update(None, &[]).is_empty());
        }
        let back = t.update(None, &[obs(0.0, 0)])[0];
        assert_eq!(back.track_id, a);
        assert_eq!(back.consecutive_frames, 1, "the run of consecutive frames restarts");
        assert_eq!(back.frames_seen, 2);
        // Gone for 16 frames (0.528 s > 0.5 s): dropped.
        for _ in 0..16 {
            t.update(None, &[]);
        }
        assert!(t.is_empty());
        // A new target elsewhere and the old one back: both get fresh ids.
        let e = t.update(None, &[obs(0.0, 0), obs(0.2, 0)]);
        assert!(e.iter().all(|e| e.is_new && e.track_id > a));
        assert_ne!(e[0].track_id, e[1].track_id);
    }

    #[test]
    fn a_new_target_joins_while_the_old_one_keeps_its_id() {
        let mut t = Tracker::new(TrackerConfig::default());
        let a = t.update(None, &[obs(0.0, 0)])[0].track_id;
        let e = t.update(None, &[obs(0.0, 0), obs(0.3, 0)]);
        assert_eq!(e[0].track_id, a);
        assert!(e[1].is_new && e[1].track_id != a);
        assert_eq!((e[0].consecutive_frames, e[1].consecutive_frames), (2, 1));
    }

    #[test]
    fn a_timestamp_gap_sets_the_filter_period_and_a_long_gap_drops_the_track() {
        let mut t = Tracker::new(TrackerConfig::default());
        let a = t.update(Some(10.0), &[obs(0.0, 0)])[0].track_id;
        // 0.2 s later: the filter runs with T = 0.2.
        let e = t.update(Some(10.2), &[obs(0.01, 0)])[0];
        assert_eq!(e.track_id, a);
        let want = low_pass_step(0.066, 0.2, 0.01, 0.0, 0.0);
        assert!((e.point.expect("filtered")[0] - want).abs() < 1e-12);
        assert!((e.age_s - 0.2).abs() < 1e-12);
        // 0.6 s later: past max_unseen_s, a new track.
        let e = t.update(Some(10.8), &[obs(0.01, 0)])[0];
        assert!(e.is_new && e.track_id != a);
        assert_eq!(e.point, Some([0.01, 0.0, 0.5]), "a new track starts at its first sample");
        // Timestamps that go backwards advance the clock by default_dt_s.
        let before = t.now_s();
        t.update(Some(1.0), &[]);
        assert!((t.now_s() - before - 0.033).abs() < 1e-12);
    }

    #[test]
    fn without_3d_targets_are_matched_by_box_overlap() {
        let mut t = Tracker::new(TrackerConfig::default());
        let a = t.update(None, &[boxed(100.0)])[0];
        assert_eq!(a.point, None);
        // Shifted 5 px of 40: IoU 0.78, same track; 35 px: IoU 0.07, a new one.
        assert_eq!(t.update(None, &[boxed(105.0)])[0].track_id, a.track_id);
        assert!(t.update(None, &[boxed(140.0)])[0].is_new);
        // A 3D point appears: the filter starts from it.
        let mut o = boxed(140.0);
        o.point = Some([0.1, 0.0, 0.5]);
        let e = t.update(None, &[o])[0];
        assert_eq!(e.point, Some([0.1, 0.0, 0.5]));
    }

    #[test]
    fn gates_keep_far_points_and_other_classes_apart() {
        let mut t = Tracker::new(TrackerConfig::default());
        let a = t.update(None, &[obs(0.0, 0)])[0].track_id;
        // 6 cm away (boxes overlapping or not): over the 5 cm gate.
        let mut far = obs(0.0, 0);
        far.point = Some([0.06, 0.0, 0.5]);
        assert!(t.update(None, &[far])[0].is_new);
        let other = t.update(None, &[obs(0.0, 1)])[0];
        assert!(other.is_new && other.track_id != a);
    }

    #[test]
    fn non_finite_points_fall_back_to_boxes_and_never_reach_the_filter() {
        let mut t = Tracker::new(TrackerConfig::default());
        let a = t.update(None, &[obs(0.0, 0)])[0].track_id;
        let mut bad = obs(0.0, 0);
        bad.point = Some([f64::NAN, 0.0, 0.5]);
        let e = t.update(None, &[bad])[0];
        assert_eq!(e.track_id, a);
        assert_eq!(e.point, Some([0.0, 0.0, 0.5]));
        assert_eq!(e.point_raw, None);
    }

    #[test]
    fn config_validation_names_the_field() {
        assert!(TrackerConfig::default().validate().is_ok());
        let c = TrackerConfig { min_iou: 0.0, ..Default::default() };
        assert!(matches!(c.validate(), Err(TrackerConfigError::OutOfRange { name: "min_iou", .. })));
        let c = TrackerConfig { tau_s: f64::NAN, ..Default::default() };
        assert_eq!(c.validate(), Err(TrackerConfigError::NonFinite("tau_s")));
        let c = TrackerConfig { max_unseen_s: -1.0, ..Default::default() };
        assert!(c.validate().is_err());
    }

    #[test]
    fn targets_become_observations_in_the_frame_asked_and_estimates_come_back() {
        use crate::boxes::{BBox, Detection};
        use crate::pose::{CutPose, PoseMethod};
        use nalgebra::{Rotation3, Translation3, UnitQuaternion, Vector3};

        let det = Detection {
            bbox: BBox { x1: 10.0, y1: 20.0, x2: 50.0, y2: 80.0 },
            score: 0.9,
            class_id: 2,
            index: 0,
        };
        let base = Isometry3::from_parts(
            Translation3::new(1.0, -2.0, 0.5),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
        );
        let mut grape = Target::detected("grape".into(), &det);
        let pose = CutPose::new(&Point3::new(0.1, 0.2, 0.6), &Rotation3::identity(), PoseMethod::GrapeBranch);
        grape.cut_pose = Some(pose.with_base(&base));
        grape.extra.insert("unreliable".into(), serde_json::json!(true));

        let cam = Observation::from_target(&grape, false);
        assert_eq!((cam.class_id, cam.bbox), (2, [10.0, 20.0, 50.0, 80.0]));
        assert_eq!(cam.point, Some([0.1, 0.2, 0.6]));
        assert_eq!(cam.grape_method, Some(GrapeMethod::GrapeBranch));
        assert_eq!(cam.grape_support, Some(GrapeSupport { support_px: 0, reliable: false }));
        let in_base = Observation::from_target(&grape, true);
        let want = base * Point3::new(0.1, 0.2, 0.6);
        assert_eq!(in_base.point, Some([want.x, want.y, want.z]));

        // A tomato pose is no grape method; a target without a pose has no point.
        let mut tomato = Target::detected("tomato".into(), &det);
        tomato.cut_pose =
            Some(CutPose::new(&Point3::new(0.0, 0.0, 0.5), &Rotation3::identity(), PoseMethod::KeypointsFit));
        assert_eq!(Observation::from_target(&tomato, false).grape_method, None);
        let bare = Observation::from_target(&Target::detected("tomato".into(), &det), false);
        assert_eq!((bare.point, bare.grape_method, bare.grape_support), (None, None, None));

        // τ = 0: the estimate is the observation; back in the camera frame by the inverse.
        let mut t = Tracker::new(TrackerConfig { tau_s: 0.0, ..TrackerConfig::default() });
        let e = t.update(None, &[in_base])[0];
        let (camera, base_point) = e.filtered_point(Some(&base));
        assert_eq!(base_point, in_base.point);
        let c = camera.expect("camera point");
        assert!(c.iter().zip([0.1, 0.2, 0.6]).all(|(a, b)| (a - b).abs() < 1e-12), "{c:?}");
        assert_eq!(e.filtered_point(None), (in_base.point, None));
        let mut fresh = Tracker::new(TrackerConfig::default());
        assert_eq!(fresh.update(None, &[bare])[0].filtered_point(Some(&base)), (None, None));
    }
}
