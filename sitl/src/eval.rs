//! Flying a model bundle in the plant, without MAVLink (`wrenchpilot-sitl
//! eval`): episodes from random initial states at random headings over the
//! full circle ([`fly_episodes`]), each `duration` seconds long. A bundle flies through the daemon's own
//! [`ControlStep`] (observation, controller, box, allocation net, guard),
//! so evaluation measures what flies; the training's in-memory policies and
//! the geometric baseline fly through the same episode loop
//! ([`fly_episodes`]).
//!
//! Per episode: the position error `e(t) = ‖p(t)‖` to the set-point at the
//! origin. Success: the vehicle is within
//! [`SUCCESS_RADIUS`] from 5 s to the end and never crashed ([`CrashRule`]).
//! Settling time: the first time after which `e` stays within the radius
//! (successful episodes only). A controller that carries the daemon's guard
//! also carries its failsafe rule ([`FallbackWindow`]): an episode in which
//! the guard replaced the net on more than `max_fallback_fraction` of a
//! second's ticks ends there as a failsafe, no success, as the daemon would
//! have handed the vehicle back. Episode `k`'s initial state and plant noise
//! are seeded from `seed` and `k` alone: the same seed flies the same
//! episodes whatever flies them.

use std::time::Duration;

use nalgebra::{UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use wrenchpilot::Airframe;
use wrenchpilot::allocation::AllocationProblem;
use wrenchpilot::allocation::WrenchBox;
use wrenchpilot::allocation::{Allocator, Flyability};
use wrenchpilot::daemon::{
    ControlStep, DaemonConfig, FallbackWindow, Guard, GuardDecision, IntegralAction,
    MAX_INTEGRAL_DT_S, Reference,
};
use wrenchpilot::link::VehicleEstimate;
use wrenchpilot::policy::{Bundle, NetAllocator, OBSERVATION_WIDTH, ObservationFrame};

use crate::env::{
    CrashKind, CrashRule, GeometricController, GeometricGains, InitDistribution, SUCCESS_RADIUS,
};
use crate::plant::{Fidelity, Plant, PlantConfig, VehicleState};

/// Time from which an episode must stay within the success radius, s.
pub const SUCCESS_AFTER_S: f64 = 5.0;

/// The episodes' control period, s (100 Hz, the training's).
pub const EPISODE_DT_S: f64 = 0.01;

/// What `eval` reports.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Episodes flown.
    pub episodes: usize,
    /// Fraction of successful episodes.
    pub success_rate: f64,
    /// Mean final position error of the episodes that did not crash (or
    /// end in a failsafe), m.
    pub final_error_mean: f64,
    /// 95th percentile of the final position error, m (a crash or a
    /// failsafe counts as infinite; JSON null then).
    pub final_error_p95: f64,
    /// Mean settling time of the successful episodes, s (NaN if none).
    pub settling_time_mean: f64,
    /// Mean final position error vector (x, y, z; m, ENU) of the episodes
    /// that did not crash: a steady offset shows here.
    pub final_offset_mean: [f64; 3],
    /// Episodes that crashed.
    pub crashes: usize,
    /// Episodes the daemon would have handed back because the guard
    /// replaced the net too often ([`FallbackWindow`]; 0 for a controller
    /// without the guard).
    pub failsafes: usize,
    /// Ticks on which the guard replaced the net, as a fraction of the
    /// ticks flown (0 without the guard).
    pub guard_fallback_fraction: f64,
    /// Plant fidelity.
    pub fidelity: String,
    /// Episode length, s.
    pub duration_s: f64,
    /// Each episode: where it started and how it ended (not in `--json`;
    /// `eval --csv FILE` writes it, [`write_outcomes_csv`]).
    #[serde(skip)]
    pub outcomes: Vec<EpisodeOutcome>,
}

