//! Physics tests of the plant against analytic references. Randomness is
//! seeded; every tolerance is stated at the assertion.

use nalgebra::{DVector, Matrix3, UnitQuaternion, Vector3, Vector6};
use wrenchpilot::Airframe;
use wrenchpilot::airframe::GRAVITY;

use super::test_support::{quad_general_inertia, shipped};
use super::{Fidelity, Plant, PlantConfig, PlantError, SensorNoise, VehicleState};

/// Minimum-norm thrusts with `F u = [0, 0, m g, 0, 0, 0]` (pseudo-inverse).
fn hover_thrust(af: &Airframe) -> Vec<f64> {
    let f = af.effectiveness();
    let w = Vector6::new(0.0, 0.0, af.weight(), 0.0, 0.0, 0.0);
    let u = f.clone().pseudo_inverse(1e-12).unwrap() * w;
    let residual = (&f * &u - DVector::from_column_slice(w.as_slice())).norm();
    assert!(
        residual < 1e-12,
        "{}: hover wrench residual {residual}",
        af.name
    );
    for (r, ui) in af.rotors.iter().zip(u.iter()) {
        assert!(
            *ui >= r.thrust_min && *ui <= r.thrust_max,
            "{}: hover thrust {ui} out of bounds",
            af.name
        );
    }
    u.iter().copied().collect()
}

fn tumbling_state() -> VehicleState {
    VehicleState {
        position: Vector3::new(0.5, -1.0, 2.0),
        velocity: Vector3::new(0.3, 0.1, -0.2),
        attitude: UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0),
        body_rates: Vector3::new(2.0, -1.0, 1.5),
    }
}

/// Zero thrust from rest: p(t) = p0 − ½ g t² ẑ, v(t) = −g t ẑ. RK4 is exact
/// for this polynomial motion: error < 1e-9 m (and m/s) after 2 s.
#[test]
fn free_fall_is_exact() {
    let af = shipped("quad_x");
    for fidelity in [Fidelity::Low, Fidelity::High] {
        let mut plant = Plant::new(&af, PlantConfig::new(fidelity, 0.01)).unwrap();
        let p0 = Vector3::new(1.0, 2.0, 100.0);
        plant.reset(VehicleState::at_rest(p0)).unwrap();
        for _ in 0..200 {
            plant.step(&[0.0; 4]).unwrap();
        }
        let t = plant.time();
        assert!((t - 2.0).abs() < 1e-12);
        let s = plant.state();
        let expect = p0 - Vector3::new(0.0, 0.0, 0.5 * GRAVITY * t * t);
        assert!(
            (s.position - expect).norm() < 1e-9,
            "{fidelity}: {} vs {expect}",
            s.position
        );
        assert!((s.velocity - Vector3::new(0.0, 0.0, -GRAVITY * t)).norm() < 1e-9);
        assert_eq!(s.body_rates, Vector3::zeros());
    }
}

/// A constant external force (wind) in free fall from a yawed, tilted rest:
/// p(t) = p0 + ½ (F/m + g) t², attitude untouched (the force acts at the
/// centre of mass). RK4 is exact for it: error < 1e-9 m after 2 s.
#[test]
fn a_constant_disturbance_force_accelerates_the_body_as_f_over_m() {
    let af = shipped("quad_x");
    let force = Vector3::new(2.0, -1.0, 0.5);
    let mut plant = Plant::new(&af, PlantConfig::new(Fidelity::Low, 0.01)).unwrap();
    let p0 = Vector3::new(1.0, 2.0, 100.0);
    let q0 = UnitQuaternion::from_euler_angles(0.2, -0.1, 2.0);
    plant
        .reset(VehicleState {
            attitude: q0,
            ..VehicleState::at_rest(p0)
        })
        .unwrap();
    plant.set_disturbance(force).unwrap();
    assert!(
        plant
            .set_disturbance(Vector3::new(f64::NAN, 0.0, 0.0))
            .is_err()
    );
    assert_eq!(plant.disturbance(), force);
    for _ in 0..200 {
        plant.step(&[0.0; 4]).unwrap();
    }
    let t = plant.time();
    let s = plant.state();
    let a = force / af.mass - Vector3::new(0.0, 0.0, GRAVITY);
    let expect = p0 + 0.5 * a * t * t;
    assert!(
        (s.position - expect).norm() < 1e-9,
        "{} vs {expect}",
        s.position
    );
    assert!((s.velocity - a * t).norm() < 1e-9);
    assert!(s.attitude.angle_to(&q0) < 1e-12);
}

