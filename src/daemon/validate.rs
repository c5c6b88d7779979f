//! Full validation of a model bundle before it flies (at start-up, on a
//! model swap, and as `wrenchpilot check --models`): everything
//! [`Bundle::load`] checks (files, checksums, airframe, shapes), then
//! - the whole control step on seeded probe states (±2 m, ±1 m/s, tilts up
//!   to 60°, ±1 rad/s): every command finite and within [0, 1];
//! - the allocation net against the QP expert on seeded probe wrenches of
//!   the box that the QP meets exactly: at most [`MAX_OVER_BOUND`] of them
//!   may miss by more than the bundle's guard residual bound (the guard
//!   would otherwise fall back constantly);
//! - closed-loop probe flights ([`super::probe_flight`]): from eight
//!   offsets and headings near the set-point the bundle must settle;
//! - and, reported but not judged: the noise-free command at rest on the
//!   set-point (its collective against the hover thrust) and the heading
//!   the net settles at ([`RestingCommand`]).

use std::path::{Path, PathBuf};
use std::time::Duration;

use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;

use crate::Airframe;
use crate::allocation::{AllocationError, AllocationProblem, Allocator, QpExpert};
use crate::link::VehicleEstimate;
use crate::policy::{Bundle, BundleError};

use super::config::DaemonConfig;
use super::probe_flight::{ProbeFlight, probe_flights};
use super::reference::Reference;
use super::step::{ControlStep, StepBuildError};
use super::vertical::VerticalLaw;

/// Probe states run through the control step.
pub const PROBE_STATES: usize = 256;
/// Probe wrenches drawn from the box (the admissible ones are used).
pub const PROBE_WRENCHES: usize = 1000;
/// Largest fraction of admissible probes allowed over the residual bound.
pub const MAX_OVER_BOUND: f64 = 0.05;

/// What the validation measured.
#[derive(Clone, Debug, Serialize)]
pub struct BundleCheck {
    /// The bundle directory.
    pub dir: PathBuf,
    /// Its airframe.
    pub airframe: String,
    /// `unconstrained` or `constrained`.
    pub allocation_kind: String,
    /// Probe states flown through the step, all finite.
    pub probe_states: usize,
    /// Admissible probe wrenches compared with the QP.
    pub probe_wrenches: usize,
    /// Largest `‖F u_net − w‖` on them (N and N·m).
    pub residual_max: f64,
    /// The bundle's guard bound.
    pub residual_bound: f64,
    /// Fraction of them over the bound.
    pub over_bound: f64,
    /// Largest |u_net − u_qp| / (u_max − u_min) over the rotors.
    pub thrust_gap_max: f64,
    /// The closed-loop probe flights (the nets alone).
    pub probe_flights: Vec<ProbeFlight>,
    /// The same flights with the height decoupling on.
    pub decoupled_probe_flights: Vec<ProbeFlight>,
    /// The command at rest on the set-point.
    pub resting: RestingCommand,
    /// The net's vertical law, which the height decoupling flies (`None`:
    /// none identified, the net's own collective is flown).
    pub vertical_law: Option<VerticalLaw>,
    /// Whether the tracking preview was identified from the closed loop
    /// (else the feed-forward leads each axis by its tilt lag).
    pub tracking_preview: bool,
    /// The gain of the preview the daemon flies (identified or lead) at
    /// [`PREVIEW_REPORT_HZ`]: the largest acceleration asked per unit of
    /// the trajectory's at each frequency (1: as it is).
    pub tracking_preview_gain: [f64; 3],
}

/// Frequencies at which `check` reports the tracking preview's gain, Hz.
pub const PREVIEW_REPORT_HZ: [f64; 3] = [0.25, 0.5, 1.0];