/// How one episode started and ended.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeOutcome {
    /// Its index (its plant is seeded with `seed + episode`).
    pub episode: usize,
    /// The absolute heading it was turned to, degrees ENU.
    pub heading_deg: f64,
    /// Initial distance to the set-point, m.
    pub start_distance_m: f64,
    /// Initial tilt (angle of the body z axis from vertical), degrees.
    pub start_tilt_deg: f64,
    /// Initial heading error to the set-point's heading, degrees.
    pub start_heading_error_deg: f64,
    /// Initial speed, m/s.
    pub start_speed_m_s: f64,
    /// Initial body rate, rad/s.
    pub start_body_rate_rad_s: f64,
    /// The crash limit it broke, if it crashed.
    pub crash: Option<CrashKind>,
    /// When it broke it, s (NaN if it did not crash).
    pub crash_time_s: f64,
    /// Final position error, m (infinite after a crash).
    pub final_error_m: f64,
    /// When it last left the success radius, s (its settling time).
    pub last_outside_s: f64,
    /// When the guard's failsafe rule ended it, s (NaN if it did not).
    pub failsafe_time_s: f64,
    /// Within the success radius from 5 s to the end and no crash.
    pub success: bool,
}

/// The columns [`write_outcomes_csv`] writes, in order.
pub const OUTCOME_COLUMNS: &str = "episode,heading_deg,start_distance_m,start_tilt_deg,start_heading_error_deg,start_speed_m_s,start_body_rate_rad_s,success,crash,crash_time_s,final_error_m,last_outside_s,failsafe_time_s";

/// Writes one CSV row per episode ([`OUTCOME_COLUMNS`]; `crash` is empty
/// or a [`CrashKind::name`]).
pub fn write_outcomes_csv(
    out: &mut impl std::io::Write,
    outcomes: &[EpisodeOutcome],
) -> std::io::Result<()> {
    writeln!(out, "{OUTCOME_COLUMNS}")?;
    for o in outcomes {
        writeln!(
            out,
            "{},{:.2},{:.4},{:.2},{:.2},{:.4},{:.4},{},{},{:.2},{:.4},{:.2},{:.2}",
            o.episode,
            o.heading_deg,
            o.start_distance_m,
            o.start_tilt_deg,
            o.start_heading_error_deg,
            o.start_speed_m_s,
            o.start_body_rate_rad_s,
            o.success,
            o.crash.map_or("", CrashKind::name),
            o.crash_time_s,
            o.final_error_m,
            o.last_outside_s,
            o.failsafe_time_s
        )?;
    }
    Ok(())
}

/// What flies an episode: the measured state → per-rotor thrusts, N.
pub trait EpisodeController {
    /// A new episode begins, the set-point's heading `yaw_ref` (rad, ENU):
    /// clear any state carried between ticks.
    fn reset(&mut self, yaw_ref: f64);
    /// One control period: `seen` (the measured state) at time `t` (s since
    /// the episode began) → `thrusts` (N; the plant clamps to the bounds).
    fn thrusts(&mut self, seen: &VehicleState, t: f64, thrusts: &mut [f64]) -> Result<(), String>;
    /// What the guard did on the last tick (`None`: no guard flies these
    /// thrusts).
    fn guard_decision(&self) -> Option<GuardDecision> {
        None
    }
    /// The daemon's failsafe rule over the guard's decisions, for each
    /// episode (started with an empty window; `None`: not applied).
    fn guard_failsafe(&self) -> Option<FallbackWindow> {
        None
    }
}

/// The failsafe rule of the daemon `config` at the episodes' rate.
pub fn guard_failsafe_of(config: &DaemonConfig) -> FallbackWindow {
    FallbackWindow::new(1.0 / EPISODE_DT_S, config.max_fallback_fraction)
}

/// The daemon's control step as an episode controller (set-point at the
/// origin, heading east), with the daemon's guard failsafe rule.
pub struct StepController {
    step: ControlStep,
    yaw_ref: f64,
    failsafe: FallbackWindow,
    decision: Option<GuardDecision>,
}

impl StepController {
    /// Wraps a built step, with the failsafe rule of `failsafe`.
    pub fn new(step: ControlStep, failsafe: FallbackWindow) -> Self {
        StepController {
            step,
            yaw_ref: 0.0,
            failsafe,
            decision: None,
        }
    }
}

impl EpisodeController for StepController {
    fn reset(&mut self, yaw_ref: f64) {
        self.step.reset();
        self.yaw_ref = yaw_ref;
        self.decision = None;
    }

