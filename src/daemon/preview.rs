//! The tracking preview: which acceleration the feed-forward should ask
//! now for the vehicle to fly a trajectory, found from the closed loop's
//! own response.
//!
//! The feed-forward ([`FeedForward`](super::FeedForward)) shows the net the
//! error whose quasi-static answer is a given acceleration. The closed loop
//! (net, allocation, motors, rigid body) does not deliver it at once: it
//! lags and, off the axes it was trained on, couples forward into sideways.
//! Asking `a_ref(t + lag)` per axis corrects the lag at one frequency and
//! not the coupling; on the hex_x figure eight the sideways motion, at twice
//! the loop's frequency, came out 13–21 % short and 10–13° late, and the
//! forward one leaked 0.06–0.11 m into the sideways error.
//!
//! At start-up the daemon flies its own model of the vehicle
//! ([`ProbeBody`]: rigid body and motor lag, noise-free) under the real
//! control step, from rest on the set-point, facing east, with the height
//! decoupling on: once unexcited, and once for a small step of each of two
//! inputs along each horizontal axis: the acceleration the feed-forward is
//! asked (`c`), and the acceleration of the reference itself (`a`). The
//! horizontal tracking errors give the 2×2 frequency responses `H_c(ω)` and
//! `H_a(ω)` (error = `H_c c + H_a a`, linear about hover). The error
//! vanishes for `c = G a` with `G(ω) = −H_c(ω)⁻¹ H_a(ω)`. The filter asks
//! `a` itself plus the correction `G − I` under a Gaussian window of
//! [`PREVIEW_BANDWIDTH_HZ`] (trajectories worth flying are slower; the
//! inverse of a low-pass loop grows without bound above, and a smooth
//! window keeps the correction's impulse response short). That impulse
//! response, a two-sided filter over the trajectory's acceleration from
//! [`PREVIEW_BEHIND_S`] before to
//! [`PREVIEW_AHEAD_S`] ahead, is what each tick asks:
//! `c(t) = Σⱼ Gⱼ a_ref(t + τⱼ)` (heading frame for a `heading`
//! observation). Vertically the acceleration is taken the motor time
//! constant ahead, as before.
//!
//! Where the identification fails (a flight faults or leaves 1 m, `H_c`
//! cannot be inverted, the filter asks more than [`MAX_PREVIEW_GAIN`]
//! times the acceleration), the filter is the per-axis lead of
//! [`FeedForward::lead`](super::FeedForward::lead).

use nalgebra::{Complex, ComplexField, Matrix2, Vector2, Vector3};
use std::f64::consts::TAU;
use std::time::Duration;

use super::probe_flight::ProbeBody;
use super::reference::Reference;
use super::step::ControlStep;
use crate::Airframe;

/// Spacing of the filter's taps, s.
pub const PREVIEW_TAP_S: f64 = 0.01;
/// How far ahead the filter reads the trajectory, s.
pub const PREVIEW_AHEAD_S: f64 = 1.0;
/// How far back, s.
pub const PREVIEW_BEHIND_S: f64 = 0.5;
/// Width (standard deviation) of the Gaussian window on the filter's
/// correction to the quasi-static answer, Hz.
pub const PREVIEW_BANDWIDTH_HZ: f64 = 2.0;
/// Length of each identification flight, s.
pub const IDENTIFY_FLIGHT_S: f64 = 6.0;
/// Their control and integration rate, Hz.
pub const IDENTIFY_RATE_HZ: f64 = 250.0;
/// Size of each identification step, m/s² (small: the loop's linear part).
pub const IDENTIFY_STEP_ACCELERATION: f64 = 0.2;
/// Points of the frequency grid the filter is designed on (its period,
/// `DESIGN_POINTS · PREVIEW_TAP_S`, is well over the filter's length).
const DESIGN_POINTS: usize = 1024;
/// A filter that asks more than this many times the trajectory's
/// acceleration at some frequency is not trusted (the shipped loops' ask
/// 1.0–1.5 times it below 1 Hz).
const MAX_PREVIEW_GAIN: f64 = 5.0;
/// An identification flight further than this from its reference failed, m.
const IDENTIFY_MAX_ERROR_M: f64 = 1.0;

