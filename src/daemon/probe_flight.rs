//! Closed-loop probe flights: part of a bundle's validation. A bundle is
//! judged by flying it, not only by the finiteness of its outputs: a net
//! with a corrupted weight or a lost output squashing can give finite,
//! in-range commands on every probe state and still fly into the ground.
//!
//! Each probe starts the vehicle near its set-point (a few decimetres off,
//! tilted by 10°, at one of eight headings) and flies the whole control
//! step against a noise-free rigid body with first-order motor lag (the
//! paper's eqs. 2–5, integrated by RK4 at the control rate; the
//! SITL plant is the full model and a test compares the two). The bundle
//! passes when every probe stays within [`PROBE_MAX_EXCURSION_M`] and ends
//! within [`PROBE_SETTLED_M`] of the set-point, slower than
//! [`PROBE_SETTLED_SPEED`].

use std::time::Duration;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::Serialize;

use super::body_model::BodyModel;
use super::reference::Reference;
use super::step::ControlStep;
use crate::Airframe;
use crate::allocation::{AllocationProblem, Flyability};
use crate::link::VehicleEstimate;

/// Probe flights per validation (one per 45° of heading).
pub const PROBE_FLIGHTS: usize = 8;
/// Length of each, s.
pub const PROBE_FLIGHT_S: f64 = 4.0;
/// Their control and integration rate, Hz.
pub const PROBE_RATE_HZ: f64 = 250.0;
/// Largest distance from the set-point at the end, m.
pub const PROBE_SETTLED_M: f64 = 0.15;
/// Largest speed at the end, m/s.
pub const PROBE_SETTLED_SPEED: f64 = 0.3;
/// Largest distance from the set-point at any time, m.
pub const PROBE_MAX_EXCURSION_M: f64 = 1.5;

/// One probe flight's outcome.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ProbeFlight {
    /// Heading, degrees ENU.
    pub heading_deg: f64,
    /// Start offset from the set-point, m.
    pub start: [f64; 3],
    /// Distance from the set-point at the end, m.
    pub final_error_m: f64,
    /// Speed at the end, m/s.
    pub final_speed: f64,
    /// Largest distance from the set-point, m.
    pub max_error_m: f64,
    /// Why the flight stopped early (a step fault), if it did.
    pub fault: Option<String>,
}

impl ProbeFlight {
    /// Whether it meets the bounds.
    pub fn passed(&self) -> bool {
        self.fault.is_none()
            && self.max_error_m <= PROBE_MAX_EXCURSION_M
            && self.final_error_m <= PROBE_SETTLED_M
            && self.final_speed <= PROBE_SETTLED_SPEED
    }
}

/// The noise-free body a probe flies: rigid body (eqs. 2–5) with
/// first-order motor lag, classic RK4 with the lagged thrust exact at its
/// stages (the SITL plant's scheme: the corrections learnt on this body
/// are flown on the vehicle, and semi-implicit Euler's half-step phase
/// lead at 250 Hz left millimetres of the figure uncorrected).
pub struct ProbeBody {
    problem: AllocationProblem,
    model: BodyModel,
    thrust: Vec<f64>,
    target: Vec<f64>,
    p: Vector3<f64>,
    v: Vector3<f64>,
    q: UnitQuaternion<f64>,
    w: Vector3<f64>,
}

impl ProbeBody {
    /// `airframe` at `state` (velocity, rates and all), rotors at `thrust`
    /// (N); `None` if the inertia cannot be inverted.
    pub fn new(airframe: &Airframe, state: &VehicleEstimate, thrust: &[f64]) -> Option<Self> {
        Some(ProbeBody {
            problem: AllocationProblem::from_airframe(airframe),
            model: BodyModel::new(airframe)?,
            thrust: thrust.to_vec(),
            target: thrust.to_vec(),
            p: state.position,
            v: state.velocity,
            q: state.attitude,
            w: state.body_rates,
        })
    }

    /// `airframe` hovering at rest at the origin, level, facing `yaw` (rad
    /// ENU), every rotor at the hover thrust: where the identification and
    /// learning flights start (their clock at 1 s).
    pub fn hovering(airframe: &Airframe, yaw: f64) -> Option<Self> {
        let hover = crate::allocation::Flyability::of(airframe)
            .ok()?
            .hover_thrust;
        let start = VehicleEstimate {
            time_usec: 1_000_000,
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            body_rates: Vector3::zeros(),
        };
        ProbeBody::new(airframe, &start, hover.as_slice())
    }

    /// The state, stamped `time_usec`.
    pub fn estimate(&self, time_usec: u64) -> VehicleEstimate {
        VehicleEstimate {
            time_usec,
            position: self.p,
            velocity: self.v,
            attitude: self.q,
            body_rates: self.w,
        }
    }