/// What the bundle commands resting level on its set-point (zero velocity
/// and rates, told to hold the heading it has, no integral action, no
/// sensor noise): a feed-forward net with a bias shows it here, and the
/// vehicle then settles off the set-point until the integral action has
/// absorbed it.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct RestingCommand {
    /// Commanded collective (sum of thrusts), N.
    pub collective_n: f64,
    /// The hover thrust (sum), N.
    pub hover_n: f64,
    /// `collective_n / hover_n`.
    pub collective_ratio: f64,
    /// Commanded body force `[F_x, F_y, F_z]` (FLU body axes), N.
    pub force_n: [f64; 3],
    /// Commanded body torque `[τ_x, τ_y, τ_z]`, N·m.
    pub torque_nm: [f64; 3],
    /// The heading relative to its reference at which the net, at rest on
    /// its set-point, commands no yaw torque (where it settles), degrees.
    pub heading_offset_deg: f64,
}

impl RestingCommand {
    /// Not measured (a bundle refused before its step was built).
    pub const UNMEASURED: RestingCommand = RestingCommand {
        collective_n: f64::NAN,
        hover_n: f64::NAN,
        collective_ratio: f64::NAN,
        force_n: [f64::NAN; 3],
        torque_nm: [f64::NAN; 3],
        heading_offset_deg: f64::NAN,
    };
}

/// Why a bundle must not fly.
#[derive(Debug, thiserror::Error)]
pub enum ValidationError {
    /// Files, checksums, airframe or shapes.
    #[error(transparent)]
    Bundle(#[from] BundleError),
    /// The step could not be built.
    #[error(transparent)]
    Step(#[from] StepBuildError),
    /// The QP reference failed.
    #[error("QP reference: {0}")]
    Qp(#[from] AllocationError),
    /// The step failed or gave a non-finite command on a probe state.
    #[error("{}: probe state {probe} (p = {position:?}): {message}", dir.display())]
    Probe {
        /// The bundle.
        dir: PathBuf,
        /// Which probe.
        probe: usize,
        /// Its position, m.
        position: [f64; 3],
        /// What went wrong.
        message: String,
    },
    /// A closed-loop probe flight did not settle.
    #[error(
        "{}: probe flight at heading {:.0}° from {:?} m does not hold hover: ends {:.3} m off at {:.2} m/s, at most {:.2} m off on the way{} (bounds: {} m, {} m/s, {} m)",
        dir.display(), flight.heading_deg, flight.start, flight.final_error_m, flight.final_speed,
        flight.max_error_m, flight.fault.as_ref().map_or(String::new(), |f| format!(", stopped by: {f}")),
        super::probe_flight::PROBE_SETTLED_M, super::probe_flight::PROBE_SETTLED_SPEED,
        super::probe_flight::PROBE_MAX_EXCURSION_M
    )]
    ProbeFlight {
        /// The bundle.
        dir: PathBuf,
        /// The flight that failed.
        flight: Box<ProbeFlight>,
    },
    /// The allocation net misses too many admissible wrenches.
    #[error(
        "{}: allocation net misses {:.1}% of {} admissible probe wrenches by more than the guard bound {:.3e} (worst {:.3e}; at most {:.0}% allowed)",
        check.dir.display(), 100.0 * check.over_bound, check.probe_wrenches, check.residual_bound,
        check.residual_max, 100.0 * MAX_OVER_BOUND
    )]
    Residual {
        /// The measurements.
        check: Box<BundleCheck>,
    },
}

/// splitmix64: seeded probes without a dependency.
struct Probes(u64);

impl Probes {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [−a, a].
    fn sym(&mut self, a: f64) -> f64 {
        a * (2.0 * self.next() - 1.0)
    }
}