/// quad_x and hex_x at their minimum-norm hover thrust, high fidelity with
/// motor lag, motors starting at the hover thrust: after 10 s the true
/// position is within 1 mm of the start and the attitude within 1e-6 rad.
#[test]
fn hover_thrust_holds_position_for_ten_seconds() {
    for name in ["quad_x", "hex_x"] {
        let af = shipped(name);
        let u = hover_thrust(&af);
        let mut plant = Plant::new(&af, PlantConfig::default()).unwrap();
        let p0 = Vector3::new(0.0, 0.0, 1.0);
        plant
            .reset_with_thrusts(VehicleState::at_rest(p0), &u)
            .unwrap();
        for _ in 0..1000 {
            plant.step(&u).unwrap();
        }
        let s = plant.state();
        eprintln!("{name}: hover drift {:e} m", (s.position - p0).norm());
        assert!(
            (s.position - p0).norm() < 1e-3,
            "{name}: drifted to {}",
            s.position
        );
        assert!(
            s.attitude.angle() < 1e-6,
            "{name}: attitude {}",
            s.attitude.angle()
        );
        // Unlike the true state, the measured one is noisy in high fidelity.
        assert_ne!(plant.measured_state().position, s.position);
    }
}

fn angular_momentum_and_energy(state: &VehicleState, j: &Matrix3<f64>) -> (Vector3<f64>, f64) {
    let jw = j * state.body_rates;
    (state.attitude * jw, 0.5 * state.body_rates.dot(&jw))
}

/// Torque-free tumbling (zero thrust) with a general non-diagonal inertia:
/// the world-frame angular momentum R J ω and the energy ½ ωᵀ J ω keep their
/// initial values to a relative 1e-10 over 10 s at dt = 1e-3.
#[test]
fn torque_free_rotation_conserves_momentum_and_energy() {
    let af = quad_general_inertia();
    let j = af.inertia;
    assert!(j[(0, 1)] != 0.0 && j[(0, 2)] != 0.0 && j[(1, 2)] != 0.0);
    let mut plant = Plant::new(&af, PlantConfig::new(Fidelity::High, 1e-3)).unwrap();
    plant.reset(tumbling_state()).unwrap();
    let (l0, e0) = angular_momentum_and_energy(&plant.state(), &j);
    let mut worst = (0.0f64, 0.0f64);
    for _ in 0..10_000 {
        plant.step(&[0.0; 4]).unwrap();
        let (l, e) = angular_momentum_and_energy(&plant.state(), &j);
        worst.0 = worst.0.max((l - l0).norm() / l0.norm());
        worst.1 = worst.1.max((e - e0).abs() / e0);
    }
    eprintln!(
        "torque-free relative drift: momentum {:e}, energy {:e}",
        worst.0, worst.1
    );
    assert!(
        worst.0 < 1e-10 && worst.1 < 1e-10,
        "relative drift: momentum {}, energy {}",
        worst.0,
        worst.1
    );
}

/// A pure yaw torque τ from rest (quad_x, low fidelity, diagonal point-mass
/// inertia): ω_z = τ t / Izz and yaw = ½ τ t² / Izz, to 1e-9 rad/s and
/// 1e-9 rad after 1 s; roll and pitch rates stay below 1e-12 rad/s.
#[test]
fn constant_yaw_torque_from_rest() {
    let af = shipped("quad_x");
    let mut plant = Plant::new(&af, PlantConfig::new(Fidelity::Low, 0.01)).unwrap();
    let j = plant.inertia();
    assert_eq!(j, af.inertia_point_mass);
    assert!(
        j[(0, 1)] == 0.0 && j[(0, 2)] == 0.0 && j[(1, 2)] == 0.0,
        "{j}"
    );
    // Rotors 1, 2 ccw (reaction −c_q u), 3, 4 cw (+c_q u); symmetric arms.
    let (a, b) = (0.5, 1.0);
    let c_q = af.rotors[0].torque_coeff;
    let tau = c_q * (2.0 * b - 2.0 * a);
    for _ in 0..100 {
        plant.step(&[a, a, b, b]).unwrap();
    }
    let t = plant.time();
    let s = plant.state();
    let izz = j[(2, 2)];
    assert!(
        (s.body_rates.z - tau * t / izz).abs() < 1e-9,
        "{} vs {}",
        s.body_rates.z,
        tau * t / izz
    );
    assert!(s.body_rates.x.abs() < 1e-12 && s.body_rates.y.abs() < 1e-12);
    let q = s.attitude.quaternion();
    let yaw = 2.0 * q.k.atan2(q.w);
    assert!(
        (yaw - 0.5 * tau * t * t / izz).abs() < 1e-9,
        "yaw {yaw} vs {}",
        0.5 * tau * t * t / izz
    );
}

fn state_vector(s: &VehicleState) -> DVector<f64> {
    let q = s.quaternion_wxyz();
    DVector::from_iterator(
        13,
        s.position
            .iter()
            .chain(s.velocity.iter())
            .chain(q.iter())
            .chain(s.body_rates.iter())
            .copied(),
    )
}

fn fly(af: &Airframe, dt: f64, steps: usize, cmd: &[f64]) -> DVector<f64> {
    let mut plant = Plant::new(af, PlantConfig::new(Fidelity::High, dt)).unwrap();
    plant.reset(tumbling_state()).unwrap();
    for _ in 0..steps {
        plant.step(cmd).unwrap();
    }
    state_vector(&plant.state())
}

