//! Many independent vehicles of one airframe, stepped together for RL
//! training.
//!
//! Layout: structure of arrays in chunks of [`LANES`] vehicles. Block `b`
//! holds vehicles `4b … 4b+3`; within it each state component (p, v, q, ω,
//! then one entry per rotor thrust) is one [`F64x4`], so the kernel runs on
//! four vehicles per instruction. Rayon splits the blocks over threads; the
//! step allocates nothing. Every vehicle follows bit for bit the trajectory
//! of a single-vehicle [`Plant`](super::Plant) with the same configuration.
//!
//! When the number of environments is not a multiple of [`LANES`] the last
//! block carries padding vehicles that receive `thrust_min` and are never
//! reported.

use rand::Rng;
use rayon::prelude::*;
use wrenchpilot::Airframe;

use super::PlantError;
use super::lanes::{F64x4, LANES};
use super::model::StepModel;
use super::single::{PlantConfig, check_command, checked_state};
use super::state::{RigidBodyState, VehicleState};

/// Entries of the rigid-body part of a block: p (3), v (3), q (4), ω (3).
const RB: usize = 13;
/// Blocks (of 4 vehicles) a rayon task takes at least.
const MIN_BLOCKS_PER_TASK: usize = 64;

/// A batch of independent vehicles of one airframe.
#[derive(Clone, Debug)]
pub struct BatchPlant {
    model: StepModel,
    config: PlantConfig,
    n_envs: usize,
    stride: usize,
    data: Vec<F64x4>,
    /// Commands of the last, partial block (padding lanes at thrust_min),
    /// lane-major like a full block of the input.
    tail_cmd: Vec<f64>,
}

impl BatchPlant {
    /// `n_envs` (≥ 1) vehicles of `airframe`, all at rest at the origin with
    /// the motors at `thrust_min`. The sensor noise of `config` is used by
    /// [`BatchPlant::measured_state`]; its seed is not used (the caller owns
    /// the random generator).
    pub fn new(
        airframe: &Airframe,
        config: PlantConfig,
        n_envs: usize,
    ) -> Result<Self, PlantError> {
        config.validate()?;
        if n_envs == 0 {
            return Err(PlantError::Config(
                "a batch needs at least one environment".into(),
            ));
        }
        let model = StepModel::new(airframe, config.fidelity, config.dt)?;
        let n = model.rotor_count();
        let stride = RB + n;
        let blocks = n_envs.div_ceil(LANES);
        let mut plant = BatchPlant {
            tail_cmd: vec![0.0; LANES * n],
            data: vec![F64x4::default(); blocks * stride],
            model,
            config,
            n_envs,
            stride,
        };
        let rest = VehicleState::default().to_rigid_body();
        let thrust = plant.model.thrust_min.clone();
        for env in 0..blocks * LANES {
            plant.write(env, &rest, &thrust);
        }
        Ok(plant)
    }

    /// Number of environments.
    pub fn n_envs(&self) -> usize {
        self.n_envs
    }

    /// Rotors per vehicle.
    pub fn rotor_count(&self) -> usize {
        self.model.rotor_count()
    }

    /// The configuration it was built with.
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// The precomputed step constants.
    pub fn model(&self) -> &StepModel {
        &self.model
    }