/// [`validate_bundle`], then what the daemon with `config` learns on the
/// step before flying it: the [`PeriodicCorrection`] of a periodic
/// trajectory (when `config` wants it,
/// [`DaemonConfig::wants_periodic_correction`]). Every path that flies a
/// bundle (start, swap, `fly`, the supervisor's replay) builds its step
/// with this, so a replay learns exactly what the flight did.
///
/// [`PeriodicCorrection`]: super::PeriodicCorrection
pub fn validate_bundle_for(
    airframe: &Airframe,
    dir: &Path,
    config: &DaemonConfig,
) -> Result<(ControlStep, BundleCheck), ValidationError> {
    let (mut step, check) = validate_bundle(airframe, dir)?;
    if config.wants_periodic_correction() {
        let began = std::time::Instant::now();
        let learnt = step.learn_periodic_correction(
            airframe,
            config.trajectory,
            config.trajectory_ramp_s,
            config.rate_hz,
        );
        tracing::info!(
            bundle = %dir.display(),
            trajectory = %config.trajectory,
            learnt,
            learn_s = began.elapsed().as_secs_f64(),
            "periodic correction"
        );
    }
    Ok((step, check))
}

/// Loads and validates the bundle in `dir` for `airframe`; returns the
/// step ready to fly and the measurements.
pub fn validate_bundle(
    airframe: &Airframe,
    dir: &Path,
) -> Result<(ControlStep, BundleCheck), ValidationError> {
    let mut bundle = Bundle::load(dir, airframe)?;
    let problem = AllocationProblem::from_airframe(airframe);
    let mut qp = QpExpert::bounded(problem.clone())?;
    let n = problem.rotor_count();
    let (mut u_net, mut u_qp) = (vec![0.0; n], vec![0.0; n]);
    let bound = bundle.meta.guard_residual_bound;
    let mut rng = Probes(0x0005_EED0_FB0B);
    let (mut used, mut over, mut worst, mut gap) = (0usize, 0usize, 0.0f64, 0.0f64);
    for _ in 0..PROBE_WRENCHES {
        let c: [f64; 6] = std::array::from_fn(|_| rng.sym(1.0));
        let w = bundle.meta.wrench_box.to_wrench(&c);
        qp.allocate_into(&w, &mut u_qp)?;
        if !problem.meets(&u_qp, &w) {
            continue;
        }
        used += 1;
        let ok = bundle.allocation.allocate_into(&w, &mut u_net).is_ok();
        let r = if ok && u_net.iter().all(|u| u.is_finite()) {
            problem.residual(&u_net, &w)
        } else {
            f64::INFINITY
        };
        worst = worst.max(r);
        if r > bound {
            over += 1;
        }
        for i in 0..n {
            gap = gap.max((u_net[i] - u_qp[i]).abs() / problem.thrust_range(i));
        }
    }
    let mut check = BundleCheck {
        dir: dir.to_path_buf(),
        airframe: airframe.name.clone(),
        allocation_kind: bundle.meta.allocation_kind.name().into(),
        probe_states: PROBE_STATES,
        probe_wrenches: used,
        residual_max: worst,
        residual_bound: bound,
        over_bound: if used == 0 {
            1.0
        } else {
            over as f64 / used as f64
        },
        thrust_gap_max: gap,
        probe_flights: Vec::new(),
        decoupled_probe_flights: Vec::new(),
        resting: RestingCommand::UNMEASURED,
        vertical_law: None,
        tracking_preview: false,
        tracking_preview_gain: [1.0; 3],
    };
    if check.over_bound > MAX_OVER_BOUND {
        return Err(ValidationError::Residual {
            check: Box::new(check),
        });
    }
    let mut step = ControlStep::new(airframe, bundle)?;
    for probe in 0..PROBE_STATES {
        let position = Vector3::new(rng.sym(2.0), rng.sym(2.0), rng.sym(2.0));
        let tilt = Vector3::new(rng.sym(1.0), rng.sym(1.0), 0.0);
        let angle = rng.sym(60f64.to_radians());
        let axis = if tilt.norm() > 1e-9 {
            tilt.normalize()
        } else {
            Vector3::x()
        };
        let yaw = UnitQuaternion::from_euler_angles(0.0, 0.0, rng.sym(std::f64::consts::PI));
        let state = VehicleEstimate {
            time_usec: probe as u64,
            position,
            velocity: Vector3::new(rng.sym(1.0), rng.sym(1.0), rng.sym(1.0)),
            attitude: yaw * UnitQuaternion::from_scaled_axis(axis * angle),
            body_rates: Vector3::new(rng.sym(1.0), rng.sym(1.0), rng.sym(1.0)),
        };
        let fail = |message: String| ValidationError::Probe {
            dir: dir.to_path_buf(),
            probe,
            position: position.into(),
            message,
        };
        let c = step
            .step(&state, &Reference::hold(Vector3::zeros()), Duration::ZERO)
            .map_err(|e| fail(e.to_string()))?;
        if let Some(i) = c
            .active_controls()
            .iter()
            .position(|u| !(u.is_finite() && (0.0..=1.0).contains(u)))
        {
            return Err(fail(format!("motor {} command {}", i + 1, c.controls[i])));
        }
    }
    check.resting =
        resting_command(airframe, &mut step).map_err(|message| ValidationError::Probe {
            dir: dir.to_path_buf(),
            probe: PROBE_STATES,
            position: [0.0; 3],
            message,
        })?;
    check.vertical_law = step.vertical_law().copied();
    let flights = probe_flights(airframe, &mut step).unwrap_or_default();
    if let Some(bad) = flights.iter().find(|f| !f.passed()) {
        return Err(ValidationError::ProbeFlight {
            dir: dir.to_path_buf(),
            flight: Box::new(bad.clone()),
        });
    }
    check.probe_flights = flights;
    // The same flights with the height decoupling, as the daemon flies by
    // default: a law identified wrong must not reach the motors either.
    step.set_height_decoupling(true);
    let decoupled = probe_flights(airframe, &mut step).unwrap_or_default();
    step.set_height_decoupling(false);
    step.reset();
    if let Some(bad) = decoupled.iter().find(|f| !f.passed()) {
        return Err(ValidationError::ProbeFlight {
            dir: dir.to_path_buf(),
            flight: Box::new(bad.clone()),
        });
    }
    check.decoupled_probe_flights = decoupled;
    // What the feed-forward asks on a trajectory, from the closed loop's
    // response on the same model (the per-axis lead if that fails).
    check.tracking_preview = step.identify_tracking_preview(airframe);
    check.tracking_preview_gain =
        PREVIEW_REPORT_HZ.map(|hz| step.tracking_preview().gain_at_hz(hz));
    step.guard_mut().reset_counts();
    Ok((step, check))
}

