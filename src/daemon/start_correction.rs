//! The start correction: the part of a periodic trajectory's error that
//! its periodic correction cannot give, the start from hover.
//!
//! A trajectory begins where the vehicle hovers and comes up to speed
//! over its first second ([`Trajectory::clock`](super::Trajectory::clock)).
//! While it does, the loop's error is a transient that no harmonic of the
//! period describes; once the periodic correction has removed the figure's
//! own harmonics, that transient is most of what is left of the mean
//! tracking error, and since it depends on how the first stretch falls on
//! the vehicle's axes, it varies with the heading.
//!
//! The daemon's model starts the same way, so the correction is learnt on
//! it like the periodic one, in the time domain over the first
//! [`START_WINDOW_S`] seconds (iterative learning control in lifted form):
//! the asked horizontal acceleration is held piecewise constant over knots
//! of [`START_KNOT_S`], the error is sampled at the knots' ends over the
//! window and [`START_SETTLE_S`] beyond it, and the identified closed loop
//! ([`ClosedLoopResponse`]: the error's step responses to the asked
//! acceleration) gives the lifted matrix `G` from knots to samples. Each
//! learning flight from hover then takes the damped Newton step
//! `U ← U − s (GᵀG + R)⁻¹ Gᵀ E`, where `R` keeps the step small where the
//! loop barely responds and penalizes knot-to-knot jumps (and the last
//! knot against zero, so the correction fades out by the window's end).
//! `G` is the hover loop's; each flight refines it by a secant
//! ([`SecantModel`]) from what its knots' change did to the errors.

use nalgebra::{DMatrix, DVector, Vector2};

use super::preview::ClosedLoopResponse;
use super::secant::SecantModel;

/// How long the correction acts after the trajectory starts, s.
pub const START_WINDOW_S: f64 = 3.0;
/// Its knot spacing (the correction is held constant over each), s.
///
/// Coarse on purpose: the lifted model is identified about hover, and on
/// the figure the loop's response to fast knot-to-knot content is the part
/// it predicts worst. On 20 ms knots the learning stalled or bounced at
/// some headings (hex_x's RMS start error on the model stayed at 0.010 m
/// at 90° and 0.015 m at 315°); on 0.2 s knots it falls steadily at every
/// heading, to 0.0025 m or less (0.1 s knots still stalled at 315°).
pub const START_KNOT_S: f64 = 0.2;
/// Error samples are taken this long beyond the window too, s (so that
/// the correction does not push its error past the window's end).
pub const START_SETTLE_S: f64 = 1.0;
/// Learning flights from hover per heading (hex_x's start error at 90° on
/// the model: 7.0 mm after 8 on the hover `G` alone, 1.8 mm after 8 and
/// 1.3 mm after 16 with the secant-refined one).
pub const START_ITERATIONS: usize = 16;
/// The share of each Newton step taken.
const START_STEP: f64 = 0.8;
/// Ridge on the knots, relative to the mean diagonal of `GᵀG`.
const START_RIDGE: f64 = 1e-3;
/// Penalty on knot-to-knot differences, relative to the same.
const START_SMOOTH: f64 = 1e-2;

/// Knots of the correction at one heading: `[m]` is the asked acceleration
/// (x, y; m/s²) over `[m Δ, (m + 1) Δ)`.
pub type StartKnots = Vec<Vector2<f64>>;

/// Knots in the window.
pub fn start_knots() -> usize {
    (START_WINDOW_S / START_KNOT_S).round() as usize
}

/// Error samples per learning flight: one at the end of each knot
/// interval over the window and the settling time.
pub fn start_samples() -> usize {
    ((START_WINDOW_S + START_SETTLE_S) / START_KNOT_S).round() as usize
}

/// Time of error sample `n`, s after the start.
pub fn start_sample_time(n: usize) -> f64 {
    (n + 1) as f64 * START_KNOT_S
}

/// The correction `knots` ask at `t` s after the start (zero outside the
/// window).
pub fn start_knot_at(knots: &[Vector2<f64>], t: f64) -> Vector2<f64> {
    if t.is_nan() || t < 0.0 {
        return Vector2::zeros();
    }
    let m = (t / START_KNOT_S).floor() as usize;
    knots.get(m).copied().unwrap_or_else(Vector2::zeros)
}

/// The damped Newton step on the lifted loop, in the frame the response
/// was identified in.
#[derive(Clone, Debug)]
pub struct StartUpdate {
    /// `s (GᵀG + R)⁻¹ Gᵀ`: `2 · knots` rows (knot `m`, axis `i` at
    /// `2m + i`), `2 · samples` columns (likewise).
    gain: DMatrix<f64>,
    /// The lifted loop `G` (`2 · samples` rows, `2 · knots` columns),
    /// refined by the flights ([`StartUpdate::secant`]).
    model: SecantModel,
    /// `R`: the ridge and smoothness terms.
    regularization: DMatrix<f64>,
}

