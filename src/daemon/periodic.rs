//! The periodic correction: what the tracking preview cannot give on a
//! periodic trajectory, learnt on the daemon's model of the vehicle.
//!
//! The preview ([`TrackingPreview`]) inverts the closed loop identified by
//! small steps about hover. On a large figure the loop is not that one:
//! on hex_x's Lissajous the error keeps 0.09–0.10 m at the figure's
//! frequencies, and the same flights in low fidelity keep the same, so the
//! daemon's own model ([`ProbeBody`]: rigid body and motor lag) reproduces
//! it. For a periodic trajectory the daemon therefore flies the trajectory
//! on that model under the real step (the identification's settings: see
//! [`ControlStep::with_identification_settings`]) and corrects the asked
//! acceleration harmonic by harmonic, each period: with `E_k` the error's
//! `k`-th harmonic over the last period (horizontal, heading frame),
//! `D_k ← D_k − H_c(kω)⁻¹ E_k`, `H_c` the identified response of the error
//! to the asked acceleration ([`ClosedLoopResponse`]). Newton's step on the
//! linear model; the model flown is the nonlinear loop, so the iteration
//! converges to the loop's own answer where the linear model points the
//! right way. The mean (`k = 0`) is corrected too: the net's own offset,
//! which in flight the integral action would otherwise carry.
//!
//! The loop on a large figure is not the one identified about hover, so
//! the linear model is refined by a secant after each period measured
//! ([`SecantModel`]: the harmonics couple on the figure, which the hover
//! model's one block per harmonic does not know), the step is halved
//! after a period whose error grew (and grows back after one whose error
//! shrank), each correction's transient is flown out for
//! [`PERIODIC_SETTLE_PERIODS`] before the next period is measured, and
//! the harmonics kept are those of the period flown closest.
//!
//! The model is integrated as the SITL plant is (RK4): on semi-implicit
//! Euler's, the harmonics learnt left 1–2 mm of the figure's own
//! frequencies in the plant's noise-free flights.
//!
//! The start from hover is not periodic: after the harmonics, each
//! heading learns a [start correction](super::start_correction) over the
//! first seconds, on the same model, with the harmonics in place.
//!
//! The correction depends on how the trajectory's axes fall on the
//! vehicle's: it is learnt at [`PERIODIC_HEADINGS`] headings and
//! interpolated between them (linearly in each harmonic and knot).

use nalgebra::{Complex, ComplexField, DMatrix, DVector, Matrix2, Vector2, Vector3};
use std::f64::consts::TAU;
use std::time::Duration;

use super::preview::ClosedLoopResponse;
use super::probe_flight::ProbeBody;
use super::reference::{Reference, Trajectory};
use super::secant::SecantModel;
use super::start_correction::{
    START_ITERATIONS, StartKnots, StartUpdate, start_knot_at, start_knots, start_sample_time,
    start_samples,
};
use super::step::ControlStep;
use crate::Airframe;

/// Harmonics of the trajectory's frequency corrected (0, the mean, … this).
pub const PERIODIC_HARMONICS: usize = 6;
/// Entries per heading: the mean and each harmonic.
const TERMS: usize = PERIODIC_HARMONICS + 1;
/// Headings the correction is learnt at, evenly spaced over the circle.
pub const PERIODIC_HEADINGS: usize = 8;
/// Corrections per heading (each after a measured period; the first
/// period, which sees the start, is not measured).
pub const PERIODIC_ITERATIONS: usize = 20;
/// Periods flown unmeasured after each correction: its transient. Measured
/// right after a change, hex_x's error bounced between periods by 3×
/// where the change was small.
pub const PERIODIC_SETTLE_PERIODS: usize = 1;
/// The share of each Newton step taken at first (the next period's
/// measurement still carries the last change's transient).
const PERIODIC_STEP: f64 = 0.7;
/// The least share taken after steps that made the error grow.
const PERIODIC_MIN_STEP: f64 = 0.2;
/// A learning flight further than this from its reference failed, m.
const PERIODIC_MAX_ERROR_M: f64 = 1.0;
/// A correction larger than this (m/s², any harmonic) is not trusted.
const PERIODIC_MAX_CORRECTION: f64 = 5.0;

