//! The validation's probe body (`wrenchpilot::daemon::ProbeBody`: rigid
//! body and motor lag, RK4 with the lagged thrust exact at its stages)
//! against the SITL plant (the same scheme, written independently for
//! lanes of vehicles; high fidelity, true state): the same start and the
//! same motor commands give the same flight.

use nalgebra::{UnitQuaternion, Vector3};
use wrenchpilot::Airframe;
use wrenchpilot::allocation::{AllocationProblem, Flyability};
use wrenchpilot::daemon::ProbeBody;
use wrenchpilot::link::VehicleEstimate;
use wrenchpilot_sitl::plant::{Fidelity, Plant, PlantConfig, VehicleState};

fn shipped(name: &str) -> Airframe {
    Airframe::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("../params/airframes/{name}.toml")),
    )
    .unwrap()
}

/// Largest (position m, attitude rad, body rate rad/s) difference after 1 s
/// at 250 Hz, the probe body taking `substeps` steps per period.
fn difference(name: &str, substeps: usize) -> (f64, f64, f64) {
    let dt = 1.0 / 250.0;
    {
        let af = shipped(name);
        let hover = Flyability::of(&af).unwrap().hover_thrust;
        let u_max: Vec<f64> = AllocationProblem::from_airframe(&af)
            .thrust_max()
            .iter()
            .copied()
            .collect();
        let start = VehicleState {
            position: Vector3::new(0.3, -0.2, 0.1),
            velocity: Vector3::new(0.2, 0.1, -0.1),
            attitude: UnitQuaternion::from_euler_angles(0.1, -0.05, 0.7),
            body_rates: Vector3::new(0.2, -0.1, 0.3),
        };
        let mut plant = Plant::new(&af, PlantConfig::new(Fidelity::High, dt)).unwrap();
        plant.reset_with_thrusts(start, &hover).unwrap();
        let estimate = VehicleEstimate {
            time_usec: 0,
            position: start.position,
            velocity: start.velocity,
            attitude: start.attitude,
            body_rates: start.body_rates,
        };
        let mut body = ProbeBody::new(&af, &estimate, &hover).unwrap();
        let n = af.rotor_count();
        let mut thrust = vec![0.0; n];
        let mut controls = vec![0.0f32; n];
        for k in 0..250 {
            let t = k as f64 * dt;
            for i in 0..n {
                // Hover plus a few percent, different per motor and in time.
                let wiggle = 1.0 + 0.05 * (7.0 * t + i as f64).sin();
                controls[i] = ((hover[i] * wiggle) / u_max[i]) as f32;
                thrust[i] = controls[i] as f64 * u_max[i];
            }
            plant.step(&thrust).unwrap();
            for _ in 0..substeps {
                body.step(&controls, dt / substeps as f64);
            }
        }
        let (a, b) = (plant.state(), body.estimate(0));
        (
            (a.position - b.position).norm(),
            a.attitude.angle_to(&b.attitude),
            (a.body_rates - b.body_rates).norm(),
        )
    }
}

#[test]
fn the_probe_body_flies_as_the_plant_does() {
    for name in ["quad_x", "hex_x", "hex_random"] {
        // At the control rate (what validation and the learning flights
        // fly) the two are the same integration: what is left after a
        // second is rounding. (Semi-implicit Euler, before, was 2 cm off
        // here, and its phase lead left millimetres of the Lissajous
        // uncorrected in flight.)
        let (dp, dq, dw) = difference(name, 1);
        assert!(
            dp < 1e-9 && dq < 1e-9 && dw < 1e-9,
            "{name}: {dp} m, {dq} rad, {dw} rad/s"
        );
        // Stepped finer than the plant, the probe body converges to the
        // same flight: the difference is the plant's own integration
        // error at 250 Hz (fourth order: micrometres).
        let (dp, dq, dw) = difference(name, 10);
        assert!(
            dp < 1e-7 && dq < 1e-7 && dw < 1e-6,
            "{name}: {dp} m, {dq} rad, {dw} rad/s"
        );
        eprintln!("{name}: stepped 10x finer {dp:.2e} m, {dq:.2e} rad, {dw:.2e} rad/s");
    }
}