/// The step's command resting level on the set-point at heading 0 (the
/// `heading` observation makes it the same at every heading); the step is
/// reset before and after.
pub fn resting_command(
    airframe: &Airframe,
    step: &mut ControlStep,
) -> Result<RestingCommand, String> {
    let hover_n: f64 = crate::allocation::Flyability::of(airframe)
        .map_err(|e| format!("hover thrust: {e}"))?
        .hover_thrust
        .iter()
        .sum();
    let p = Vector3::zeros();
    let state = VehicleEstimate {
        time_usec: 0,
        position: p,
        velocity: Vector3::zeros(),
        attitude: UnitQuaternion::identity(),
        body_rates: Vector3::zeros(),
    };
    step.reset();
    let c = step
        .step(&state, &Reference::hold(p).with_yaw(0.0), Duration::ZERO)
        .map_err(|e| format!("at rest on the set-point: {e}"))?;
    step.reset();
    let collective_n: f64 = c.thrusts[..c.motors].iter().sum();
    let w = crate::allocation::AllocationProblem::from_airframe(airframe)
        .achieved(&c.thrusts[..c.motors]);
    Ok(RestingCommand {
        collective_n,
        hover_n,
        collective_ratio: collective_n / hover_n,
        force_n: w.force().into(),
        torque_nm: w.torque().into(),
        heading_offset_deg: step.feedforward().heading_offset().to_degrees(),
    })
}