/// Harmonic amplitudes of the correction at one heading: `[k]` is the
/// complex amplitude (world x, y; m/s²) of harmonic `k` (`[0]` the mean,
/// real), so the correction is `Re Σₖ D_k e^{ikωt}`.
type Harmonics = [Vector2<Complex<f64>>; TERMS];

/// The correction added to the asked horizontal acceleration on one
/// periodic trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct PeriodicCorrection {
    trajectory: Trajectory,
    /// The trajectory's ramp from rest, s ([`Trajectory::clock`]).
    ramp_s: f64,
    period_s: f64,
    /// `[i]`: learnt with the vehicle holding heading `i · 2π / n`.
    table: Vec<Harmonics>,
    /// `[i]`: the start correction at the same heading (world x, y).
    start: Vec<StartKnots>,
}

impl PeriodicCorrection {
    /// The trajectory it was learnt for.
    pub fn trajectory(&self) -> Trajectory {
        self.trajectory
    }

    /// The correction (world ENU, m/s²; vertical 0) at `t` seconds into the
    /// trajectory, the vehicle holding heading `yaw` (rad ENU). The
    /// harmonics run on the trajectory's own clock and scale, as the
    /// trajectory's acceleration does, with the square of its rate: a
    /// trajectory coming up to speed gets them as it does its own figure
    /// (the mean, the net's offset, is there at rest too).
    /// Over the first
    /// [`START_WINDOW_S`](super::start_correction::START_WINDOW_S) the
    /// start correction adds to it.
    pub fn acceleration(&self, t: f64, yaw: f64) -> Vector3<f64> {
        let clock = self.trajectory.clock(t, self.ramp_s);
        let (i, j, f) = self.neighbours(yaw);
        let (a, b) = (&self.table[i], &self.table[j]);
        let d: Harmonics = std::array::from_fn(|k| {
            a[k] * Complex::new(1.0 - f, 0.0) + b[k] * Complex::new(f, 0.0)
        });
        let start =
            start_knot_at(&self.start[i], t) * (1.0 - f) + start_knot_at(&self.start[j], t) * f;
        series(
            &d,
            &phases(TAU / self.period_s, clock.tau),
            clock.rate * clock.rate,
        ) + Vector3::new(start.x, start.y, 0.0)
    }

    /// The largest harmonic amplitude or start knot at any heading, m/s².
    pub fn largest(&self) -> f64 {
        let harmonics = self
            .table
            .iter()
            .flat_map(|h| h.iter())
            .map(|v| v.x.modulus().max(v.y.modulus()));
        let knots = self.start.iter().flatten().map(|v| v.amax());
        harmonics.chain(knots).fold(0.0, f64::max)
    }

    /// The two learnt headings around `yaw` and the weight of the second.
    fn neighbours(&self, yaw: f64) -> (usize, usize, f64) {
        let n = self.table.len();
        let x = yaw.rem_euclid(TAU) / TAU * n as f64;
        let i = (x.floor() as usize).min(n - 1);
        (i, (i + 1) % n, x - i as f64)
    }

