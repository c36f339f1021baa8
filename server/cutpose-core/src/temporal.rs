//! Temporal filtering of measurements that arrive frame by frame (seed 001, SPEC P2 step 6).
//!
//! [`LowPass`] is the first-order low-pass `H(s) = 1 / (τs + 1)` discretised with the
//! bilinear (Tustin) transform at sample period `T`:
//!
//! `out_k = (T·(in_k + in_{k−1}) − (T − 2τ)·out_{k−1}) / (T + 2τ)`
//!
//! Its DC gain is 1 (a constant input passes unchanged) and `τ = 0` passes the input through.
//! The first sample initialises the output to the input. `T` may change from sample to
//! sample (it comes from frame timestamps); a missing or non-positive `T` falls back to
//! [`DEFAULT_DT_S`]. With `T ≫ 2τ` the pole `−(T − 2τ)/(T + 2τ)` nears −1 and the output
//! rings, so callers drop state across long gaps (the tracker does).

/// Default time constant τ, seconds (seed 001).
pub const DEFAULT_TAU_S: f64 = 0.066;

/// Sample period assumed when none is known, seconds (seed 001's 30 Hz camera).
pub const DEFAULT_DT_S: f64 = 0.033;

/// One step of the filter on a scalar: the new output from the new input `input`, the
/// previous input and output, the time constant `tau_s` and the sample period `dt_s`.
pub fn low_pass_step(tau_s: f64, dt_s: f64, input: f64, prev_input: f64, prev_output: f64) -> f64 {
    (dt_s * (input + prev_input) - (dt_s - 2.0 * tau_s) * prev_output) / (dt_s + 2.0 * tau_s)
}

/// The bilinear first-order low-pass on `N` channels filtered independently (a 3D point:
/// `N = 3`).
#[derive(Debug, Clone, PartialEq)]
pub struct LowPass<const N: usize> {
    tau_s: f64,
    /// `(previous input, previous output)`, once a sample has arrived.
    state: Option<([f64; N], [f64; N])>,
}

impl<const N: usize> LowPass<N> {
    /// A filter with time constant `tau_s` seconds (negative or non-finite values are taken
    /// as 0: no filtering).
    pub fn new(tau_s: f64) -> Self {
        let tau_s = if tau_s.is_finite() && tau_s > 0.0 { tau_s } else { 0.0 };
        Self { tau_s, state: None }
    }

    /// The time constant, seconds.
    pub fn tau_s(&self) -> f64 {
        self.tau_s
    }

    /// Feeds one sample taken `dt_s` seconds after the previous one and returns the
    /// filtered value. The first sample is returned as it is. A sample with a non-finite
    /// value is ignored (the current output is returned, or the sample itself before any
    /// finite one), so one bad measurement cannot poison the state.
    pub fn update(&mut self, input: [f64; N], dt_s: f64) -> [f64; N] {
        if input.iter().any(|v| !v.is_finite()) {
            return self.output().unwrap_or(input);
        }
        let dt_s = if dt_s.is_finite() && dt_s > 0.0 { dt_s } else { DEFAULT_DT_S };
        let output = match &self.state {
            None => input,
            // τ = 0 is the identity; the formula would get there only up to rounding.
            Some(_) if self.tau_s == 0.0 => input,
            Some((prev_in, prev_out)) => {
                std::array::from_fn(|i| low_pass_step(self.tau_s, dt_s, input[i], prev_in[i], prev_out[i]))
            }
        };
        self.state = Some((input, output));
        output
    }

    /// The last output, if any sample has arrived.
    pub fn output(&self) -> Option<[f64; N]> {
        self.state.map(|(_, out)| out)
    }

    /// Forgets the state: the next sample initialises the output again.
    pub fn reset(&mut self) {
        self.state = None;
    }
}

impl<const N: usize> Default for LowPass<N> {
    /// A filter with [`DEFAULT_TAU_S`].
    fn default() -> Self {
        Self::new(DEFAULT_TAU_S)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn step_response_matches_hand_computed_values() {
        // τ = 0.066, T = 0.033: T + 2τ = 0.165, T − 2τ = −0.099, so
        // out_k = 0.2·(in_k + in_{k−1}) + 0.6·out_{k−1}.
        let mut f = LowPass::<1>::new(0.066);
        assert!(close(f.update([0.0], 0.033)[0], 0.0));
        let want = [0.2, 0.52, 0.712, 0.8272, 0.89632];
        for w in want {
            let out = f.update([1.0], 0.033)[0];
            assert!(close(out, w), "got {out}, want {w}");
        }
    }

    #[test]
    fn first_sample_initialises_and_constants_pass_unchanged() {
        let mut f = LowPass::<3>::default();
        assert_eq!(f.output(), None);
        let p = [0.1, -0.2, 0.5];
        assert_eq!(f.update(p, 0.033), p);
        for dt in [0.01, 0.033, 0.1, 0.4] {
            let out = f.update(p, dt);
            assert!(out.iter().zip(&p).all(|(a, b)| close(*a, *b)), "{out:?}");
        }
    }

    #[test]
    fn sample_period_is_used_and_bad_periods_fall_back() {
        // T = 0.132 = 2τ: out = (0.132·(in + in_prev)) / 0.264 = (in + in_prev) / 2.
        let mut f = LowPass::<1>::new(0.066);
        f.update([0.0], 0.033);
        assert!(close(f.update([1.0], 0.132)[0], 0.5));
        // A zero or NaN period uses DEFAULT_DT_S, like the first test's coefficients.
        let mut g = LowPass::<1>::new(0.066);
        g.update([0.0], 0.0);
        assert!(close(g.update([1.0], f64::NAN)[0], 0.2));
        let mut h = LowPass::<1>::new(0.066);
        h.update([0.0], 1.0);
        assert!(close(h.update([1.0], -1.0)[0], 0.2));
    }

    #[test]
    fn zero_tau_passes_through_and_non_finite_inputs_are_ignored() {
        let mut f = LowPass::<2>::new(0.0);
        f.update([1.0, 2.0], 0.033);
        assert_eq!(f.update([3.0, -4.0], 0.05), [3.0, -4.0]);
        assert_eq!(f.update([f64::NAN, 1.0], 0.05), [3.0, -4.0]);
        assert_eq!(f.update([5.0, 6.0], 0.05), [5.0, 6.0]);
        f.reset();
        assert_eq!(f.output(), None);
        assert_eq!(LowPass::<1>::new(-1.0).tau_s(), 0.0);
    }

    #[test]
    fn scalar_step_is_the_formula() {
        let (tau, t) = (0.05, 0.02);
        let got = low_pass_step(tau, t, 2.0, 1.0, 0.5);
        let want = (t * 3.0 - (t - 2.0 * tau) * 0.5) / (t + 2.0 * tau);
        assert!(close(got, want));
    }
}