/// RK4 is fourth order: tumbling body (general inertia, uneven thrusts with
/// motor lag, 1 s), state error against a dt/64 reference; each halving of
/// dt divides the error by 14 … 18 (2⁴ = 16).
#[test]
fn rk4_converges_with_order_four() {
    let af = quad_general_inertia();
    let cmd = [0.3, 1.2, 0.8, 0.5];
    let reference = fly(&af, 0.01 / 64.0, 6400, &cmd);
    let errors: Vec<f64> = [(0.01, 100), (0.005, 200), (0.0025, 400)]
        .iter()
        .map(|&(dt, n)| (fly(&af, dt, n, &cmd) - &reference).norm())
        .collect();
    eprintln!("RK4 errors at dt 0.01, 0.005, 0.0025: {errors:?}");
    for k in 0..2 {
        let ratio = errors[k] / errors[k + 1];
        assert!(
            (14.0..18.0).contains(&ratio),
            "errors {errors:?}, ratio {ratio}"
        );
    }
}

/// Low fidelity: point-mass inertia, thrust = clamped command after one step
/// (exactly), measured = true state. High: given inertia, lagged thrust,
/// noisy measurement.
#[test]
fn fidelity_selects_inertia_lag_and_noise() {
    let af = shipped("quad_x");
    assert_ne!(af.inertia, af.inertia_point_mass);
    let cmd = [0.5, 3.0, -1.0, 1.25];
    let clamped = [0.5, 2.0, 0.0, 1.25];

    let mut low = Plant::new(&af, PlantConfig::new(Fidelity::Low, 0.01)).unwrap();
    assert_eq!(low.inertia(), af.inertia_point_mass);
    low.step(&cmd).unwrap();
    assert_eq!(low.rotor_thrusts(), &clamped);
    assert_eq!(low.measured_state(), low.state());

    let mut high = Plant::new(&af, PlantConfig::new(Fidelity::High, 0.01)).unwrap();
    assert_eq!(high.inertia(), af.inertia);
    high.step(&cmd).unwrap();
    let tau = af.rotors[1].time_constant;
    assert!((high.rotor_thrusts()[1] - 2.0 * (1.0 - (-0.01 / tau).exp())).abs() < 1e-12);
    assert_ne!(high.measured_state(), high.state());
}

/// Same seed ⇒ same measured states; another seed ⇒ different ones; the
/// measured state is stable between steps and changes at each step.
#[test]
fn sensor_noise_is_seeded() {
    let af = shipped("hex_x");
    let run = |seed: u64| {
        let mut p = Plant::new(&af, PlantConfig::default().with_seed(seed)).unwrap();
        let mut out = Vec::new();
        for _ in 0..5 {
            p.step(&[0.7; 6]).unwrap();
            assert_eq!(p.measured_state(), p.measured_state());
            out.push(p.measured_state());
        }
        out
    };
    let a = run(42);
    assert_eq!(a, run(42));
    assert_ne!(a, run(43));
    assert_ne!(a[0].position, a[1].position);
    let quiet = Plant::new(
        &af,
        PlantConfig::default().with_sensor_noise(SensorNoise::OFF),
    )
    .unwrap();
    assert_eq!(quiet.measured_state(), quiet.state());
}

/// A wrong-length or non-finite thrust vector is a named error and leaves
/// the state, motor thrusts and time unchanged; so is a non-finite reset.
#[test]
fn bad_commands_are_refused_without_side_effects() {
    let af = shipped("quad_x");
    let mut plant = Plant::new(&af, PlantConfig::default()).unwrap();
    plant.step(&[1.0, 0.9, 0.8, 0.7]).unwrap();
    let (before, thrust, t) = (plant.state(), plant.rotor_thrusts().to_vec(), plant.time());
    assert_eq!(
        plant.step(&[1.0; 3]),
        Err(PlantError::ThrustLength {
            expected: 4,
            found: 3
        })
    );
    assert_eq!(
        plant.step(&[1.0; 5]),
        Err(PlantError::ThrustLength {
            expected: 4,
            found: 5
        })
    );
    match plant.step(&[1.0, 1.0, f64::NAN, 1.0]) {
        Err(PlantError::NonFiniteThrust {
            env: 0,
            rotor: 2,
            value,
        }) => assert!(value.is_nan()),
        other => panic!("expected NonFiniteThrust, got {other:?}"),
    }
    assert!(matches!(
        plant.step(&[f64::INFINITY, 1.0, 1.0, 1.0]),
        Err(PlantError::NonFiniteThrust { rotor: 0, .. })
    ));
    let mut bad = before;
    bad.velocity.x = f64::NAN;
    assert!(matches!(
        plant.reset(bad),
        Err(PlantError::NonFiniteState(_))
    ));
    assert!(matches!(
        plant.reset_with_thrusts(before, &[1.0, f64::NAN, 1.0, 1.0]),
        Err(PlantError::NonFiniteThrust { rotor: 1, .. })
    ));
    assert_eq!(plant.state(), before);
    assert_eq!(plant.rotor_thrusts(), &thrust[..]);
    assert_eq!(plant.time(), t);
    assert!(plant.state().is_finite());
    assert!(matches!(
        Plant::new(&af, PlantConfig::new(Fidelity::High, 0.0)),
        Err(PlantError::Config(_))
    ));
}
