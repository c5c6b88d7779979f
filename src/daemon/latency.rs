//! Latency compensation: the controller is shown the state the vehicle
//! will be in when the command it is about to compute reaches the motors,
//! predicted from the state received and the commands already sent (a
//! Smith predictor with the airframe as its model).
//!
//! The shipped nets were trained with the command acting at once; a few
//! milliseconds between the state PX4 estimated and the thrust that
//! answers it start a roll and pitch limit cycle (README, `fly
//! --command-delay`). Over the latency `d` the motors still fly the last
//! command: the prediction integrates the rigid body under it, with each
//! motor's first-order lag, in [`SUBSTEPS`] steps:
//!
//! ```text
//! u̇_i = (c_i − u_i)/τ_i,   (F, τ) = B u,   ω̇ = J⁻¹(τ − ω × Jω),
//! q̇ = ½ q ⊗ ω,   v̇ = R F/m − g ẑ,   ṗ = v
//! ```
//!
//! The motors' thrusts are not measured: the model runs them from the
//! commands it was given, from the first one on, each taking over
//! `d` after the state it answered (exact while `d` is shorter than the
//! interval between states; longer, the last command is taken to act over
//! the whole latency). No drag, wind or ground:
//! over a few milliseconds those move the state by far less than the
//! sensors' noise.

use nalgebra::UnitQuaternion;

use super::body_model::BodyModel;
use crate::Airframe;
use crate::allocation::AllocationProblem;
use crate::link::VehicleEstimate;

/// Integration steps over the latency.
pub const SUBSTEPS: usize = 4;
/// Longest latency compensated, s.
pub const MAX_LATENCY_S: f64 = 0.05;

fn clamp_latency(latency_s: f64) -> f64 {
    if latency_s.is_finite() {
        latency_s.clamp(0.0, MAX_LATENCY_S)
    } else {
        0.0
    }
}

/// The predictor of one vehicle (allocates only when built).
#[derive(Clone, Debug)]
pub struct LatencyCompensation {
    latency_s: f64,
    /// `None` for an inertia that cannot be inverted: no prediction.
    model: Option<BodyModel>,
    /// The modelled thrusts at the last state's stamp, N.
    motors: Vec<f64>,
    /// The last command sent, N (valid once `has_command`).
    command: Vec<f64>,
    has_command: bool,
    /// The one before it, N.
    older: Vec<f64>,
    /// Stamp of the last state predicted from, µs.
    stamp: Option<u64>,
    /// Thrusts over the prediction (reused).
    scratch: Vec<f64>,
}

impl LatencyCompensation {
    /// A predictor `latency_s` ahead (clamped to [0, [`MAX_LATENCY_S`]])
    /// for `airframe`.
    pub fn new(airframe: &Airframe, latency_s: f64) -> Self {
        let n = airframe.rotor_count();
        LatencyCompensation {
            latency_s: clamp_latency(latency_s),
            model: BodyModel::new(airframe),
            motors: vec![0.0; n],
            command: vec![0.0; n],
            has_command: false,
            older: vec![0.0; n],
            stamp: None,
            scratch: vec![0.0; n],
        }
    }

    /// The latency it predicts over, s.
    pub fn latency_s(&self) -> f64 {
        self.latency_s
    }

    /// Predicts over `latency_s` from now on (clamped as in
    /// [`new`](Self::new)); forgets the commands.
    pub fn set_latency(&mut self, latency_s: f64) {
        self.latency_s = clamp_latency(latency_s);
        self.reset();
    }

    /// Forgets the commands (control restarts).
    pub fn reset(&mut self) {
        self.has_command = false;
        self.stamp = None;
    }

    /// The command just sent, N per rotor.
    pub fn commanded(&mut self, thrusts: &[f64]) {
        if self.has_command {
            self.older.copy_from_slice(&self.command);
        } else {
            // The first: the motors are taken to fly it already.
            self.motors.copy_from_slice(thrusts);
            self.older.copy_from_slice(thrusts);
            self.has_command = true;
        }
        self.command.copy_from_slice(thrusts);
    }