    /// Learns the correction of `step` on `airframe` for `trajectory`
    /// (coming up to speed over `ramp_s`) flown at `rate_hz` (none for a trajectory that is not periodic, or
    /// when a learning flight fails or asks more than it can trust).
    /// `response` is the step's identified closed loop; the step's settings
    /// are left as they were and its state reset.
    pub fn learn(
        airframe: &Airframe,
        step: &mut ControlStep,
        trajectory: Trajectory,
        ramp_s: f64,
        rate_hz: f64,
        response: &ClosedLoopResponse,
    ) -> Option<Self> {
        let period_s = trajectory.period_s()?;
        let w = TAU / period_s;
        // H_c at each harmonic, in the response's frame, as the packed
        // harmonics' Jacobian (regular: the learning steps through its
        // inverse).
        let harmonic_response: Vec<Matrix2<Complex<f64>>> = (0..TERMS)
            .map(|k| response.frequency_response(k as f64 * w).0)
            .collect();
        let jacobian = harmonic_jacobian(&harmonic_response);
        if !jacobian.clone().lu().is_invertible() {
            return None;
        }
        let start_update = StartUpdate::new(response)?;
        let heading_frame = step.observes_heading_frame();
        let mut table = Vec::with_capacity(PERIODIC_HEADINGS);
        let mut start = Vec::with_capacity(PERIODIC_HEADINGS);
        for i in 0..PERIODIC_HEADINGS {
            let yaw = i as f64 * TAU / PERIODIC_HEADINGS as f64;
            let learnt = step.with_identification_settings(|step| {
                learn_at(
                    airframe,
                    step,
                    Flight {
                        trajectory,
                        ramp_s,
                        period_s,
                        rate_hz,
                        yaw,
                        heading_frame,
                    },
                    &jacobian,
                    &start_update,
                )
            });
            let (harmonics, knots) = learnt?;
            table.push(harmonics);
            start.push(knots);
        }
        step.reset();
        let c = PeriodicCorrection {
            trajectory,
            ramp_s,
            period_s,
            table,
            start,
        };
        (c.largest() <= PERIODIC_MAX_CORRECTION).then_some(c)
    }
}

/// `e^{−ikωτ}` for each term `k`: what a harmonic's amplitude is measured
/// against at the trajectory's time `τ`.
fn phases(w: f64, tau: f64) -> [Complex<f64>; TERMS] {
    std::array::from_fn(|k| Complex::from_polar(1.0, -(k as f64) * w * tau))
}

/// The series `D_0 + s Re Σ_{k≥1} D_k e^{ikωτ}` (world ENU, m/s²;
/// vertical 0), given [`phases`] at `τ` and the harmonics' scale `s`.
fn series(d: &Harmonics, phases: &[Complex<f64>; TERMS], scale: f64) -> Vector3<f64> {
    let mut sum = d[0].map(|c| c.re);
    for (dk, p) in d.iter().zip(phases).skip(1) {
        sum += dk.map(|c| (c * p.conj()).re) * scale;
    }
    Vector3::new(sum.x, sum.y, 0.0)
}

/// Turns a world-frame complex 2-vector into the heading frame at `yaw`
/// (or back, with `-yaw`).
fn turn(v: &Vector2<Complex<f64>>, yaw: f64) -> Vector2<Complex<f64>> {
    let (s, c) = yaw.sin_cos();
    Vector2::new(v.x * c + v.y * s, -v.x * s + v.y * c)
}

/// [`turn`] for a real 2-vector.
fn turn_real(v: &Vector2<f64>, yaw: f64) -> Vector2<f64> {
    turn(&v.map(|c| Complex::new(c, 0.0)), yaw).map(|c| c.re)
}

/// One heading's learning flights.
#[derive(Clone, Copy)]
struct Flight {
    trajectory: Trajectory,
    ramp_s: f64,
    period_s: f64,
    rate_hz: f64,
    /// The heading held, rad ENU.
    yaw: f64,
    /// Whether the net observes in its heading frame.
    heading_frame: bool,
}

impl Flight {
    /// The frame the identified response is in: the heading's for a
    /// heading-frame net, the world's (identified facing east) otherwise.
    fn frame_yaw(&self) -> f64 {
        if self.heading_frame { self.yaw } else { 0.0 }
    }

