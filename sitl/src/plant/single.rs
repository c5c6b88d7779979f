//! The single-vehicle plant: one airframe, one state, stepped one control
//! period at a time.

use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use wrenchpilot::Airframe;

use super::PlantError;
use super::fidelity::Fidelity;
use super::model::StepModel;
use super::rigid_body::rotate;
use super::sensors::SensorNoise;
use super::state::{RigidBodyState, VehicleState};

/// How to build a plant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantConfig {
    /// Modelling fidelity (inertia model, motor lag, sensor noise).
    pub fidelity: Fidelity,
    /// Integration step = control period, s (> 0). Default 0.01 (paper §IV-C).
    pub dt: f64,
    /// Seed of the sensor noise. Same seed ⇒ same noise sequence.
    pub seed: u64,
    /// Sensor noise σ, used when `fidelity` is [`Fidelity::High`].
    pub sensor_noise: SensorNoise,
}

impl Default for PlantConfig {
    /// High fidelity, dt = 0.01 s, seed 0, default sensor noise.
    fn default() -> Self {
        PlantConfig {
            fidelity: Fidelity::High,
            dt: 0.01,
            seed: 0,
            sensor_noise: SensorNoise::default(),
        }
    }
}

impl PlantConfig {
    /// `fidelity` and `dt` (s); seed 0 and default noise.
    pub fn new(fidelity: Fidelity, dt: f64) -> Self {
        PlantConfig {
            fidelity,
            dt,
            ..Self::default()
        }
    }

    /// The same configuration with another noise seed.
    pub fn with_seed(self, seed: u64) -> Self {
        PlantConfig { seed, ..self }
    }

    /// The same configuration with other noise levels.
    pub fn with_sensor_noise(self, sensor_noise: SensorNoise) -> Self {
        PlantConfig {
            sensor_noise,
            ..self
        }
    }

    pub(crate) fn validate(&self) -> Result<(), PlantError> {
        if !self.sensor_noise.is_valid() {
            return Err(PlantError::Config(format!(
                "sensor noise σ must be finite and ≥ 0: {:?}",
                self.sensor_noise
            )));
        }
        Ok(())
    }
}

/// One simulated multirotor.
///
/// The true state evolves by RK4 over eqs. 2–5 with the rotor wrench; the
/// measured state is the true one plus a seeded noise draw that changes at
/// every step and reset (high fidelity only).
#[derive(Clone, Debug)]
pub struct Plant {
    model: StepModel,
    config: PlantConfig,
    x: RigidBodyState<f64>,
    thrust: Vec<f64>,
    steps: u64,
    /// Index of the current noise draw; never rewinds, so episodes after a
    /// reset see fresh noise.
    draw: u64,
    /// External force on the body, N, world ENU (wind).
    disturbance: [f64; 3],
}

impl Plant {
    /// A plant of `airframe` at rest at the origin, motors at `thrust_min`.
    pub fn new(airframe: &Airframe, config: PlantConfig) -> Result<Self, PlantError> {
        config.validate()?;
        let model = StepModel::new(airframe, config.fidelity, config.dt)?;
        let thrust = model.thrust_min.clone();
        Ok(Plant {
            model,
            config,
            x: VehicleState::default().to_rigid_body(),
            thrust,
            steps: 0,
            draw: 0,
            disturbance: [0.0; 3],
        })
    }

    /// Advances the plant by one step `dt` holding `thrust_cmd` (N per rotor,
    /// rotor order; clamped to `[thrust_min, thrust_max]`). A wrong length or
    /// a non-finite entry is refused and changes nothing.
    pub fn step(&mut self, thrust_cmd: &[f64]) -> Result<(), PlantError> {
        check_command(thrust_cmd, self.model.rotor_count(), 0)?;
        // The world force in the body frame at the start of the step
        // (R(q)ᵀ f: the rotation by the conjugate quaternion).
        let q = self.x.q;
        let body = rotate(&[q[0], -q[1], -q[2], -q[3]], &self.disturbance);
        self.model
            .step_with_force(&mut self.x, &mut self.thrust, |i| thrust_cmd[i], body);
        self.steps += 1;
        self.draw = self.draw.wrapping_add(1);
        Ok(())
    }