/// The horizontal tracking error's step responses per unit input, heading
/// frame (forward, left), one sample per identification tick from the step.
#[derive(Clone, Debug)]
pub struct ClosedLoopResponse {
    /// Sample interval, s.
    pub dt: f64,
    /// `command[i][n]`: the error `n` ticks after the feed-forward started
    /// asking 1 m/s² along axis `i`, m.
    pub command: [Vec<Vector2<f64>>; 2],
    /// `reference[i][n]`: the same for the reference accelerating at
    /// 1 m/s² along axis `i`.
    pub reference: [Vec<Vector2<f64>>; 2],
}

impl ClosedLoopResponse {
    /// `(H_c(ω), H_a(ω))` at `omega` (rad/s), from the sampled step
    /// responses (their differences are the impulse responses).
    pub fn frequency_response(&self, omega: f64) -> (Matrix2<Complex<f64>>, Matrix2<Complex<f64>>) {
        let transform = |s: &[Vector2<f64>]| -> Vector2<Complex<f64>> {
            let mut sum = Vector2::zeros();
            let mut previous = Vector2::zeros();
            for (n, x) in s.iter().enumerate() {
                let phase = Complex::from_polar(1.0, -omega * n as f64 * self.dt);
                sum += (x - previous).map(|c| Complex::new(c, 0.0)) * phase;
                previous = *x;
            }
            sum
        };
        let columns = |r: &[Vec<Vector2<f64>>; 2]| {
            Matrix2::from_columns(&[transform(&r[0]), transform(&r[1])])
        };
        (columns(&self.command), columns(&self.reference))
    }
}

/// The filter from a trajectory's acceleration to the acceleration the
/// feed-forward asks.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackingPreview {
    /// `(τⱼ, Gⱼ)`: time offset (s, negative: past) and 2×2 weight.
    taps: Vec<(f64, Matrix2<f64>)>,
    /// Lead of the vertical acceleration, s.
    vertical_lead_s: f64,
    /// The taps act in the heading frame (a `heading` observation).
    heading_frame: bool,
    /// Designed from the closed loop (else the per-axis lead).
    identified: bool,
}

impl TrackingPreview {
    /// The per-axis lead of the feed-forward before the preview (flown
    /// until 2026-12-22, and by records made then): `a(t + lead[k])` on
    /// world axis `k`.
    pub fn lead(lead: &Vector3<f64>) -> Self {
        TrackingPreview {
            taps: vec![
                (lead.x, Matrix2::new(1.0, 0.0, 0.0, 0.0)),
                (lead.y, Matrix2::new(0.0, 0.0, 0.0, 1.0)),
            ],
            vertical_lead_s: lead.z,
            heading_frame: false,
            identified: false,
        }
    }