impl StartUpdate {
    /// From the identified step responses (`None` when the system is
    /// singular or the responses are empty).
    pub fn new(response: &ClosedLoopResponse) -> Option<StartUpdate> {
        let (knots, samples) = (start_knots(), start_samples());
        let mut g = DMatrix::zeros(2 * samples, 2 * knots);
        for n in 0..samples {
            let t = start_sample_time(n);
            for m in 0..knots {
                let (a, b) = (m as f64 * START_KNOT_S, (m + 1) as f64 * START_KNOT_S);
                if a >= t {
                    break;
                }
                for i in 0..2 {
                    let step = |tau| step_at(&response.command[i], response.dt, tau);
                    let pulse = step(t - a) - step(t - b);
                    g[(2 * n, 2 * m + i)] = pulse.x;
                    g[(2 * n + 1, 2 * m + i)] = pulse.y;
                }
            }
        }
        let gtg = g.transpose() * &g;
        let scale = gtg.trace() / gtg.nrows() as f64;
        if !scale.is_finite() || scale <= 0.0 {
            return None;
        }
        let mut a = gtg.clone();
        for k in 0..2 * knots {
            a[(k, k)] += START_RIDGE * scale;
        }
        // Differences between neighbouring knots of each axis, and the
        // last knot against zero (the window's end).
        let smooth = START_SMOOTH * scale;
        for m in 0..knots {
            for i in 0..2 {
                let k = 2 * m + i;
                a[(k, k)] += smooth;
                if m + 1 < knots {
                    let l = k + 2;
                    a[(l, l)] += smooth;
                    a[(k, l)] -= smooth;
                    a[(l, k)] -= smooth;
                }
            }
        }
        let regularization = &a - &gtg;
        let gain = a.cholesky()?.solve(&g.transpose()) * START_STEP;
        Some(StartUpdate {
            gain,
            model: SecantModel::new(g),
            regularization,
        })
    }

    /// Refines `G` from two flights ([`SecantModel::update`]): `du` the
    /// knots' change from one to the other, `de` the change of the errors
    /// (both in the response's frame, ordered as [`StartUpdate::change`]
    /// gives them). The step is then the damped Newton step on that `G`.
    pub fn secant(&mut self, du: &[Vector2<f64>], de: &[Vector2<f64>]) {
        if !self.model.update(&flatten(du), &flatten(de)) {
            return;
        }
        let g = self.model.jacobian();
        if let Some(c) = (g.transpose() * g + &self.regularization).cholesky() {
            self.gain = c.solve(&g.transpose()) * START_STEP;
        }
    }

    /// The change of the knots that `errors` (one per sample, m, in the
    /// response's frame) ask for, in the same frame.
    pub fn change(&self, errors: &[Vector2<f64>]) -> StartKnots {
        let du = &self.gain * flatten(errors);
        (0..du.len() / 2)
            .map(|m| -Vector2::new(du[2 * m], du[2 * m + 1]))
            .collect()
    }
}

/// `v` as one vector, entry `n`'s x and y at `2n` and `2n + 1` (the
/// order of [`StartUpdate`]'s rows and columns).
fn flatten(v: &[Vector2<f64>]) -> DVector<f64> {
    DVector::from_iterator(v.len() * 2, v.iter().flat_map(|v| [v.x, v.y]))
}