    /// The state `latency_s` after `state`, under the commands sent; the
    /// state itself before the first command, or with no latency.
    pub fn predict(
        &mut self,
        state: &VehicleEstimate,
        problem: &AllocationProblem,
    ) -> VehicleEstimate {
        let Some(model) = self.model.as_ref().filter(|_| self.has_command) else {
            return *state;
        };
        let command = &self.command;
        // The motors since the last state: the command before the last
        // one until the last one arrived, `latency_s` after that state.
        if let Some(t0) = self.stamp
            && state.time_usec > t0
        {
            let dt = ((state.time_usec - t0) as f64 * 1e-6).min(1.0);
            let before = self.latency_s.min(dt);
            model.lag(&mut self.motors, &self.older, before);
            model.lag(&mut self.motors, command, dt - before);
        }
        self.stamp = Some(state.time_usec);
        if self.latency_s == 0.0 {
            return *state;
        }
        let h = self.latency_s / SUBSTEPS as f64;
        self.scratch.copy_from_slice(&self.motors);
        let mut s = *state;
        for _ in 0..SUBSTEPS {
            model.lag(&mut self.scratch, command, h * 0.5);
            let w = problem.achieved(&self.scratch);
            model.lag(&mut self.scratch, command, h * 0.5);
            let omega = s.body_rates;
            let (accel, alpha) = model.accelerations(&s.attitude, &omega, &w);
            let omega_mid = omega + alpha * (h * 0.5);
            s.attitude *= UnitQuaternion::from_scaled_axis(omega_mid * h);
            s.body_rates = omega + alpha * h;
            s.position += s.velocity * h + accel * (0.5 * h * h);
            s.velocity += accel * h;
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn quad() -> Airframe {
        Airframe::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("params/airframes/quad_x.toml"),
        )
        .unwrap()
    }

    fn at_rest() -> VehicleEstimate {
        VehicleEstimate {
            time_usec: 1_000_000,
            position: Vector3::new(1.0, 2.0, 3.0),
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            body_rates: Vector3::zeros(),
        }
    }

    /// `af`'s allocation problem, hover thrusts and a command with 0.5 N
    /// moved from rotor 1 to rotor 0.
    fn hover_and_turn(af: &Airframe) -> (AllocationProblem, Vec<f64>, Vec<f64>) {
        let hover = crate::allocation::Flyability::of(af)
            .unwrap()
            .hover_thrust
            .to_vec();
        let mut turn = hover.clone();
        turn[0] += 0.5;
        turn[1] -= 0.5;
        (AllocationProblem::from_airframe(af), hover, turn)
    }

    #[test]
    fn hover_thrust_predicts_rest_and_nothing_happens_before_a_command() {
        let af = quad();
        let (problem, hover, _) = hover_and_turn(&af);
        let mut lc = LatencyCompensation::new(&af, 0.01);
        let s = at_rest();
        assert_eq!(lc.predict(&s, &problem), s, "no command yet");
        lc.commanded(hover.as_slice());
        let p = lc.predict(&s, &problem);
        assert!((p.position - s.position).norm() < 1e-9, "{:?}", p.position);
        assert!(p.body_rates.norm() < 1e-9 && p.velocity.norm() < 1e-9);
    }

    #[test]
    fn a_torque_held_over_the_latency_turns_the_rates_as_j_inverse_says() {
        // No motor lag: the torque acts at once; ω(d) = J⁻¹ τ d exactly
        // from rest about one axis (no gyroscopic term).
        let mut af = quad();
        for r in &mut af.rotors {
            r.time_constant = 0.0;
        }
        let (problem, _, cmd) = hover_and_turn(&af);
        let d = 0.008;
        let mut lc = LatencyCompensation::new(&af, d);
        lc.commanded(&cmd);
        let s = at_rest();
        let p = lc.predict(&s, &problem);
        let w = problem.achieved(&cmd);
        let want = af.inertia.try_inverse().unwrap() * w.torque() * d;
        assert!(
            (p.body_rates - want).norm() < 1e-3 * want.norm() + 1e-9,
            "{:?} vs {want:?}",
            p.body_rates
        );
        // The tilt it turned through: about ½ α d².
        assert!((p.attitude.angle() - 0.5 * want.norm() * d).abs() < 0.05 * want.norm() * d);
    }

    #[test]
    fn with_motor_lag_a_new_command_is_felt_less_than_without() {
        let af = quad();
        let (problem, hover, cmd) = hover_and_turn(&af);
        let mut lc = LatencyCompensation::new(&af, 0.008);
        lc.commanded(hover.as_slice());
        let mut s = at_rest();
        lc.predict(&s, &problem);
        // A roll command: the motors are still at hover, and get there
        // with their time constant.
        lc.commanded(&cmd);
        s.time_usec += 10_000;
        let lagged = lc.predict(&s, &problem).body_rates.norm();
        let mut fast = af.clone();
        for r in &mut fast.rotors {
            r.time_constant = 0.0;
        }
        let mut lc = LatencyCompensation::new(&fast, 0.008);
        lc.commanded(&cmd);
        let instant = lc
            .predict(&s, &AllocationProblem::from_airframe(&fast))
            .body_rates
            .norm();
        assert!(lagged > 0.0 && lagged < instant, "{lagged} vs {instant}");
    }

    #[test]
    fn absurd_latencies_are_clamped() {
        let af = quad();
        assert_eq!(LatencyCompensation::new(&af, f64::NAN).latency_s(), 0.0);
        assert_eq!(LatencyCompensation::new(&af, -1.0).latency_s(), 0.0);
        assert_eq!(
            LatencyCompensation::new(&af, 9.0).latency_s(),
            MAX_LATENCY_S
        );
    }
}