    /// The filter that inverts `response` in the pass band; `None` when
    /// `H_c` cannot be inverted there or a tap is not finite.
    pub fn design(
        response: &ClosedLoopResponse,
        vertical_lead_s: f64,
        heading_frame: bool,
    ) -> Option<Self> {
        let period = DESIGN_POINTS as f64 * PREVIEW_TAP_S;
        let mut gains = Vec::new();
        for m in 0..DESIGN_POINTS / 2 {
            let hz = m as f64 / period;
            let w = correction_weight(hz);
            if w < 1e-9 {
                break;
            }
            let (h_c, h_a) = response.frequency_response(TAU * hz);
            let g = -h_c.try_inverse()? * h_a;
            let correction = (g - Matrix2::identity()) * Complex::new(w, 0.0);
            let asked = gain(&(correction + Matrix2::identity()));
            if asked.is_nan() || asked > MAX_PREVIEW_GAIN {
                return None;
            }
            gains.push((TAU * hz, correction));
        }
        let behind = (PREVIEW_BEHIND_S / PREVIEW_TAP_S).round() as i64;
        let ahead = (PREVIEW_AHEAD_S / PREVIEW_TAP_S).round() as i64;
        let mut taps = Vec::with_capacity((behind + ahead + 1) as usize);
        for j in -behind..=ahead {
            let tau = j as f64 * PREVIEW_TAP_S;
            let mut c = Matrix2::zeros();
            for (m, (omega, g)) in gains.iter().enumerate() {
                let turn = Complex::from_polar(1.0, -omega * tau);
                let term = (g * turn).map(|z| z.re);
                c += if m == 0 { term } else { term * 2.0 };
            }
            c /= DESIGN_POINTS as f64;
            if j == 0 {
                c += Matrix2::identity();
            }
            if !c.iter().all(|x| x.is_finite()) {
                return None;
            }
            taps.push((tau, c));
        }
        Some(TrackingPreview {
            taps,
            vertical_lead_s,
            heading_frame,
            identified: true,
        })
    }

    /// Whether the filter was designed from the closed loop.
    pub fn is_identified(&self) -> bool {
        self.identified
    }

    /// The filter's taps: time offset (s) and 2×2 weight (heading frame).
    pub fn taps(&self) -> &[(f64, Matrix2<f64>)] {
        &self.taps
    }

    /// The filter's frequency response at `omega` (rad/s): the acceleration
    /// asked per unit of the trajectory's, at that frequency.
    pub fn frequency_response(&self, omega: f64) -> Matrix2<Complex<f64>> {
        let mut g = Matrix2::zeros();
        for (tau, c) in &self.taps {
            g += c.map(|x| Complex::new(x, 0.0)) * Complex::from_polar(1.0, omega * tau);
        }
        g
    }

    /// The filter's gain at `hz`: the largest singular value of its
    /// frequency response (1 for a pure lead).
    pub fn gain_at_hz(&self, hz: f64) -> f64 {
        gain(&self.frequency_response(TAU * hz))
    }

    /// The acceleration (world ENU, m/s²) the feed-forward should ask at
    /// time `t` (s since the trajectory started) for the trajectory whose
    /// acceleration at time `s` is `acceleration(s)` (zero before it
    /// started), the vehicle holding heading `yaw` (rad, ENU).
    pub fn acceleration(
        &self,
        acceleration: impl Fn(f64) -> Vector3<f64>,
        t: f64,
        yaw: f64,
    ) -> Vector3<f64> {
        let at = |s: f64| {
            if s >= 0.0 {
                acceleration(s)
            } else {
                Vector3::zeros()
            }
        };
        let psi = if self.heading_frame { yaw } else { 0.0 };
        let (sin, cos) = psi.sin_cos();
        let mut sum = Vector2::zeros();
        for (tau, c) in &self.taps {
            let a = at(t + tau);
            // Into the heading frame.
            let h = Vector2::new(cos * a.x + sin * a.y, -sin * a.x + cos * a.y);
            sum += c * h;
        }
        Vector3::new(
            cos * sum.x - sin * sum.y,
            sin * sum.x + cos * sum.y,
            at(t + self.vertical_lead_s).z,
        )
    }
}

/// The Gaussian window on the correction at `hz`: 1 at 0 Hz, 0.98 at
/// 0.4 Hz, 0.61 at [`PREVIEW_BANDWIDTH_HZ`]. Smooth, so the correction's
/// impulse response is short (σ = 0.08 s) and the taps hold all of it.
fn correction_weight(hz: f64) -> f64 {
    (-0.5 * (hz / PREVIEW_BANDWIDTH_HZ).powi(2)).exp()
}

/// What drives an identification flight.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Excitation {
    /// Nothing: the loop's own drift from rest.
    None,
    /// The feed-forward asks 1 unit along heading axis `k`.
    Command(usize),
    /// The reference accelerates 1 unit along heading axis `k`.
    Reference(usize),
}