    fn thrusts(&mut self, seen: &VehicleState, t: f64, thrusts: &mut [f64]) -> Result<(), String> {
        let estimate = VehicleEstimate {
            time_usec: (t * 1e6).round() as u64,
            position: seen.position,
            velocity: seen.velocity,
            attitude: seen.attitude,
            body_rates: seen.body_rates,
        };
        let reference = Reference::hold(Vector3::zeros()).with_yaw(self.yaw_ref);
        let c = self
            .step
            .step(&estimate, &reference, Duration::from_secs_f64(t))
            .map_err(|e| e.to_string())?;
        thrusts.copy_from_slice(&c.thrusts[..thrusts.len()]);
        self.decision = Some(c.decision);
        Ok(())
    }

    fn guard_decision(&self) -> Option<GuardDecision> {
        self.decision
    }

    fn guard_failsafe(&self) -> Option<FallbackWindow> {
        Some(self.failsafe)
    }
}

/// A policy for [`PolicyController`]: observation → box command.
pub type Policy<'a> = dyn FnMut(&[f32; OBSERVATION_WIDTH]) -> Result<[f64; 6], String> + 'a;

/// A policy flown through a box and an allocation net, without the guard
/// (the training's view of the vehicle), optionally with the daemon's
/// integral action ([`IntegralAction::advance`], the same rule) and with
/// the daemon's guard and its failsafe rule ([`Self::with_guard`]: the
/// thrusts then are what the daemon flies).
pub struct PolicyController<'a, 'p> {
    /// Frame of the policy's observation.
    pub frame: ObservationFrame,
    /// The box its commands are coordinates of.
    pub wrench_box: &'a WrenchBox,
    /// The allocation net.
    pub allocation: &'a mut NetAllocator,
    /// The policy.
    pub policy: &'a mut Policy<'p>,
    /// The integral action on the position error ([`IntegralAction::OFF`]:
    /// the net alone).
    pub integral: IntegralAction,
    /// The episode's set-point heading, rad ENU (set by `reset`).
    yaw_ref: f64,
    /// The integral action's set-point offset, m ENU, and the time of the
    /// last tick, s (cleared by `reset`).
    offset: Vector3<f64>,
    last_t: Option<f64>,
    /// The guard, its failsafe rule and its last decision.
    guard: Option<(Guard, FallbackWindow)>,
    decision: Option<GuardDecision>,
}

impl<'a, 'p> PolicyController<'a, 'p> {
    /// `policy` flown in `frame` through `wrench_box` and `allocation`,
    /// with `integral`.
    pub fn new(
        frame: ObservationFrame,
        wrench_box: &'a WrenchBox,
        allocation: &'a mut NetAllocator,
        policy: &'a mut Policy<'p>,
        integral: IntegralAction,
    ) -> Self {
        PolicyController {
            frame,
            wrench_box,
            allocation,
            policy,
            integral,
            yaw_ref: 0.0,
            offset: Vector3::zeros(),
            last_t: None,
            guard: None,
            decision: None,
        }
    }

    /// The same flown through the daemon's guard for `problem` with the
    /// bundle's `residual_bound` (N and N·m), and its `failsafe` rule.
    pub fn with_guard(
        mut self,
        problem: AllocationProblem,
        residual_bound: f64,
        failsafe: FallbackWindow,
    ) -> Result<Self, String> {
        let guard = Guard::new(problem, residual_bound).map_err(|e| e.to_string())?;
        self.guard = Some((guard, failsafe));
        Ok(self)
    }
}

impl EpisodeController for PolicyController<'_, '_> {
    fn reset(&mut self, yaw_ref: f64) {
        self.yaw_ref = yaw_ref;
        self.offset = Vector3::zeros();
        self.last_t = None;
        self.decision = None;
    }

    fn thrusts(&mut self, seen: &VehicleState, t: f64, thrusts: &mut [f64]) -> Result<(), String> {
        let dt = self
            .last_t
            .map_or(0.0, |t0| (t - t0).clamp(0.0, MAX_INTEGRAL_DT_S));
        self.last_t = Some(t);
        // The set-point is the origin: the error is the position.
        self.integral.advance(&mut self.offset, &seen.position, dt);
        let o = self.frame.observe(
            &seen.position,
            &seen.velocity,
            &seen.attitude,
            &seen.body_rates,
            &self.offset,
            &Vector3::zeros(),
            self.yaw_ref,
        );
        let c = (self.policy)(&o)?.map(|x| x.clamp(-1.0, 1.0));
        let w = self.wrench_box.to_wrench(&c);
        let net = self.allocation.allocate_into(&w, thrusts);
        match &mut self.guard {
            None => net.map_err(|e| e.to_string()),
            Some((guard, _)) => {
                self.decision = Some(guard.check(&w, thrusts, net.is_ok()));
                Ok(())
            }
        }
    }