    /// Advances every vehicle by `dt`. `thrust_cmds` is `n_envs × n_rotors`
    /// row-major (vehicle `e`, rotor `i` at `e·n_rotors + i`), N, clamped to
    /// the bounds. A wrong length or any non-finite entry is refused before
    /// any vehicle moves. Runs on the current rayon pool (use
    /// `pool.install(|| batch.step(..))` to choose the threads).
    pub fn step(&mut self, thrust_cmds: &[f64]) -> Result<(), PlantError> {
        let n = self.model.rotor_count();
        if thrust_cmds.len() != self.n_envs * n {
            return Err(PlantError::ThrustLength {
                expected: self.n_envs * n,
                found: thrust_cmds.len(),
            });
        }
        if let Some(k) = thrust_cmds.iter().position(|v| !v.is_finite()) {
            return Err(PlantError::NonFiniteThrust {
                env: k / n,
                rotor: k % n,
                value: thrust_cmds[k],
            });
        }
        let full = self.n_envs / LANES;
        let rem = self.n_envs % LANES;
        if rem != 0 {
            for lane in 0..LANES {
                for i in 0..n {
                    self.tail_cmd[lane * n + i] = if lane < rem {
                        thrust_cmds[(full * LANES + lane) * n + i]
                    } else {
                        self.model.thrust_min[i]
                    };
                }
            }
        }
        let model = &self.model;
        let tail = &self.tail_cmd[..];
        self.data
            .par_chunks_mut(self.stride)
            .zip(thrust_cmds.par_chunks(LANES * n))
            .with_min_len(MIN_BLOCKS_PER_TASK)
            .for_each(|(block, cmds)| {
                let cmds = if cmds.len() == LANES * n { cmds } else { tail };
                simd::step_block_wide(model, block, cmds, n);
            });
        Ok(())
    }

    /// The true state of environment `env`.
    pub fn state(&self, env: usize) -> Result<VehicleState, PlantError> {
        self.check_env(env)?;
        Ok(VehicleState::from_rigid_body(&self.read(env)))
    }

    /// Actual rotor thrusts of environment `env`, N.
    pub fn rotor_thrusts(&self, env: usize) -> Result<Vec<f64>, PlantError> {
        self.check_env(env)?;
        let (b, l) = (env / LANES, env % LANES);
        let block = &self.data[b * self.stride..(b + 1) * self.stride];
        Ok(block[RB..].iter().map(|v| v.0[l]).collect())
    }

    /// What vehicle `env` reports: its true state with one draw of the
    /// configured sensor noise from `rng` in high fidelity, the true state
    /// in low fidelity.
    pub fn measured_state<R: Rng + ?Sized>(
        &self,
        env: usize,
        rng: &mut R,
    ) -> Result<VehicleState, PlantError> {
        let state = self.state(env)?;
        Ok(if self.config.fidelity.sensor_noise() {
            self.config.sensor_noise.apply(&state, rng)
        } else {
            state
        })
    }

    /// Puts environment `env` in `state` with its motors at `thrust_min`.
    pub fn reset(&mut self, env: usize, state: VehicleState) -> Result<(), PlantError> {
        let thrust = self.model.thrust_min.clone();
        self.reset_with_thrusts(env, state, &thrust)
    }

    /// Puts environment `env` in `state` with motor thrusts `thrusts` (N,
    /// clamped to the bounds). Refused (nothing changes) on a bad index,
    /// length or non-finite value.
    pub fn reset_with_thrusts(
        &mut self,
        env: usize,
        state: VehicleState,
        thrusts: &[f64],
    ) -> Result<(), PlantError> {
        self.check_env(env)?;
        let x = checked_state(&state)?;
        check_command(thrusts, self.model.rotor_count(), env)?;
        let clamped: Vec<f64> = thrusts
            .iter()
            .enumerate()
            .map(|(i, t)| t.clamp(self.model.thrust_min[i], self.model.thrust_max[i]))
            .collect();
        self.write(env, &x, &clamped);
        Ok(())
    }

    /// Writes environment `env` bit for bit (no quaternion renormalization,
    /// no clamping): for restoring a snapshot taken with
    /// [`BatchPlant::state`] and [`BatchPlant::rotor_thrusts`]. Refuses
    /// non-finite values and wrong lengths.
    pub fn restore_exact(
        &mut self,
        env: usize,
        state: &RigidBodyState<f64>,
        thrusts: &[f64],
    ) -> Result<(), PlantError> {
        self.check_env(env)?;
        check_command(thrusts, self.model.rotor_count(), env)?;
        let all = state
            .p
            .iter()
            .chain(&state.v)
            .chain(&state.q)
            .chain(&state.w);
        if all.clone().any(|v| !v.is_finite()) {
            return Err(PlantError::NonFiniteState(format!("{state:?}")));
        }
        self.write(env, state, thrusts);
        Ok(())
    }

    fn check_env(&self, env: usize) -> Result<(), PlantError> {
        if env < self.n_envs {
            Ok(())
        } else {
            Err(PlantError::EnvIndex {
                index: env,
                n_envs: self.n_envs,
            })
        }
    }