    /// The trajectory's reference `t` s in, through the step's preview,
    /// around the origin, holding the heading.
    fn reference(&self, step: &ControlStep, t: f64) -> Reference {
        self.trajectory
            .at_with_preview(
                &Vector3::zeros(),
                t,
                self.ramp_s,
                step.tracking_preview(),
                self.yaw,
            )
            .with_yaw(self.yaw)
    }
}

/// One tick of a learning flight: the model's state `t` s in against
/// `reference`, then the step's command flown on it for `dt`. The
/// horizontal error (world, m), or `None` when the flight failed.
fn learning_tick(
    body: &mut ProbeBody,
    step: &mut ControlStep,
    reference: &Reference,
    t: f64,
    dt: f64,
) -> Option<Vector2<f64>> {
    let state = body.estimate(1_000_000 + (t * 1e6).round() as u64);
    let e = (state.position - reference.position).xy();
    if !e.norm().is_finite() || e.norm() >= PERIODIC_MAX_ERROR_M {
        return None;
    }
    let command = step.step(&state, reference, Duration::ZERO).ok()?;
    body.step(command.active_controls(), dt);
    Some(e)
}

/// The harmonics, then the start, of one heading.
fn learn_at(
    airframe: &Airframe,
    step: &mut ControlStep,
    flight: Flight,
    jacobian: &DMatrix<f64>,
    start_update: &StartUpdate,
) -> Option<(Harmonics, StartKnots)> {
    let (harmonics, periodic_error_m) = learn_harmonics(airframe, step, flight, jacobian)?;
    let (knots, start_error_rms_m) = learn_start(airframe, step, flight, harmonics, start_update)?;
    tracing::debug!(
        heading_deg = flight.yaw.to_degrees(),
        periodic_error_m,
        start_error_rms_m,
        "periodic correction learnt at a heading"
    );
    Some((harmonics, knots))
}