    fn guard_decision(&self) -> Option<GuardDecision> {
        self.decision
    }

    fn guard_failsafe(&self) -> Option<FallbackWindow> {
        self.guard.as_ref().map(|&(_, w)| w)
    }
}

/// Flies the bundle through the daemon's control step with the control-step
/// settings of `config` (guard included, with `config`'s failsafe rule;
/// never the feed-forward: the set-point does not move) for `episodes`
/// episodes of `duration_s` (≥ 5 s) seconds.
pub fn evaluate(
    airframe: &Airframe,
    bundle: Bundle,
    config: &DaemonConfig,
    fidelity: Fidelity,
    episodes: usize,
    duration_s: f64,
    seed: u64,
) -> Result<EvalReport, String> {
    let mut step = ControlStep::new(airframe, bundle).map_err(|e| e.to_string())?;
    step.configure(&wrenchpilot::daemon::StepSettings {
        feedforward: false,
        ..config.step_settings()
    });
    let mut controller = StepController::new(step, guard_failsafe_of(config));
    fly_episodes(
        airframe,
        &mut controller,
        fidelity,
        episodes,
        duration_s,
        seed,
    )
}

/// The same episodes flown by the geometric baseline
/// ([`GeometricController`], on the measured state, holding each episode's
/// set-point heading) through the bundle's allocation net: what the
/// learned controller is compared with.
pub fn evaluate_baseline(
    airframe: &Airframe,
    bundle: &mut Bundle,
    fidelity: Fidelity,
    episodes: usize,
    duration_s: f64,
    seed: u64,
) -> Result<EvalReport, String> {
    let b = bundle.meta.wrench_box.clone();
    let mut controller = BaselineController {
        ctrl: GeometricController::new(airframe, b.clone(), GeometricGains::default()),
        wrench_box: &b,
        allocation: &mut bundle.allocation,
    };
    fly_episodes(
        airframe,
        &mut controller,
        fidelity,
        episodes,
        duration_s,
        seed,
    )
}

/// The geometric baseline as an episode controller.
struct BaselineController<'a> {
    ctrl: GeometricController,
    wrench_box: &'a WrenchBox,
    allocation: &'a mut NetAllocator,
}

impl EpisodeController for BaselineController<'_> {
    fn reset(&mut self, yaw_ref: f64) {
        self.ctrl = self.ctrl.clone().with_yaw(yaw_ref);
    }

    fn thrusts(&mut self, seen: &VehicleState, _t: f64, thrusts: &mut [f64]) -> Result<(), String> {
        let c = self.ctrl.command(seen, &Vector3::zeros());
        let w = self.wrench_box.to_wrench(&c);
        self.allocation
            .allocate_into(&w, thrusts)
            .map_err(|e| e.to_string())
    }
}