    /// Sets the external force on the body (N, world ENU), held from the
    /// next step on until set again: wind gusts, a push. Non-finite
    /// components are refused (nothing changes).
    pub fn set_disturbance(&mut self, force: Vector3<f64>) -> Result<(), PlantError> {
        if !force.iter().all(|f| f.is_finite()) {
            return Err(PlantError::Config(format!(
                "disturbance force {force:?} N is not finite"
            )));
        }
        self.disturbance = [force.x, force.y, force.z];
        Ok(())
    }

    /// The external force on the body, N, world ENU.
    pub fn disturbance(&self) -> Vector3<f64> {
        Vector3::from(self.disturbance)
    }

    /// The true state.
    pub fn state(&self) -> VehicleState {
        VehicleState::from_rigid_body(&self.x)
    }

    /// What the vehicle reports: the true state plus sensor noise in high
    /// fidelity (a deterministic function of the seed and the number of
    /// steps and resets so far), the true state in low fidelity.
    pub fn measured_state(&self) -> VehicleState {
        let state = self.state();
        if !self.config.fidelity.sensor_noise() {
            return state;
        }
        let mut rng = StdRng::seed_from_u64(splitmix64(self.config.seed ^ splitmix64(self.draw)));
        self.config.sensor_noise.apply(&state, &mut rng)
    }

    /// Actual rotor thrusts at the end of the last step, N (the motor state).
    pub fn rotor_thrusts(&self) -> &[f64] {
        &self.thrust
    }

    /// Simulated time since construction or the last reset, s.
    pub fn time(&self) -> f64 {
        self.steps as f64 * self.model.dt
    }

    /// Sets the state, with the motors at `thrust_min`, and the time to 0.
    pub fn reset(&mut self, state: VehicleState) -> Result<(), PlantError> {
        let thrust = self.model.thrust_min.clone();
        self.reset_with_thrusts(state, &thrust)
    }

    /// Sets the state and the motor thrusts (N, clamped to the bounds), and
    /// the time to 0. Refused (nothing changes) when anything is not finite
    /// or the thrust vector has the wrong length.
    pub fn reset_with_thrusts(
        &mut self,
        state: VehicleState,
        thrusts: &[f64],
    ) -> Result<(), PlantError> {
        let x = checked_state(&state)?;
        check_command(thrusts, self.model.rotor_count(), 0)?;
        self.x = x;
        for (i, (u, &t)) in self.thrust.iter_mut().zip(thrusts).enumerate() {
            *u = t.clamp(self.model.thrust_min[i], self.model.thrust_max[i]);
        }
        self.steps = 0;
        self.draw = self.draw.wrapping_add(1);
        Ok(())
    }

    /// The configuration it was built with.
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// The inertia the dynamics use, kg·m², body FLU (depends on fidelity).
    pub fn inertia(&self) -> Matrix3<f64> {
        self.model.inertia
    }

    /// Number of rotors.
    pub fn rotor_count(&self) -> usize {
        self.model.rotor_count()
    }

    /// The precomputed step constants.
    pub fn model(&self) -> &StepModel {
        &self.model
    }
}

/// Refuses a command vector of the wrong length or with a non-finite entry.
pub(crate) fn check_command(cmd: &[f64], rotors: usize, env: usize) -> Result<(), PlantError> {
    if cmd.len() != rotors {
        return Err(PlantError::ThrustLength {
            expected: rotors,
            found: cmd.len(),
        });
    }
    if let Some((rotor, &value)) = cmd.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(PlantError::NonFiniteThrust { env, rotor, value });
    }
    Ok(())
}

/// The kernel form of a state, quaternion renormalised; refuses non-finite
/// states and zero quaternions.
pub(crate) fn checked_state(state: &VehicleState) -> Result<RigidBodyState<f64>, PlantError> {
    if !state.is_finite() {
        return Err(PlantError::NonFiniteState(format!("{state:?}")));
    }
    let mut x = state.to_rigid_body();
    let n = x.q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if n.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(PlantError::NonFiniteState("zero quaternion".into()));
    }
    for c in &mut x.q {
        *c /= n;
    }
    Ok(x)
}

/// SplitMix64 finaliser: decorrelates nearby seeds.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
