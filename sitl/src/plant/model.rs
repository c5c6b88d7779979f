//! Everything fixed for a vehicle and a time step, precomputed once: J, J⁻¹,
//! 1/m, the rotors' unit wrench columns, thrust bounds and lag factors. The
//! one step kernel here is shared by the single-vehicle [`Plant`](super::Plant)
//! (`T = f64`) and the batch (`T = F64x4`), so both follow the same
//! arithmetic.

use nalgebra::Matrix3;
use wrenchpilot::Airframe;

use super::PlantError;
use super::fidelity::Fidelity;
use super::integrator::{StageWrench, StepWrenches, rk4_step};
use super::lanes::Real;
use super::motor::{MotorLag, lagged_thrust};
use super::rigid_body::RigidBodyParams;
use super::rotors::{accumulate, unit_columns};
use super::state::RigidBodyState;

/// Precomputed step constants of one airframe at one fidelity and time step.
#[derive(Clone, Debug)]
pub struct StepModel {
    /// Mass properties used (inertia according to the fidelity).
    pub body: RigidBodyParams,
    /// Wrench of 1 N of each rotor, `[Fx, Fy, Fz, τx, τy, τz]` (N, N·m).
    pub columns: Vec<[f64; 6]>,
    /// Lower thrust bound per rotor, N.
    pub thrust_min: Vec<f64>,
    /// Upper thrust bound per rotor, N.
    pub thrust_max: Vec<f64>,
    /// Motor lag factors over half and whole steps (zeros: no lag).
    pub lag: MotorLag,
    /// Time step, s.
    pub dt: f64,
    /// The fidelity these constants were built for.
    pub fidelity: Fidelity,
    /// The inertia matrix used, kg·m², body FLU.
    pub inertia: Matrix3<f64>,
}

impl StepModel {
    /// Constants of `airframe` at `fidelity` with time step `dt` (s, finite, > 0).
    pub fn new(airframe: &Airframe, fidelity: Fidelity, dt: f64) -> Result<Self, PlantError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(PlantError::Config(format!(
                "dt = {dt} s must be finite and > 0"
            )));
        }
        let inertia = match fidelity {
            Fidelity::Low => airframe.inertia_point_mass,
            Fidelity::High => airframe.inertia,
        };
        let body = RigidBodyParams::new(airframe.mass, &inertia).ok_or_else(|| {
            PlantError::Config(format!(
                "{fidelity} fidelity inertia of `{}` is singular",
                airframe.name
            ))
        })?;
        let tau: Vec<f64> = airframe.rotors.iter().map(|r| r.time_constant).collect();
        let lag = if fidelity.motor_lag() {
            MotorLag::new(&tau, dt)
        } else {
            MotorLag::instantaneous(tau.len())
        };
        Ok(StepModel {
            body,
            columns: unit_columns(&airframe.rotors),
            thrust_min: airframe.rotors.iter().map(|r| r.thrust_min).collect(),
            thrust_max: airframe.rotors.iter().map(|r| r.thrust_max).collect(),
            lag,
            dt,
            fidelity,
            inertia,
        })
    }

    /// Number of rotors.
    pub fn rotor_count(&self) -> usize {
        self.columns.len()
    }

    /// Advances one vehicle (or one lane group) by `dt`: clamps the
    /// commands `cmd(i)` (N) to the bounds, evaluates the exact lagged
    /// thrust of each rotor at the stage times, integrates eqs. 2–5 with RK4
    /// and leaves the end-of-step rotor thrusts (N) in `thrust`.
    #[inline(always)]
    pub fn step<T: Real>(
        &self,
        x: &mut RigidBodyState<T>,
        thrust: &mut [T],
        cmd: impl Fn(usize) -> T,
    ) {
        let zero = T::splat(0.0);
        self.step_with_force(x, thrust, cmd, [zero; 3]);
    }

    /// [`StepModel::step`] with an external force (N, body FLU, held over
    /// the step) added to the rotors' at every stage: wind, a push.
    #[inline(always)]
    pub fn step_with_force<T: Real>(
        &self,
        x: &mut RigidBodyState<T>,
        thrust: &mut [T],
        cmd: impl Fn(usize) -> T,
        external: [T; 3],
    ) {
        let zero = T::splat(0.0);
        let mut w0 = [zero; 6];
        let mut wm = [zero; 6];
        let mut we = [zero; 6];
        let instantaneous = self.lag.instantaneous;
        if let Some((half, full)) = self.lag.uniform {
            // Same lag on every rotor: W(s) = W_c + (W_0 − W_c) e^(−s/τ), with
            // W_c the wrench of the clamped command and W_0 that of the start.
            let mut wc = [zero; 6];
            for (i, u) in thrust.iter_mut().enumerate() {
                let c = cmd(i).clamp_to(self.thrust_min[i], self.thrust_max[i]);
                accumulate(&mut wc, &self.columns[i], c);
                if !instantaneous {
                    accumulate(&mut w0, &self.columns[i], *u);
                    *u = lagged_thrust(c, *u, full);
                } else {
                    *u = c;
                }
            }
            if instantaneous {
                w0 = wc;
                wm = wc;
                we = wc;
            } else {
                for k in 0..6 {
                    let d = w0[k] - wc[k];
                    wm[k] = wc[k] + d * T::splat(half);
                    we[k] = wc[k] + d * T::splat(full);
                }
            }
        } else {
            self.accumulate_per_rotor(thrust, cmd, &mut w0, &mut wm, &mut we);
        }
        let stage = |w: [T; 6]| StageWrench {
            force: [w[0] + external[0], w[1] + external[1], w[2] + external[2]],
            torque: [w[3], w[4], w[5]],
        };
        let wrenches = StepWrenches {
            start: stage(w0),
            mid: stage(wm),
            end: stage(we),
        };
        *x = rk4_step(&self.body, x, self.dt, &wrenches);
    }

    /// Stage wrenches when the rotors' time constants differ: each rotor's
    /// lagged thrust at the three stage times, summed column by column.
    #[inline(always)]
    fn accumulate_per_rotor<T: Real>(
        &self,
        thrust: &mut [T],
        cmd: impl Fn(usize) -> T,
        w0: &mut [T; 6],
        wm: &mut [T; 6],
        we: &mut [T; 6],
    ) {
        let instantaneous = self.lag.instantaneous;
        for (i, u) in thrust.iter_mut().enumerate() {
            let c = cmd(i).clamp_to(self.thrust_min[i], self.thrust_max[i]);
            let start = if instantaneous { c } else { *u };
            let mid = lagged_thrust(c, start, self.lag.decay_half[i]);
            let end = lagged_thrust(c, start, self.lag.decay_full[i]);
            let col = &self.columns[i];
            accumulate(w0, col, start);
            accumulate(wm, col, mid);
            accumulate(we, col, end);
            *u = end;
        }
    }
}
