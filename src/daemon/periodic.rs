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
//! The correction depends on how the trajectory's axes fall on the
//! vehicle's: it is learnt at [`PERIODIC_HEADINGS`] headings and
//! interpolated between them (linearly in each harmonic).

use nalgebra::{Complex, ComplexField, Matrix2, Vector2, Vector3};
use std::f64::consts::TAU;
use std::time::Duration;

use super::preview::ClosedLoopResponse;
use super::probe_flight::ProbeBody;
use super::reference::Trajectory;
use super::step::ControlStep;
use crate::Airframe;

/// Harmonics of the trajectory's frequency corrected (0, the mean, … this).
pub const PERIODIC_HARMONICS: usize = 4;
/// Entries per heading: the mean and each harmonic.
const TERMS: usize = PERIODIC_HARMONICS + 1;
/// Headings the correction is learnt at, evenly spaced over the circle.
pub const PERIODIC_HEADINGS: usize = 8;
/// Corrections per heading (one per period flown, after a first period
/// that lets the start die out).
pub const PERIODIC_ITERATIONS: usize = 6;
/// The share of each Newton step taken (the next period's measurement
/// still carries the last change's transient).
const PERIODIC_STEP: f64 = 0.7;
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
    period_s: f64,
    /// `[i]`: learnt with the vehicle holding heading `i · 2π / n`.
    table: Vec<Harmonics>,
}

impl PeriodicCorrection {
    /// The trajectory it was learnt for.
    pub fn trajectory(&self) -> Trajectory {
        self.trajectory
    }

    /// The correction (world ENU, m/s²; vertical 0) at `t` seconds into the
    /// trajectory, the vehicle holding heading `yaw` (rad ENU).
    pub fn acceleration(&self, t: f64, yaw: f64) -> Vector3<f64> {
        series(&self.harmonics_at(yaw), &phases(TAU / self.period_s, t))
    }

    /// The largest harmonic amplitude at any heading, m/s².
    pub fn largest(&self) -> f64 {
        self.table
            .iter()
            .flat_map(|h| h.iter())
            .map(|v| v.x.modulus().max(v.y.modulus()))
            .fold(0.0, f64::max)
    }

    fn harmonics_at(&self, yaw: f64) -> Harmonics {
        let n = self.table.len();
        let x = yaw.rem_euclid(TAU) / TAU * n as f64;
        let i = (x.floor() as usize).min(n - 1);
        let f = x - i as f64;
        let (a, b) = (&self.table[i], &self.table[(i + 1) % n]);
        std::array::from_fn(|k| a[k] * Complex::new(1.0 - f, 0.0) + b[k] * Complex::new(f, 0.0))
    }

    /// Learns the correction of `step` on `airframe` for `trajectory`
    /// flown at `rate_hz` (none for a trajectory that is not periodic, or
    /// when a learning flight fails or asks more than it can trust).
    /// `response` is the step's identified closed loop; the step's settings
    /// are left as they were and its state reset.
    pub fn learn(
        airframe: &Airframe,
        step: &mut ControlStep,
        trajectory: Trajectory,
        rate_hz: f64,
        response: &ClosedLoopResponse,
    ) -> Option<Self> {
        let period_s = trajectory.period_s()?;
        let w = TAU / period_s;
        // The inverse of H_c at each harmonic, heading frame.
        let inverse: Vec<Matrix2<Complex<f64>>> = (0..TERMS)
            .map(|k| response.frequency_response(k as f64 * w).0.try_inverse())
            .collect::<Option<_>>()?;
        let heading_frame = step.observes_heading_frame();
        let mut table = Vec::with_capacity(PERIODIC_HEADINGS);
        for i in 0..PERIODIC_HEADINGS {
            let yaw = i as f64 * TAU / PERIODIC_HEADINGS as f64;
            let learnt = step.with_identification_settings(|step| {
                learn_at(
                    airframe,
                    step,
                    Flight {
                        trajectory,
                        period_s,
                        rate_hz,
                        yaw,
                        heading_frame,
                    },
                    &inverse,
                )
            });
            table.push(learnt?);
        }
        step.reset();
        let c = PeriodicCorrection {
            trajectory,
            period_s,
            table,
        };
        (c.largest() <= PERIODIC_MAX_CORRECTION).then_some(c)
    }
}

/// `e^{−ikωt}` for each term `k`: what a harmonic's amplitude is measured
/// against at `t`.
fn phases(w: f64, t: f64) -> [Complex<f64>; TERMS] {
    std::array::from_fn(|k| Complex::from_polar(1.0, -(k as f64) * w * t))
}