/// Flies `controller` for `episodes` episodes of `duration_s` (≥ 5 s)
/// seconds, episode `k`'s plant seeded with `seed + k`: what [`evaluate`]
/// and [`evaluate_baseline`] report, for any controller (the training
/// validates its iterates with it).
///
/// Each initial state is a draw of the training's distribution for a
/// `heading` observation (±2 m, ±60° roll, pitch and heading error, ±1 m/s,
/// ±1 rad/s around a set-point heading east), then turned as a whole about
/// the vertical by a heading drawn over the full circle, and the set-point
/// heading with it: every episode starts at a random absolute heading. (A
/// `world` controller does not see the set-point's heading: for it the
/// absolute heading is random over the full circle.)
pub fn fly_episodes(
    airframe: &Airframe,
    controller: &mut dyn EpisodeController,
    fidelity: Fidelity,
    episodes: usize,
    duration_s: f64,
    seed: u64,
) -> Result<EvalReport, String> {
    let dt = EPISODE_DT_S;
    let steps = (duration_s / dt).round() as usize;
    let after = (SUCCESS_AFTER_S / dt).round() as usize;
    let init = InitDistribution::default();
    let crash = CrashRule::default();
    let hover = Flyability::of(airframe)
        .map_err(|e| e.to_string())?
        .hover_thrust;
    let mut rng = StdRng::seed_from_u64(seed);
    let n = airframe.rotor_count();
    let mut u = vec![0.0; n];
    let (mut finals, mut settle, mut successes, mut crashes) = (Vec::new(), Vec::new(), 0, 0);
    let (mut failsafes, mut fallback_ticks, mut ticks) = (0, 0u64, 0u64);
    let mut offset = Vector3::zeros();
    let mut outcomes = Vec::with_capacity(episodes);
    for ep in 0..episodes {
        let config = PlantConfig::new(fidelity, dt).with_seed(seed.wrapping_add(ep as u64));
        let mut plant = Plant::new(airframe, config).map_err(|e| e.to_string())?;
        let mut start = init.sample(&mut rng);
        // Relative to the set-point's heading (east) before the turn.
        let start_heading_error = start.attitude.euler_angles().2;
        let heading: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading);
        start.position = turn * start.position;
        start.velocity = turn * start.velocity;
        start.attitude = turn * start.attitude;
        plant
            .reset_with_thrusts(start, &hover)
            .map_err(|e| e.to_string())?;
        controller.reset(heading);
        let mut failsafe = controller.guard_failsafe().map(|mut w| {
            w.reset();
            w
        });
        let mut outcome = EpisodeOutcome {
            episode: ep,
            heading_deg: heading.to_degrees(),
            start_distance_m: start.position.norm(),
            start_tilt_deg: (start.attitude * Vector3::z())
                .z
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees(),
            start_heading_error_deg: start_heading_error.to_degrees(),
            start_speed_m_s: start.velocity.norm(),
            start_body_rate_rad_s: start.body_rates.norm(),
            crash: None,
            crash_time_s: f64::NAN,
            final_error_m: f64::INFINITY,
            last_outside_s: 0.0,
            failsafe_time_s: f64::NAN,
            success: false,
        };
        let mut last_outside = 0usize;
        let mut crashed = false;
        let mut handed_back = false;
        let mut err = 0.0;
        let mut last = Vector3::zeros();
        for k in 0..steps {
            let seen = plant.measured_state();
            controller.thrusts(&seen, k as f64 * dt, &mut u)?;
            if let Some(d) = controller.guard_decision() {
                ticks += 1;
                fallback_ticks += u64::from(d.is_unforced_fallback());
                if failsafe.as_mut().and_then(|w| w.tick(d)).is_some() {
                    // The daemon hands back before this tick is sent.
                    handed_back = true;
                    outcome.failsafe_time_s = k as f64 * dt;
                    break;
                }
            }
            plant.step(&u).map_err(|e| e.to_string())?;
            let s = plant.state();
            err = s.position.norm();
            last = s.position;
            if let Some(kind) = crash.violation(&s, &s.position) {
                crashed = true;
                outcome.crash = Some(kind);
                outcome.crash_time_s = (k + 1) as f64 * dt;
                break;
            }
            if err > SUCCESS_RADIUS {
                last_outside = k + 1;
            }
        }
        outcome.last_outside_s = last_outside as f64 * dt;
        if handed_back {
            failsafes += 1;
            finals.push(f64::INFINITY);
            outcomes.push(outcome);
            continue;
        }
        if crashed {
            crashes += 1;
            finals.push(f64::INFINITY);
            outcomes.push(outcome);
            continue;
        }
        finals.push(err);
        outcome.final_error_m = err;
        offset += last;
        if last_outside <= after {
            successes += 1;
            settle.push(last_outside as f64 * dt);
            outcome.success = true;
        }
        outcomes.push(outcome);
    }
    let mut sorted = finals.clone();
    sorted.sort_by(f64::total_cmp);
    let p95 = sorted[((sorted.len() as f64 * 0.95).ceil() as usize).clamp(1, sorted.len()) - 1];
    let finite: Vec<f64> = finals.iter().copied().filter(|x| x.is_finite()).collect();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    Ok(EvalReport {
        episodes,
        success_rate: successes as f64 / episodes.max(1) as f64,
        final_error_mean: mean(&finite),
        final_error_p95: p95,
        settling_time_mean: mean(&settle),
        final_offset_mean: (offset / finite.len().max(1) as f64).into(),
        crashes,
        failsafes,
        guard_fallback_fraction: if ticks == 0 {
            0.0
        } else {
            fallback_ticks as f64 / ticks as f64
        },
        fidelity: fidelity.name().into(),
        duration_s,
        outcomes,
    })
}