    fn read(&self, env: usize) -> RigidBodyState<f64> {
        let (b, l) = (env / LANES, env % LANES);
        let block = &self.data[b * self.stride..(b + 1) * self.stride];
        let g = |k: usize| block[k].0[l];
        RigidBodyState {
            p: [g(0), g(1), g(2)],
            v: [g(3), g(4), g(5)],
            q: [g(6), g(7), g(8), g(9)],
            w: [g(10), g(11), g(12)],
        }
    }

    fn write(&mut self, env: usize, x: &RigidBodyState<f64>, thrust: &[f64]) {
        let (b, l) = (env / LANES, env % LANES);
        let block = &mut self.data[b * self.stride..(b + 1) * self.stride];
        let values = x.p.iter().chain(&x.v).chain(&x.q).chain(&x.w).chain(thrust);
        for (slot, &v) in block.iter_mut().zip(values) {
            slot.0[l] = v;
        }
    }
}

/// The same block step compiled for 256-bit vector units (AVX2) when the CPU
/// has them, chosen at run time. Only the instruction encoding differs:
/// lane-wise IEEE add/sub/mul/div/sqrt without fusing, so the results are
/// bit-identical to the baseline build and to the single-vehicle plant.
mod simd {
    use super::{F64x4, StepModel, step_block};

    /// Whether [`step_block_wide`] uses AVX2 on this CPU.
    pub fn wide_available() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx,avx2")]
    unsafe fn step_block_avx2(model: &StepModel, block: &mut [F64x4], cmds: &[f64], n: usize) {
        step_block(model, block, cmds, n);
    }

    /// Steps one block with AVX2 when [`wide_available`], else the baseline.
    #[inline(always)]
    pub fn step_block_wide(model: &StepModel, block: &mut [F64x4], cmds: &[f64], n: usize) {
        #[cfg(target_arch = "x86_64")]
        if wide_available() {
            // SAFETY: the CPU supports AVX2 (checked at run time just above).
            unsafe { step_block_avx2(model, block, cmds, n) };
            return;
        }
        step_block(model, block, cmds, n);
    }
}