/// Flies `step` on the daemon's model of `airframe` from rest on the
/// set-point, facing east, under `excitation` of
/// [`IDENTIFY_STEP_ACCELERATION`]: the horizontal error each tick, or
/// `None` if the step faulted or the vehicle left the reference.
fn identification_flight(
    airframe: &Airframe,
    step: &mut ControlStep,
    excitation: Excitation,
) -> Option<Vec<Vector2<f64>>> {
    let dt = 1.0 / IDENTIFY_RATE_HZ;
    let ticks = (IDENTIFY_FLIGHT_S * IDENTIFY_RATE_HZ).round() as usize;
    let mut body = ProbeBody::hovering(airframe, 0.0)?;
    step.reset();
    let amplitude = IDENTIFY_STEP_ACCELERATION;
    let mut errors = Vec::with_capacity(ticks);
    for tick in 0..ticks {
        let t = tick as f64 * dt;
        let mut reference = Reference::hold(Vector3::zeros());
        match excitation {
            Excitation::None => {}
            Excitation::Command(k) => reference.acceleration[k] = amplitude,
            Excitation::Reference(k) => {
                reference.position[k] = 0.5 * amplitude * t * t;
                reference.velocity[k] = amplitude * t;
            }
        }
        let state = body.estimate(1_000_000 + (t * 1e6).round() as u64);
        let e = state.position - reference.position;
        if e.norm().is_nan() || e.norm() >= IDENTIFY_MAX_ERROR_M {
            return None;
        }
        errors.push(e.xy());
        let command = step.step(&state, &reference, Duration::ZERO).ok()?;
        body.step(command.active_controls(), dt);
    }
    Some(errors)
}

/// Identifies the closed loop of `step` on `airframe` (five flights of
/// [`IDENTIFY_FLIGHT_S`]; the step's settings are left as they were and
/// its state reset); `None` if a flight failed.
pub fn identify_closed_loop(
    airframe: &Airframe,
    step: &mut ControlStep,
) -> Option<ClosedLoopResponse> {
    let response = step.with_identification_settings(|step| {
        let base = identification_flight(airframe, step, Excitation::None)?;
        let mut unit = |e: Excitation| -> Option<Vec<Vector2<f64>>> {
            let flown = identification_flight(airframe, step, e)?;
            Some(
                flown
                    .iter()
                    .zip(&base)
                    .map(|(f, b)| (f - b) / IDENTIFY_STEP_ACCELERATION)
                    .collect(),
            )
        };
        Some(ClosedLoopResponse {
            dt: 1.0 / IDENTIFY_RATE_HZ,
            command: [unit(Excitation::Command(0))?, unit(Excitation::Command(1))?],
            reference: [
                unit(Excitation::Reference(0))?,
                unit(Excitation::Reference(1))?,
            ],
        })
    });
    step.reset();
    response
}