    /// Advances `dt` seconds with normalized motor commands `controls`
    /// (× thrust_max; NaN: the motor at its minimum), as a vehicle applies
    /// the daemon's setpoints.
    pub fn step(&mut self, controls: &[f32], dt: f64) {
        let (lo, hi) = (self.problem.thrust_min(), self.problem.thrust_max());
        for i in 0..self.thrust.len() {
            let c = controls[i];
            self.target[i] = if c.is_finite() {
                (c.clamp(0.0, 1.0) as f64) * hi[i]
            } else {
                lo[i]
            };
        }
        // The thrust over the step, exact for the held target: at its
        // start, halfway and at its end (the RK4 stages', as the plant's).
        let start = self.problem.achieved(&self.thrust);
        self.model.lag(&mut self.thrust, &self.target, 0.5 * dt);
        let mid = self.problem.achieved(&self.thrust);
        self.model.lag(&mut self.thrust, &self.target, 0.5 * dt);
        let end = self.problem.achieved(&self.thrust);
        let x = BodyState {
            p: self.p,
            v: self.v,
            q: *self.q.quaternion(),
            w: self.w,
        };
        let d = |x: &BodyState, wrench: &crate::wrench::Wrench| {
            let q = UnitQuaternion::new_normalize(x.q);
            let (a, w_dot) = self.model.accelerations(&q, &x.w, wrench);
            BodyState {
                p: x.v,
                v: a,
                q: x.q * Quaternion::from_parts(0.0, x.w) * 0.5,
                w: w_dot,
            }
        };
        let k1 = d(&x, &start);
        let k2 = d(&x.plus(&k1, 0.5 * dt), &mid);
        let k3 = d(&x.plus(&k2, 0.5 * dt), &mid);
        let k4 = d(&x.plus(&k3, dt), &end);
        let sum = k1.plus(&k2, 2.0).plus(&k3, 2.0).plus(&k4, 1.0);
        let next = x.plus(&sum, dt / 6.0);
        self.p = next.p;
        self.v = next.v;
        self.q = UnitQuaternion::new_normalize(next.q);
        self.w = next.w;
    }
}

/// A [`ProbeBody`]'s state as RK4 carries it between stages (the
/// quaternion unnormalized until the step ends).
#[derive(Clone, Copy)]
struct BodyState {
    p: Vector3<f64>,
    v: Vector3<f64>,
    q: Quaternion<f64>,
    w: Vector3<f64>,
}

impl BodyState {
    /// `self + h·d`, entry by entry.
    fn plus(&self, d: &BodyState, h: f64) -> BodyState {
        BodyState {
            p: self.p + d.p * h,
            v: self.v + d.v * h,
            q: self.q + d.q * h,
            w: self.w + d.w * h,
        }
    }
}

/// Flies the [`PROBE_FLIGHTS`] probes with `step` (its integral action and
/// feed-forward as set; the step is reset before each and after the last).
/// `None` when the airframe cannot hover (validation refuses it earlier).
pub fn probe_flights(airframe: &Airframe, step: &mut ControlStep) -> Option<Vec<ProbeFlight>> {
    let hover = Flyability::of(airframe).ok()?.hover_thrust;
    let dt = 1.0 / PROBE_RATE_HZ;
    let ticks = (PROBE_FLIGHT_S * PROBE_RATE_HZ).round() as usize;
    let mut out = Vec::with_capacity(PROBE_FLIGHTS);
    for k in 0..PROBE_FLIGHTS {
        let heading = (k as f64 * 45.0).to_radians();
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading);
        let sign = |b: bool| if b { 1.0 } else { -1.0 };
        let start = turn * Vector3::new(0.3, 0.2 * sign(k % 2 == 0), 0.2 * sign(k % 4 < 2));
        let tilt_axis = turn * Vector3::new(sign(k % 3 == 0), 1.0, 0.0).normalize();
        let start_state = VehicleEstimate {
            time_usec: 1_000_000,
            position: start,
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::from_scaled_axis(tilt_axis * 10f64.to_radians()) * turn,
            body_rates: Vector3::zeros(),
        };
        let mut body = ProbeBody::new(airframe, &start_state, hover.as_slice())?;
        let reference = Reference::hold(Vector3::zeros()).with_yaw(heading);
        step.reset();
        let mut flight = ProbeFlight {
            heading_deg: heading.to_degrees(),
            start: start.into(),
            final_error_m: f64::INFINITY,
            final_speed: f64::INFINITY,
            max_error_m: start.norm(),
            fault: None,
        };
        for tick in 0..ticks {
            let state = body.estimate(1_000_000 + (tick as f64 * dt * 1e6).round() as u64);
            let command = match step.step(&state, &reference, Duration::ZERO) {
                Ok(c) => c,
                Err(e) => {
                    flight.fault = Some(e.to_string());
                    break;
                }
            };
            body.step(command.active_controls(), dt);
            let e = body.p.norm();
            flight.max_error_m =
                flight
                    .max_error_m
                    .max(if e.is_finite() { e } else { f64::INFINITY });
            if !(e.is_finite() && e < 100.0) {
                break;
            }
        }
        if flight.fault.is_none() && flight.max_error_m.is_finite() {
            flight.final_error_m = body.p.norm();
            flight.final_speed = body.v.norm();
        }
        out.push(flight);
    }
    step.reset();
    Some(out)
}