/// Steps the four vehicles of one block; `cmds` is `LANES × n` row-major.
#[inline(always)]
fn step_block(model: &StepModel, block: &mut [F64x4], cmds: &[f64], n: usize) {
    let (rb, thrust) = block.split_at_mut(RB);
    let mut x = RigidBodyState {
        p: [rb[0], rb[1], rb[2]],
        v: [rb[3], rb[4], rb[5]],
        q: [rb[6], rb[7], rb[8], rb[9]],
        w: [rb[10], rb[11], rb[12]],
    };
    model.step(&mut x, thrust, |i| {
        F64x4([cmds[i], cmds[n + i], cmds[2 * n + i], cmds[3 * n + i]])
    });
    for (slot, v) in rb
        .iter_mut()
        .zip(x.p.iter().chain(&x.v).chain(&x.q).chain(&x.w))
    {
        *slot = *v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::test_support::{quad_general_inertia, quad_mixed_lag, shipped};
    use crate::plant::{Fidelity, Plant};
    use nalgebra::{UnitQuaternion, Vector3};
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    fn random_state(rng: &mut StdRng) -> VehicleState {
        let mut v3 = |s: f64| {
            Vector3::new(
                rng.random_range(-s..s),
                rng.random_range(-s..s),
                rng.random_range(-s..s),
            )
        };
        let position = v3(2.0);
        let velocity = v3(1.0);
        let body_rates = v3(3.0);
        let attitude = UnitQuaternion::from_scaled_axis(v3(1.5));
        VehicleState {
            position,
            velocity,
            attitude,
            body_rates,
        }
    }

    /// 7, 37, 300 and 9 vehicles (partial blocks, several rayon tasks; uniform
    /// and per-rotor motor lag; both fidelities) on a 2-thread pool, random
    /// initial states and random commands (some beyond the bounds) for 150
    /// steps with a mid-run reset of one vehicle: every vehicle's state and
    /// rotor thrusts equal those of a single-vehicle `Plant` bit for bit.
    #[test]
    fn batch_matches_single_vehicle_bit_for_bit() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for (af, fidelity, n_envs) in [
            (quad_general_inertia(), Fidelity::High, 7),
            (shipped("hex_random"), Fidelity::Low, 37),
            (shipped("hex_x_tilt10"), Fidelity::High, 300),
            (quad_mixed_lag(), Fidelity::High, 9),
        ] {
            let config = PlantConfig::new(fidelity, 0.01);
            let n = af.rotor_count();
            let mut rng = StdRng::seed_from_u64(5);
            let mut batch = BatchPlant::new(&af, config, n_envs).unwrap();
            let mut singles: Vec<Plant> = (0..n_envs)
                .map(|_| Plant::new(&af, config).unwrap())
                .collect();
            for (e, p) in singles.iter_mut().enumerate() {
                let s = random_state(&mut rng);
                let u: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..1.5)).collect();
                p.reset_with_thrusts(s, &u).unwrap();
                batch.reset_with_thrusts(e, s, &u).unwrap();
            }
            for k in 0..150 {
                let cmds: Vec<f64> = (0..n_envs * n)
                    .map(|_| rng.random_range(-0.5..2.5))
                    .collect();
                pool.install(|| batch.step(&cmds)).unwrap();
                for (e, p) in singles.iter_mut().enumerate() {
                    p.step(&cmds[e * n..(e + 1) * n]).unwrap();
                }
                if k == 75 {
                    let s = random_state(&mut rng);
                    singles[3].reset(s).unwrap();
                    batch.reset(3, s).unwrap();
                }
            }
            for (e, p) in singles.iter().enumerate() {
                assert_eq!(batch.state(e).unwrap(), p.state(), "{} env {e}", af.name);
                assert_eq!(
                    batch.rotor_thrusts(e).unwrap(),
                    p.rotor_thrusts(),
                    "{} env {e}",
                    af.name
                );
            }
        }
    }

    /// Bad input is a named error and moves no vehicle.
    #[test]
    fn batch_refuses_bad_input_without_side_effects() {
        let af = shipped("quad_x");
        let mut batch = BatchPlant::new(&af, PlantConfig::default(), 5).unwrap();
        batch.step(&[0.9; 20]).unwrap();
        let before: Vec<VehicleState> = (0..5).map(|e| batch.state(e).unwrap()).collect();
        assert_eq!(
            batch.step(&[0.9; 19]),
            Err(PlantError::ThrustLength {
                expected: 20,
                found: 19
            })
        );
        let mut cmds = [0.9; 20];
        cmds[4 * 3 + 2] = f64::NAN;
        assert!(matches!(
            batch.step(&cmds),
            Err(PlantError::NonFiniteThrust {
                env: 3,
                rotor: 2,
                ..
            })
        ));
        assert_eq!(
            batch.state(5),
            Err(PlantError::EnvIndex {
                index: 5,
                n_envs: 5
            })
        );
        assert!(batch.reset(9, VehicleState::default()).is_err());
        let after: Vec<VehicleState> = (0..5).map(|e| batch.state(e).unwrap()).collect();
        assert_eq!(before, after);
        assert!(BatchPlant::new(&af, PlantConfig::default(), 0).is_err());
    }

    /// measured_state: noisy and reproducible from the caller's seed in high
    /// fidelity, exact in low fidelity.
    #[test]
    fn batch_measured_state() {
        let af = shipped("quad_x");
        let high = BatchPlant::new(&af, PlantConfig::default(), 3).unwrap();
        let a = high
            .measured_state(1, &mut StdRng::seed_from_u64(1))
            .unwrap();
        let b = high
            .measured_state(1, &mut StdRng::seed_from_u64(1))
            .unwrap();
        assert_eq!(a, b);
        assert_ne!(a, high.state(1).unwrap());
        let low = BatchPlant::new(&af, PlantConfig::new(Fidelity::Low, 0.01), 3).unwrap();
        assert_eq!(
            low.measured_state(2, &mut StdRng::seed_from_u64(1))
                .unwrap(),
            low.state(2).unwrap()
        );
    }
}