/// The series `Re Σₖ D_k e^{ikωt}` (world ENU, m/s²; vertical 0), given
/// [`phases`] at `t`.
fn series(d: &Harmonics, phases: &[Complex<f64>; TERMS]) -> Vector3<f64> {
    let mut sum = Vector2::zeros();
    for (dk, p) in d.iter().zip(phases) {
        sum += dk.map(|c| (c * p.conj()).re);
    }
    Vector3::new(sum.x, sum.y, 0.0)
}

/// Turns a world-frame complex 2-vector into the heading frame at `yaw`
/// (or back, with `-yaw`).
fn turn(v: &Vector2<Complex<f64>>, yaw: f64) -> Vector2<Complex<f64>> {
    let (s, c) = yaw.sin_cos();
    Vector2::new(v.x * c + v.y * s, -v.x * s + v.y * c)
}

/// One learning flight.
struct Flight {
    trajectory: Trajectory,
    period_s: f64,
    rate_hz: f64,
    /// The heading held, rad ENU.
    yaw: f64,
    /// Whether the net observes in its heading frame.
    heading_frame: bool,
}

/// Flies `flight` on the model for `1 + PERIODIC_ITERATIONS` periods,
/// correcting after each but the first.
fn learn_at(
    airframe: &Airframe,
    step: &mut ControlStep,
    flight: Flight,
    inverse: &[Matrix2<Complex<f64>>],
) -> Option<Harmonics> {
    let Flight {
        trajectory,
        period_s,
        rate_hz,
        yaw,
        heading_frame,
    } = flight;
    let dt = 1.0 / rate_hz;
    let per_period = (period_s * rate_hz).round() as usize;
    let mut body = ProbeBody::hovering(airframe, yaw)?;
    step.reset();
    let mut correction = PeriodicCorrection {
        trajectory,
        period_s,
        table: vec![[Vector2::zeros(); TERMS]],
    };
    let w = TAU / period_s;
    // The frame the identified response is in: the heading's for a
    // heading-frame net, the world's (identified facing east) otherwise.
    let frame_yaw = if heading_frame { yaw } else { 0.0 };
    let centre = Vector3::zeros();
    // When a period is a whole number of ticks (5.5 s at any even rate)
    // the flight is periodic in the tick index: the reference through the
    // preview (151 taps), from the second period on (the first sees the
    // trajectory's start), and the harmonics' phases are computed once,
    // not every period (they were half of the learning's time).
    let whole = (per_period as f64 * dt - period_s).abs() < 1e-9;
    let period_phases: Vec<[Complex<f64>; TERMS]> = (0..if whole { per_period } else { 0 })
        .map(|n| phases(w, n as f64 * dt))
        .collect();
    let mut references = Vec::with_capacity(if whole { per_period } else { 0 });
    for period in 0..=PERIODIC_ITERATIONS {
        let mut sums: Harmonics = [Vector2::zeros(); TERMS];
        for n in 0..per_period {
            let t = (period * per_period + n) as f64 * dt;
            let previewed = || {
                trajectory
                    .at_with_preview(&centre, t, step.tracking_preview(), yaw)
                    .with_yaw(yaw)
            };
            let (mut reference, phase) = if whole {
                let reference = match period {
                    0 => previewed(),
                    1 => {
                        references.push(previewed());
                        references[n]
                    }
                    _ => references[n],
                };
                (reference, period_phases[n])
            } else {
                (previewed(), phases(w, t))
            };
            // The correction so far.
            reference.acceleration += series(&correction.table[0], &phase);
            let state = body.estimate(1_000_000 + (t * 1e6).round() as u64);
            let e = (state.position - reference.position).xy();
            if !e.norm().is_finite() || e.norm() >= PERIODIC_MAX_ERROR_M {
                return None;
            }
            for (s, p) in sums.iter_mut().zip(&phase) {
                *s += e.map(|x| Complex::new(x, 0.0)) * *p;
            }
            let command = step.step(&state, &reference, Duration::ZERO).ok()?;
            body.step(command.active_controls(), dt);
        }
        if period == 0 {
            continue;
        }
        for (k, s) in sums.iter().enumerate() {
            // The mean once, each harmonic's amplitude twice its share.
            let scale = if k == 0 { 1.0 } else { 2.0 } / per_period as f64;
            let error = turn(&(s * Complex::new(scale, 0.0)), frame_yaw);
            let step_k = inverse[k] * error;
            correction.table[0][k] -= turn(&step_k, -frame_yaw) * Complex::new(PERIODIC_STEP, 0.0);
        }
    }
    Some(correction.table[0])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn correction(table: Vec<Harmonics>) -> PeriodicCorrection {
        PeriodicCorrection {
            trajectory: Trajectory::Lissajous,
            period_s: 5.5,
            table,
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