/// A sampled step response at `tau` s (zero before the step, held after
/// the last sample, linear between samples).
fn step_at(samples: &[Vector2<f64>], dt: f64, tau: f64) -> Vector2<f64> {
    if tau <= 0.0 || samples.is_empty() {
        return Vector2::zeros();
    }
    // Sample n is the error n ticks after the step began.
    let x = tau / dt;
    let n = x.floor() as usize;
    if n + 1 >= samples.len() {
        return samples[samples.len() - 1];
    }
    let f = x - n as f64;
    samples[n] * (1.0 - f) + samples[n + 1] * f
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A loop whose error follows the asked acceleration `c` as
    /// `ë = c − k_p e − k_d ė` per axis: its step response is known in
    /// closed form, and its lifted model is what the update inverts.
    fn second_order(kp: f64, kd: f64, dt: f64, seconds: f64) -> ClosedLoopResponse {
        let n = (seconds / dt).round() as usize;
        let (mut e, mut v) = (0.0f64, 0.0f64);
        let mut s = Vec::with_capacity(n);
        // Fine Euler steps between samples.
        let sub = 50;
        for _ in 0..n {
            s.push(e);
            for _ in 0..sub {
                let a = 1.0 - kp * e - kd * v;
                v += a * dt / sub as f64;
                e += v * dt / sub as f64;
            }
        }
        let x: Vec<Vector2<f64>> = s.iter().map(|&e| Vector2::new(e, 0.0)).collect();
        let y: Vec<Vector2<f64>> = s.iter().map(|&e| Vector2::new(0.0, e)).collect();
        ClosedLoopResponse {
            dt,
            command: [x.clone(), y.clone()],
            reference: [x, y],
        }
    }

    #[test]
    fn the_step_response_is_interpolated_and_held() {
        let s = vec![
            Vector2::new(0.0, 0.0),
            Vector2::new(1.0, 2.0),
            Vector2::new(3.0, 4.0),
        ];
        assert_eq!(step_at(&s, 0.1, -0.1), Vector2::zeros());
        assert!((step_at(&s, 0.1, 0.15) - Vector2::new(2.0, 3.0)).norm() < 1e-12);
        assert_eq!(step_at(&s, 0.1, 5.0), Vector2::new(3.0, 4.0));
    }

    #[test]
    fn knots_hold_over_their_interval_and_vanish_outside_the_window() {
        let knots: StartKnots = (0..start_knots())
            .map(|m| Vector2::new(m as f64, 0.0))
            .collect();
        assert_eq!(start_knot_at(&knots, 0.0).x, 0.0);
        assert_eq!(start_knot_at(&knots, 1.5 * START_KNOT_S).x, 1.0);
        assert_eq!(
            start_knot_at(&knots, START_WINDOW_S + 0.01),
            Vector2::zeros()
        );
        assert_eq!(start_knot_at(&knots, -0.5), Vector2::zeros());
        assert_eq!(start_knot_at(&knots, f64::NAN), Vector2::zeros());
    }

    /// On a linear loop (the lifted model is then exact up to the knots'
    /// sampling) the learning removes a start transient: the error of a
    /// loop asked to follow a reference that comes up to 1 m/s over a
    /// second (as a trajectory's ramp does), simulated independently of
    /// `G` by fine Euler steps, falls below a tenth within six flights.
    #[test]
    fn on_a_linear_loop_the_iteration_removes_the_start_transient() {
        let (kp, kd) = (9.0, 5.0);
        let response = second_order(kp, kd, 0.004, 6.0);
        let update = StartUpdate::new(&response).expect("regular");
        // The error e = p − p_ref of a vehicle at rest while the reference
        // comes up to v0 over `ramp` s on a quintic smoothstep (the loop is
        // not told its acceleration a_ref): ë = c − kp e − kd ė − a_ref,
        // e(0) = ė(0) = 0.
        let fly = |knots: &StartKnots| -> (Vec<Vector2<f64>>, f64) {
            let (v0, ramp) = (Vector2::new(1.0, -0.5), 1.0);
            let a_ref = |t: f64| {
                let x = (t / ramp).clamp(0.0, 1.0);
                v0 * (30.0 * x * x * (1.0 - x) * (1.0 - x) / ramp)
            };
            let dt = 1e-4;
            let (mut e, mut v) = (Vector2::zeros(), Vector2::zeros());
            let mut samples = Vec::new();
            let (mut t, mut sum, mut count) = (0.0, 0.0, 0);
            for n in 0..start_samples() {
                let until = start_sample_time(n);
                while t < until - 1e-9 {
                    let c = start_knot_at(knots, t);
                    let a = c - e * kp - v * kd - a_ref(t);
                    v += a * dt;
                    e += v * dt;
                    t += dt;
                    sum += e.norm();
                    count += 1;
                }
                samples.push(e);
            }
            (samples, sum / count as f64)
        };
        let mut knots: StartKnots = vec![Vector2::zeros(); start_knots()];
        let (mut errors, first) = fly(&knots);
        let mut last = first;
        for _ in 0..6 {
            for (k, d) in knots.iter_mut().zip(update.change(&errors)) {
                *k += d;
            }
            (errors, last) = fly(&knots);
        }
        assert!(first > 0.02, "the transient is there to remove: {first}");
        assert!(last < 0.1 * first, "mean error {first} → {last}");
    }

    #[test]
    fn a_loop_that_does_not_respond_gives_no_update() {
        let flat = vec![Vector2::zeros(); 100];
        let response = ClosedLoopResponse {
            dt: 0.004,
            command: [flat.clone(), flat.clone()],
            reference: [flat.clone(), flat],
        };
        assert!(StartUpdate::new(&response).is_none());
    }
}