/// Flies `flight` on the model for `1 + PERIODIC_ITERATIONS ·
/// (1 + PERIODIC_SETTLE_PERIODS)` periods, correcting the harmonics after
/// each measured one by a Newton step on the identified loop as the
/// flights have refined it ([`SecantModel`]). The harmonics of the period
/// flown closest, and that period's error (m).
fn learn_harmonics(
    airframe: &Airframe,
    step: &mut ControlStep,
    flight: Flight,
    jacobian: &DMatrix<f64>,
) -> Option<(Harmonics, f64)> {
    let dt = 1.0 / flight.rate_hz;
    let per_period = (flight.period_s * flight.rate_hz).round() as usize;
    let mut body = ProbeBody::hovering(airframe, flight.yaw)?;
    step.reset();
    let mut harmonics: Harmonics = [Vector2::zeros(); TERMS];
    let w = TAU / flight.period_s;
    let frame_yaw = flight.frame_yaw();
    // When a period is a whole number of ticks (5.5 s at any even rate)
    // the flight is periodic in the tick index from the second period on
    // (the first sees the trajectory's start): the reference through the
    // preview (151 taps) and the harmonics' phases are then computed in
    // the second period and reused, not every period (they were half of
    // the learning's time).
    let whole = (per_period as f64 * dt - flight.period_s).abs() < 1e-9;
    let (mut gain, mut last_size) = (PERIODIC_STEP, f64::INFINITY);
    // The harmonics of the period flown closest, and its error.
    let mut best = (f64::INFINITY, harmonics);
    let mut cached: Vec<(Reference, [Complex<f64>; TERMS], f64)> =
        Vec::with_capacity(if whole { per_period } else { 0 });
    // The model of how the errors answer the harmonics, refined by each
    // period measured; and the harmonics and errors measured last.
    let mut model = SecantModel::new(jacobian.clone());
    let mut last: Option<(DVector<f64>, DVector<f64>)> = None;
    let periods = 1 + PERIODIC_ITERATIONS * (1 + PERIODIC_SETTLE_PERIODS);
    for period in 0..periods {
        let mut sums: Harmonics = [Vector2::zeros(); TERMS];
        for n in 0..per_period {
            let t = (period * per_period + n) as f64 * dt;
            let fresh = || {
                let clock = flight.trajectory.clock(t, flight.ramp_s);
                let reference = flight.reference(step, t);
                (reference, phases(w, clock.tau), clock.rate * clock.rate)
            };
            let (mut reference, phase, scale) = match period {
                1 if whole => {
                    cached.push(fresh());
                    cached[n]
                }
                2.. if whole => cached[n],
                _ => fresh(),
            };
            // The correction so far.
            reference.acceleration += series(&harmonics, &phase, scale);
            let e = learning_tick(&mut body, step, &reference, t, dt)?;
            for (s, p) in sums.iter_mut().zip(&phase) {
                *s += e.map(|x| Complex::new(x, 0.0)) * *p;
            }
        }
        // The first period sees the start; after a correction, the next
        // PERIODIC_SETTLE_PERIODS let its transient die out.
        if period == 0 || period % (1 + PERIODIC_SETTLE_PERIODS) != 0 {
            continue;
        }
        // The mean once, each harmonic's amplitude twice its share; in the
        // response's frame.
        let errors: Harmonics = std::array::from_fn(|k| {
            let scale = if k == 0 { 1.0 } else { 2.0 } / per_period as f64;
            turn(&(sums[k] * Complex::new(scale, 0.0)), frame_yaw)
        });
        let size = errors.iter().map(|e| e.norm_squared()).sum::<f64>().sqrt();
        // The loop on the figure is not the one identified about hover
        // (hex_x's own offset on it is 0.15 m, against 0.02 m at rest):
        // where a step made the error grow the next one is halved, and
        // where it shrank the next grows back by a quarter.
        gain = if size > last_size {
            (gain * 0.5).max(PERIODIC_MIN_STEP)
        } else {
            (gain * 1.25).min(PERIODIC_STEP)
        };
        last_size = size;
        if size < best.0 {
            best = (size, harmonics);
        }
        // In the response's frame, as real vectors.
        let x = pack(&std::array::from_fn(|k| turn(&harmonics[k], frame_yaw)));
        let e = pack(&errors);
        if let Some((x0, e0)) = &last {
            model.update(&(&x - x0), &(&e - e0));
        }
        let Some(newton) = model.jacobian().clone().lu().solve(&e) else {
            break;
        };
        let next = unpack(&(&x - newton * gain));
        last = Some((x, e));
        for (h, n) in harmonics.iter_mut().zip(&next) {
            *h = turn(n, -frame_yaw);
        }
    }
    Some((best.1, best.0))
}

/// Length of a [`pack`]ed harmonics vector: the mean's two real entries,
/// then each harmonic's two complex ones.
const PACKED: usize = 2 + 4 * (TERMS - 1);

/// Harmonics as one real vector: the mean's x and y, then for each
/// harmonic `k` the real parts of x and y and their imaginary parts.
fn pack(h: &Harmonics) -> DVector<f64> {
    let mut v = DVector::zeros(PACKED);
    v[0] = h[0].x.re;
    v[1] = h[0].y.re;
    for (k, d) in h.iter().enumerate().skip(1) {
        let o = 2 + 4 * (k - 1);
        v[o] = d.x.re;
        v[o + 1] = d.y.re;
        v[o + 2] = d.x.im;
        v[o + 3] = d.y.im;
    }
    v
}

/// The harmonics a [`pack`]ed vector holds.
fn unpack(v: &DVector<f64>) -> Harmonics {
    std::array::from_fn(|k| {
        if k == 0 {
            Vector2::new(Complex::new(v[0], 0.0), Complex::new(v[1], 0.0))
        } else {
            let o = 2 + 4 * (k - 1);
            Vector2::new(
                Complex::new(v[o], v[o + 2]),
                Complex::new(v[o + 1], v[o + 3]),
            )
        }
    })
}

