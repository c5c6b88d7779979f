//! Flying a model bundle in the plant, without MAVLink (`wrenchpilot-sitl
//! eval`): episodes from random initial states (the training distribution),
//! each `duration` seconds long, through exactly the runtime path the
//! daemon uses (the bundle's ONNX controller and allocation net).
//!
//! Per episode: the position error `e(t) = ‖p(t)‖` to the set-point at the
//! origin. Success: the vehicle is within [`SUCCESS_RADIUS`] from 5 s to the
//! end and never crashed ([`CrashRule`]). Settling time: the first time
//! after which `e` stays within the radius (successful episodes only).

use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::Serialize;
use wrenchpilot::Airframe;
use wrenchpilot::allocation::WrenchBox;
use wrenchpilot::allocation::{Allocator, Flyability};
use wrenchpilot::policy::{Bundle, NetAllocator, OBSERVATION_WIDTH};

use crate::env::{
    CrashRule, GeometricController, GeometricGains, InitDistribution, SUCCESS_RADIUS,
    observe_set_point,
};
use crate::plant::{Fidelity, Plant, PlantConfig, VehicleState};

/// Time from which an episode must stay within the success radius, s.
pub const SUCCESS_AFTER_S: f64 = 5.0;

/// What `eval` reports.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Episodes flown.
    pub episodes: usize,
    /// Fraction of successful episodes.
    pub success_rate: f64,
    /// Mean final position error of the episodes that did not crash, m.
    pub final_error_mean: f64,
    /// 95th percentile of the final position error, m (a crash counts as
    /// infinite; JSON null then).
    pub final_error_p95: f64,
    /// Mean settling time of the successful episodes, s (NaN if none).
    pub settling_time_mean: f64,
    /// Mean final position error vector (x, y, z; m, ENU) of the episodes
    /// that did not crash: a steady offset shows here.
    pub final_offset_mean: [f64; 3],
    /// Episodes that crashed.
    pub crashes: usize,
    /// Plant fidelity.
    pub fidelity: String,
    /// Episode length, s.
    pub duration_s: f64,
}

/// Flies the bundle's controller and allocation net for `episodes`
/// episodes of `duration_s` (≥ 5 s) seconds.
pub fn evaluate(
    airframe: &Airframe,
    bundle: &mut Bundle,
    fidelity: Fidelity,
    episodes: usize,
    duration_s: f64,
    seed: u64,
) -> Result<EvalReport, String> {
    let Bundle {
        meta,
        controller,
        allocation,
        ..
    } = bundle;
    let mut cmd = [0.0f32; 6];
    let mut policy = |o: &[f32; OBSERVATION_WIDTH], _: &VehicleState| {
        controller.run(o, &mut cmd).map_err(|e| e.to_string())?;
        Ok(std::array::from_fn(|j| cmd[j] as f64))
    };
    evaluate_policy(
        airframe,
        &meta.wrench_box,
        allocation,
        &mut policy,
        fidelity,
        episodes,
        duration_s,
        seed,
    )
}

/// The same episodes flown by the geometric baseline
/// ([`GeometricController`], on the measured state) through the bundle's
/// allocation net: what the learned controller is compared with.
pub fn evaluate_baseline(
    airframe: &Airframe,
    bundle: &mut Bundle,
    fidelity: Fidelity,
    episodes: usize,
    duration_s: f64,
    seed: u64,
) -> Result<EvalReport, String> {
    let b = bundle.meta.wrench_box.clone();
    let ctrl = GeometricController::new(airframe, b.clone(), GeometricGains::default());
    let mut policy = |_: &[f32; OBSERVATION_WIDTH], seen: &VehicleState| {
        Ok(ctrl.command(seen, &Vector3::zeros()))
    };
    evaluate_policy(
        airframe,
        &b,
        &mut bundle.allocation,
        &mut policy,
        fidelity,
        episodes,
        duration_s,
        seed,
    )
}

/// A policy for [`evaluate_policy`]: observation and measured state → box
/// command.
pub type Policy<'a> =
    dyn FnMut(&[f32; OBSERVATION_WIDTH], &VehicleState) -> Result<[f64; 6], String> + 'a;

/// Flies `policy` through `allocation` for `episodes` episodes of
/// `duration_s` (≥ 5 s) seconds from the training's initial-state
/// distribution, episode `k`'s plant seeded with `seed + k`: what
/// [`evaluate`] and [`evaluate_baseline`] report, for any policy (the
/// training validates its candidate iterates with it).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_policy(
    airframe: &Airframe,
    wrench_box: &WrenchBox,
    allocation: &mut NetAllocator,
    policy: &mut Policy<'_>,
    fidelity: Fidelity,
    episodes: usize,
    duration_s: f64,
    seed: u64,
) -> Result<EvalReport, String> {
    let dt = 0.01;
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
    let mut offset = Vector3::zeros();
    for ep in 0..episodes {
        let config = PlantConfig::new(fidelity, dt).with_seed(seed.wrapping_add(ep as u64));
        let mut plant = Plant::new(airframe, config).map_err(|e| e.to_string())?;
        plant
            .reset_with_thrusts(init.sample(&mut rng), &hover)
            .map_err(|e| e.to_string())?;
        let mut last_outside = 0usize;
        let mut crashed = false;
        let mut err = 0.0;
        let mut last = Vector3::zeros();
        for k in 0..steps {
            let seen = plant.measured_state();
            let o = observe_set_point(&seen);
            let c = policy(&o, &seen)?.map(|x| x.clamp(-1.0, 1.0));
            let w = wrench_box.to_wrench(&c);
            allocation
                .allocate_into(&w, &mut u)
                .map_err(|e| e.to_string())?;
            // The plant clamps the command to the rotors' bounds.
            plant.step(&u).map_err(|e| e.to_string())?;
            let s = plant.state();
            err = s.position.norm();
            last = s.position;
            if crash.crashed(&s, &s.position) {
                crashed = true;
                break;
            }
            if err > SUCCESS_RADIUS {
                last_outside = k + 1;
            }
        }
        if crashed {
            crashes += 1;
            finals.push(f64::INFINITY);
            continue;
        }
        finals.push(err);
        offset += last;
        if last_outside <= after {
            successes += 1;
            settle.push(last_outside as f64 * dt);
        }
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
        fidelity: fidelity.name().into(),
        duration_s,
    })
}