/// The largest singular value of a complex 2×2 matrix (its gain).
fn gain(m: &Matrix2<Complex<f64>>) -> f64 {
    let h = m.adjoint() * m;
    let (a, d) = (h[(0, 0)].re, h[(1, 1)].re);
    let b = h[(0, 1)].modulus_squared();
    (0.5 * (a + d) + (0.25 * (a - d) * (a - d) + b).sqrt()).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A known closed loop per axis: the feed-forward's command `c` and the
    /// net's PD answer to the error, delivered through a first-order lag
    /// `τ`; the reference accelerates at `a`. Error `e = p − p_ref`:
    /// `ė = v_e`, `v̇_e = d − a`, `ḋ = (k_p (c/k_p − e) − k_d v_e − d) / τ`,
    /// with a coupling `x` of the forward command into sideways.
    struct Loop {
        k_p: [f64; 2],
        k_d: [f64; 2],
        tau: f64,
        coupling: f64,
    }

    impl Loop {
        /// Error after `n` steps of `dt` for inputs `c(t)`, `a(t)`.
        fn fly(
            &self,
            dt: f64,
            n: usize,
            c: impl Fn(f64) -> Vector2<f64>,
            a: impl Fn(f64) -> Vector2<f64>,
        ) -> Vec<Vector2<f64>> {
            let (mut e, mut v, mut d) = (Vector2::zeros(), Vector2::zeros(), Vector2::zeros());
            let mut out = Vec::with_capacity(n);
            for k in 0..n {
                let t = k as f64 * dt;
                out.push(e);
                let mut cmd = c(t);
                cmd.y += self.coupling * cmd.x;
                let asked = Vector2::new(
                    cmd.x - self.k_p[0] * e.x - self.k_d[0] * v.x,
                    cmd.y - self.k_p[1] * e.y - self.k_d[1] * v.y,
                );
                d += (asked - d) * (dt / self.tau);
                v += (d - a(t)) * dt;
                e += v * dt;
            }
            out
        }

        fn response(&self, dt: f64, n: usize) -> ClosedLoopResponse {
            let unit = |k: usize| move |_t: f64| Vector2::ith(k, 1.0);
            let zero = |_t: f64| Vector2::zeros();
            ClosedLoopResponse {
                dt,
                command: [
                    self.fly(dt, n, unit(0), zero),
                    self.fly(dt, n, unit(1), zero),
                ],
                reference: [
                    self.fly(dt, n, zero, unit(0)),
                    self.fly(dt, n, zero, unit(1)),
                ],
            }
        }
    }

    const LOOP: Loop = Loop {
        k_p: [3.0, 4.0],
        k_d: [3.5, 4.5],
        tau: 0.15,
        coupling: 0.3,
    };

    #[test]
    fn the_design_is_the_inverse_of_the_known_loop_in_the_pass_band() {
        let dt = 0.002;
        let response = LOOP.response(dt, 4000);
        let p = TrackingPreview::design(&response, 0.05, true).unwrap();
        assert!(p.is_identified());
        // Analytic: the error vanishes when the lagged answer is the
        // reference's acceleration, `d = a`, so the command (after the
        // coupling) must be `(1 + τ s) a`: `G = (1 + τ s) [[1, 0], [−x, 1]]`.
        for hz in [0.1, 0.2, 0.4, 0.8, 1.5] {
            let s = Complex::new(0.0, TAU * hz);
            // The correction to the identity, under the window.
            let w = Complex::new(correction_weight(hz), 0.0);
            let want_diag = Complex::new(1.0, 0.0) + w * s * LOOP.tau;
            let want_cross = -w * (Complex::new(1.0, 0.0) + s * LOOP.tau) * LOOP.coupling;
            let g = p.frequency_response(TAU * hz);
            // Sampled with dt and a filter of finite length: within 2 %.
            let tol = 0.02 * want_diag.modulus();
            assert!(
                (g[(0, 0)] - want_diag).modulus() < tol,
                "{hz} Hz: {}",
                g[(0, 0)]
            );
            assert!(
                (g[(1, 1)] - want_diag).modulus() < tol,
                "{hz} Hz: {}",
                g[(1, 1)]
            );
            assert!(
                (g[(1, 0)] - want_cross).modulus() < tol,
                "{hz} Hz: {}",
                g[(1, 0)]
            );
            assert!(g[(0, 1)].modulus() < tol, "{hz} Hz: {}", g[(0, 1)]);
        }
    }

    #[test]
    fn the_filter_removes_the_tracking_error_of_the_known_loop() {
        let dt = 0.002;
        let p = TrackingPreview::design(&LOOP.response(dt, 4000), 0.05, false).unwrap();
        let w = TAU / 5.5;
        let a = move |t: f64| {
            Vector3::new(
                -w * w * (w * t).sin(),
                -2.0 * w * w * (2.0 * w * t).sin(),
                0.0,
            )
        };
        let n = 8000;
        let plain = LOOP.fly(dt, n, |t| a(t).xy(), |t| a(t).xy());
        let led = |lead: f64| move |t: f64| a(t + lead).xy();
        let lead = LOOP.fly(dt, n, led(LOOP.tau), |t| a(t).xy());
        let previewed = LOOP.fly(dt, n, |t| p.acceleration(a, t, 0.0).xy(), |t| a(t).xy());
        let mean =
            |e: &[Vector2<f64>]| e[n / 2..].iter().map(|x| x.norm()).sum::<f64>() / (n / 2) as f64;
        let (plain, lead, previewed) = (mean(&plain), mean(&lead), mean(&previewed));
        // The lead alone leaves the coupling; the preview takes both out.
        assert!(plain > 0.05, "{plain}");
        assert!(lead > 0.02, "{lead}");
        assert!(
            previewed < 0.05 * lead,
            "{previewed} vs lead {lead}, plain {plain}"
        );
    }

    #[test]
    fn the_lead_filter_takes_each_world_axis_its_lead_ahead() {
        let p = TrackingPreview::lead(&Vector3::new(0.3, 0.1, 0.05));
        assert!(!p.is_identified());
        let a = |t: f64| Vector3::new(t, 2.0 * t, 3.0 * t);
        for yaw in [0.0, 1.0, -2.5] {
            let r = p.acceleration(a, 1.0, yaw);
            assert!((r - Vector3::new(1.3, 2.2, 3.15)).norm() < 1e-12, "{r}");
        }
        // Before the start the trajectory asks nothing.
        let r = p.acceleration(a, -0.5, 0.0);
        assert_eq!(r, Vector3::zeros());
    }

    #[test]
    fn a_heading_frame_filter_turns_with_the_heading() {
        let dt = 0.002;
        let p = TrackingPreview::design(&LOOP.response(dt, 4000), 0.05, true).unwrap();
        let w = 1.3;
        let a = move |t: f64| Vector3::new((w * t).sin(), 0.5 * (2.0 * w * t).cos(), 0.2);
        for psi in [0.7, 2.0, -1.2] {
            let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), psi);
            for t in [0.3, 1.0, 4.0] {
                let turned = p.acceleration(|s| turn * a(s), t, psi);
                let want = turn * p.acceleration(a, t, 0.0);
                assert!(
                    (turned - want).norm() < 1e-12,
                    "{psi} at {t}: {turned} vs {want}"
                );
            }
        }
        // A world-frame filter does not turn.
        let q = TrackingPreview::design(&LOOP.response(dt, 4000), 0.05, false).unwrap();
        assert_eq!(q.acceleration(a, 1.0, 0.7), q.acceleration(a, 1.0, 0.0));
    }

    #[test]
    fn a_loop_that_cannot_be_inverted_gives_no_design() {
        let dt = 0.01;
        let flat = vec![Vector2::zeros(); 100];
        let r = ClosedLoopResponse {
            dt,
            command: [flat.clone(), flat.clone()],
            reference: [flat.clone(), flat],
        };
        assert!(TrackingPreview::design(&r, 0.0, true).is_none());
    }

    #[test]
    fn a_loop_whose_inverse_asks_too_much_gives_no_design() {
        // The command barely moves the vehicle: its inverse asks 1000 times
        // the acceleration.
        let dt = 0.002;
        let mut r = LOOP.response(dt, 4000);
        for k in 0..2 {
            for e in &mut r.command[k] {
                *e *= 1e-3;
            }
        }
        assert!(TrackingPreview::design(&r, 0.05, true).is_none());
    }

    #[test]
    fn gain_is_the_largest_singular_value() {
        let m = Matrix2::new(3.0, 0.0, 0.0, -4.0).map(|x| Complex::new(x, 0.0));
        assert!((gain(&m) - 4.0).abs() < 1e-12);
        let r = Matrix2::new(1.0, 1.0, 0.0, 1.0).map(|x| Complex::new(0.0, x));
        // Singular values of [[1,1],[0,1]]: golden ratio and its inverse.
        assert!((gain(&r) - (1.0 + 5f64.sqrt()) / 2.0).abs() < 1e-12);
    }
}