/// The [`pack`]ed errors' answer to the [`pack`]ed harmonics on the
/// identified loop: harmonic `k` answers through `H_c(kω)` alone (the
/// mean through its real part), so the matrix is block diagonal, each
/// complex 2×2 block written as the real 4×4 `[Re −Im; Im Re]`.
fn harmonic_jacobian(response: &[Matrix2<Complex<f64>>]) -> DMatrix<f64> {
    let mut j = DMatrix::zeros(PACKED, PACKED);
    for a in 0..2 {
        for b in 0..2 {
            j[(a, b)] = response[0][(a, b)].re;
        }
    }
    for (k, h) in response.iter().enumerate().take(TERMS).skip(1) {
        let o = 2 + 4 * (k - 1);
        for a in 0..2 {
            for b in 0..2 {
                let c = h[(a, b)];
                j[(o + a, o + b)] = c.re;
                j[(o + a, o + 2 + b)] = -c.im;
                j[(o + 2 + a, o + b)] = c.im;
                j[(o + 2 + a, o + 2 + b)] = c.re;
            }
        }
    }
    j
}

/// Flies the first seconds of `flight` from hover (the start window and
/// its settling time, [`super::start_correction`]) [`START_ITERATIONS`]
/// times with `harmonics` in place, correcting the start after each: each
/// flight's knots are the best flight's plus a step along its errors,
/// halved after a flight that did worse than the best. The best knots
/// (world) and their RMS error (m; `None` when nothing was learnt).
fn learn_start(
    airframe: &Airframe,
    step: &mut ControlStep,
    flight: Flight,
    harmonics: Harmonics,
    start_update: &StartUpdate,
) -> Option<(StartKnots, Option<f64>)> {
    // The one-heading correction the flights ask, as the flight will ask
    // it (`acceleration` at heading 0 is its only entry).
    let mut correction = PeriodicCorrection {
        trajectory: flight.trajectory,
        ramp_s: flight.ramp_s,
        period_s: flight.period_s,
        table: vec![harmonics],
        start: vec![vec![Vector2::zeros(); start_knots()]],
    };
    // A trajectory that starts at full speed (no ramp) asks a step in
    // velocity: the start is saturated, the lifted model does not hold,
    // and learning it made quad_x's Lissajous worse (0.046 m against 0.011
    // m without): it is learnt only with a ramp.
    if flight.ramp_s <= 0.0 {
        return Some((correction.start.swap_remove(0), None));
    }
    let dt = 1.0 / flight.rate_hz;
    let frame_yaw = flight.frame_yaw();
    // The reference through the preview is the same every flight: computed
    // in the first, reused after.
    let mut references: Vec<Reference> = Vec::new();
    let mut best: Option<(f64, StartKnots, Vec<Vector2<f64>>)> = None;
    let mut gain = 1.0;
    // This heading's own model, refined by its flights.
    let mut update = start_update.clone();
    for _ in 0..START_ITERATIONS {
        let mut body = ProbeBody::hovering(airframe, flight.yaw)?;
        step.reset();
        let mut errors = Vec::with_capacity(start_samples());
        let mut n = 0usize;
        while errors.len() < start_samples() {
            let t = n as f64 * dt;
            if n == references.len() {
                references.push(flight.reference(step, t));
            }
            let mut reference = references[n];
            n += 1;
            reference.acceleration += correction.acceleration(t, 0.0);
            let e = learning_tick(&mut body, step, &reference, t, dt)?;
            // Each knot's sample: the error at the first tick at or past
            // its end.
            if t + 0.5 * dt >= start_sample_time(errors.len()) {
                errors.push(turn_real(&e, frame_yaw));
            }
        }
        let size = errors.iter().map(|e| e.norm_squared()).sum::<f64>();
        tracing::trace!(
            heading_deg = flight.yaw.to_degrees(),
            start_error_rms_m = (size / errors.len() as f64).sqrt(),
            gain,
            "start correction flight"
        );
        // What this flight's knots changed from the best flight's did to
        // the errors (response frame).
        if let Some((_, knots, best_errors)) = &best {
            let du: StartKnots = correction.start[0]
                .iter()
                .zip(knots)
                .map(|(a, b)| turn_real(&(a - b), frame_yaw))
                .collect();
            let de: Vec<Vector2<f64>> =
                errors.iter().zip(best_errors).map(|(a, b)| a - b).collect();
            update.secant(&du, &de);
        }
        match &best {
            Some((b, ..)) if size >= *b => gain *= 0.5,
            _ => best = Some((size, correction.start[0].clone(), errors)),
        }
        let (_, knots, errors) = best.as_ref()?;
        let change = update.change(errors);
        for ((knot, from), change) in correction.start[0].iter_mut().zip(knots).zip(change) {
            *knot = from + turn_real(&change, -frame_yaw) * gain;
        }
    }
    let (size, knots, errors) = best?;
    Some((knots, Some((size / errors.len() as f64).sqrt())))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn correction(table: Vec<Harmonics>) -> PeriodicCorrection {
        let start = vec![vec![Vector2::zeros(); start_knots()]; table.len()];
        PeriodicCorrection {
            trajectory: Trajectory::Lissajous,
            ramp_s: 0.0,
            period_s: 5.5,
            table,
            start,
        }
    }

    #[test]
    fn the_correction_is_its_harmonic_series() {
        // Mean (0.1, −0.2); harmonic 1: 0.3 cos(ωt) in x; harmonic 3:
        // 0.4 sin(3ωt) in y (amplitude −0.4i: Re(−0.4i e^{iθ}) = 0.4 sin θ).
        let mut h: Harmonics = [Vector2::zeros(); TERMS];
        h[0] = Vector2::new(Complex::new(0.1, 0.0), Complex::new(-0.2, 0.0));
        h[1].x = Complex::new(0.3, 0.0);
        h[3].y = Complex::new(0.0, -0.4);
        let c = correction(vec![h; PERIODIC_HEADINGS]);
        let w = TAU / 5.5;
        for k in 0..40 {
            let t = k as f64 * 0.37;
            let a = c.acceleration(t, 1.0);
            let x = 0.1 + 0.3 * (w * t).cos();
            let y = -0.2 + 0.4 * (3.0 * w * t).sin();
            assert!(
                (a.x - x).abs() < 1e-12 && (a.y - y).abs() < 1e-12,
                "{t}: {a}"
            );
            assert_eq!(a.z, 0.0);
        }
        assert!((c.largest() - 0.4).abs() < 1e-12);
    }

    #[test]
    fn while_the_trajectory_comes_up_to_speed_the_harmonics_scale_with_its_rate_squared() {
        // Mean 0.1 in x; harmonic 1: 0.3 cos(ωτ) in x. A start knot of
        // 0.5 in y over the window's first knot.
        let mut h: Harmonics = [Vector2::zeros(); TERMS];
        h[0].x = Complex::new(0.1, 0.0);
        h[1].x = Complex::new(0.3, 0.0);
        let mut c = correction(vec![h; PERIODIC_HEADINGS]);
        c.ramp_s = 1.0;
        c.start[3][0] = Vector2::new(0.0, 0.5);
        let w = TAU / 5.5;
        for t in [0.0, 0.25, 0.5, 0.9, 1.0, 3.0] {
            let clock = Trajectory::Lissajous.clock(t, 1.0);
            let a = c.acceleration(t, 0.0);
            let x = 0.1 + clock.rate.powi(2) * 0.3 * (w * clock.tau).cos();
            assert!((a.x - x).abs() < 1e-12, "{t}: {a}");
            assert_eq!(a.y, 0.0);
        }
        // At rest only the mean; halfway the rate is ½, its square ¼.
        assert!((c.acceleration(0.0, 0.0).x - 0.1).abs() < 1e-12);
        let half = Trajectory::Lissajous.clock(0.5, 1.0);
        assert!((half.rate - 0.5).abs() < 1e-12);
        // The knot of heading 3 acts only there (and halfway to it) and
        // only over its interval.
        let step = TAU / PERIODIC_HEADINGS as f64;
        assert!((c.acceleration(0.0, 3.0 * step).y - 0.5).abs() < 1e-12);
        assert!((c.acceleration(0.0, 2.5 * step).y - 0.25).abs() < 1e-12);
        assert_eq!(c.acceleration(0.5, 3.0 * step).y, 0.0);
        assert!((c.largest() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn between_headings_the_harmonics_are_interpolated() {
        // Heading i holds a mean of i in x: halfway between two headings
        // the mean is halfway, and past the last heading it wraps to the
        // first.
        let table: Vec<Harmonics> = (0..PERIODIC_HEADINGS)
            .map(|i| {
                let mut h: Harmonics = [Vector2::zeros(); TERMS];
                h[0].x = Complex::new(i as f64, 0.0);
                h
            })
            .collect();
        let c = correction(table);
        let step = TAU / PERIODIC_HEADINGS as f64;
        assert!((c.acceleration(0.0, 2.0 * step).x - 2.0).abs() < 1e-9);
        assert!((c.acceleration(0.0, 2.5 * step).x - 2.5).abs() < 1e-9);
        assert!((c.acceleration(0.0, -0.5 * step).x - 3.5).abs() < 1e-9);
        let last = (PERIODIC_HEADINGS - 1) as f64;
        assert!((c.acceleration(0.0, (last + 0.25) * step).x - 0.75 * last).abs() < 1e-9);
    }

    #[test]
    fn the_packed_jacobian_is_the_complex_response_harmonic_by_harmonic() {
        // Harmonics and responses with every entry distinct.
        let c = |a: f64, b: f64| Complex::new(a, b);
        let h: Harmonics = std::array::from_fn(|k| {
            let k = k as f64;
            if k == 0.0 {
                Vector2::new(c(0.3, 0.0), c(-0.7, 0.0))
            } else {
                Vector2::new(c(k, -0.5 * k), c(0.25 - k, 0.1 * k))
            }
        });
        assert_eq!(unpack(&pack(&h)), h);
        let response: Vec<Matrix2<Complex<f64>>> = (0..TERMS)
            .map(|k| {
                let k = k as f64;
                Matrix2::new(c(1.0 + k, 0.2), c(-0.3, k), c(0.5, -k), c(2.0, 0.1 * k))
            })
            .collect();
        // The real block-diagonal matrix on the packed vector against the
        // complex product per harmonic (the mean through the real part).
        let got = unpack(&(harmonic_jacobian(&response) * pack(&h)));
        for k in 0..TERMS {
            let r = if k == 0 {
                response[0].map(|z| c(z.re, 0.0))
            } else {
                response[k]
            };
            let want = r * h[k];
            assert!((got[k] - want).norm() < 1e-12, "{k}: {} vs {want}", got[k]);
        }
    }

    #[test]
    fn turning_into_the_heading_frame_and_back_is_the_identity() {
        let v = Vector2::new(Complex::new(0.3, -0.1), Complex::new(-0.7, 0.2));
        for yaw in [0.0, 0.4, -2.0, 3.0] {
            let back = turn(&turn(&v, yaw), -yaw);
            assert!((back - v).norm() < 1e-12);
        }
        // Facing north (ENU yaw 90°), world east is the vehicle's right.
        let east = Vector2::new(Complex::new(1.0, 0.0), Complex::new(0.0, 0.0));
        let h = turn(&east, std::f64::consts::FRAC_PI_2);
        assert!((h.x.re).abs() < 1e-12 && (h.y.re + 1.0).abs() < 1e-12);
    }
}
