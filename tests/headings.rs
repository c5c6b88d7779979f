//! The shipped controllers at every heading (issue #11): a vehicle can face
//! anywhere (PX4's yaw 0 is north, ENU yaw 90°), so the hover command and
//! the flights are checked at eight headings, through the daemon's control
//! step and through the daemon against the SITL vehicle in lockstep.

use std::path::PathBuf;
use std::time::Duration;

use nalgebra::{UnitQuaternion, Vector3};
use wrenchpilot::Airframe;
use wrenchpilot::allocation::Allocator;
use wrenchpilot::allocation::Flyability;
use wrenchpilot::daemon::{ControlStep, EndReason, GuardDecision, Reference};
use wrenchpilot::link::VehicleEstimate;
use wrenchpilot::policy::Bundle;
use wrenchpilot_sitl::fly::{FlyOptions, Scenario, fly};
use wrenchpilot_sitl::plant::SensorNoise;

/// Eight headings, degrees ENU (90 = north = PX4's yaw 0).
const HEADINGS_DEG: [f64; 8] = [0.0, 45.0, 90.0, 135.0, 180.0, -135.0, -90.0, -45.0];

/// The shipped bundles, with their airframes and whether they are held to
/// the noise-free hover command within 5 %. All four are (quad_x 97.7 %,
/// quad_x_constrained 100.9 %, hex_x 97.0 %, hex_random 98.1 %; the
/// bundles before them asked 96.1, 144, 93.5 and 96.2 %: README, shipped
/// bundles). Every one must command the same at every heading.
const BUNDLES: [(&str, &str, bool); 4] = [
    ("quad_x", "quad_x", true),
    ("quad_x_constrained", "quad_x", true),
    ("hex_x", "hex_x", true),
    ("hex_random", "hex_random", true),
];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn airframe(name: &str) -> Airframe {
    Airframe::load(&root().join(format!("params/airframes/{name}.toml"))).unwrap()
}

#[test]
fn hover_command_on_the_set_point_is_the_hover_thrust_at_every_heading() {
    // Resting level on the set-point with zero velocity, heading ψ, told
    // to hold ψ: the commanded collective is within 5 % of the hover
    // thrust, the same at every heading. Every bundle is checked before
    // the test fails, so one run names all that miss.
    let mut misses = Vec::new();
    for (bundle, frame, held) in BUNDLES {
        let af = airframe(frame);
        let b = Bundle::load(&root().join("models").join(bundle), &af)
            .unwrap_or_else(|e| panic!("{bundle}: {e}"));
        let hover: f64 = Flyability::of(&af).unwrap().hover_thrust.iter().sum();
        let mut step = ControlStep::new(&af, b).unwrap();
        let p = Vector3::new(3.0, -2.0, 1.5);
        let mut collectives = Vec::new();
        for deg in HEADINGS_DEG {
            let yaw = f64::to_radians(deg);
            let state = VehicleEstimate {
                time_usec: 0,
                position: p,
                velocity: Vector3::zeros(),
                attitude: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                body_rates: Vector3::zeros(),
            };
            step.reset();
            let c = step
                .step(&state, &Reference::hold(p).with_yaw(yaw), Duration::ZERO)
                .unwrap();
            let total: f64 = c.thrusts[..af.rotor_count()].iter().sum();
            let ratio = total / hover;
            if held && (ratio - 1.0).abs() > 0.05 {
                misses.push(format!(
                    "{bundle} at {deg}°: collective {total:.3} N is {:.1} % of hover {hover:.3} N",
                    100.0 * ratio
                ));
            }
            collectives.push(total);
        }
        println!(
            "{bundle}: noise-free hover collective {:.1} % of hover at every heading",
            100.0 * collectives[0] / hover
        );
        let spread = collectives.iter().copied().fold(f64::MIN, f64::max)
            - collectives.iter().copied().fold(f64::MAX, f64::min);
        assert!(
            spread <= 1e-3 * hover,
            "{bundle}: the collective changes with the heading by {spread} N"
        );
    }
    assert!(misses.is_empty(), "{}", misses.join("\n"));
}

fn flight(
    bundle: &str,
    frame: &str,
    scenario: Scenario,
    yaw_deg: f64,
) -> wrenchpilot_sitl::fly::FlyReport {
    flight_with_noise(bundle, frame, scenario, yaw_deg, SensorNoise::default())
}

/// [`flight`] with the plant's sensor noise set.
fn flight_with_noise(
    bundle: &str,
    frame: &str,
    scenario: Scenario,
    yaw_deg: f64,
    noise: SensorNoise,
) -> wrenchpilot_sitl::fly::FlyReport {
    let mut o = FlyOptions::new(
        &root().join(format!("params/airframes/{frame}.toml")),
        &root().join("models").join(bundle),
        scenario,
    );
    o.vehicle.start_yaw = yaw_deg.to_radians();
    o.vehicle.sensor_noise = noise;
    // Lockstep: the vehicle waits for each setpoint, so a tick the machine
    // delays (these flights run side by side on two cores; a 23 ms stall
    // was seen) is no missed deadline of the flight. Deadlines are what
    // sitl_flights.rs's deadline test is about, not these.
    o.daemon.deadline_misses = 1_000_000;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(fly(&o))
        .unwrap_or_else(|e| panic!("{e}"))
        .report
}

#[test]
fn quad_and_hex_hover_on_their_set_point_at_eight_headings() {
    // Lockstep, high fidelity, the daemon's defaults (integral action on):
    // the steady-state error is at most 2 cm at every heading, and the
    // worst heading is close to the best.
    for (bundle, frame) in [("quad_x", "quad_x"), ("hex_x", "hex_x")] {
        let mut errors = Vec::new();
        for deg in HEADINGS_DEG {
            let r = flight(bundle, frame, Scenario::Hover, deg);
            assert_eq!(r.end, EndReason::Completed, "{bundle} at {deg}°: {r:?}");
            assert!(
                r.steady_state_error <= 0.02,
                "{bundle} at {deg}°: steady-state error {:.4} m",
                r.steady_state_error
            );
            errors.push(r.steady_state_error);
        }
        let best = errors.iter().copied().fold(f64::MAX, f64::min);
        let worst = errors.iter().copied().fold(f64::MIN, f64::max);
        println!("{bundle}: steady-state error {best:.4}–{worst:.4} m over 8 headings");
        // Plant noise differs between headings only in how it projects;
        // within 5 mm of each other.
        assert!(worst - best <= 0.005, "{bundle}: {errors:?}");
    }
}

#[test]
fn tilted_on_the_set_point_the_decoupled_vertical_force_is_the_weight() {
    // At rest on the set-point, tilted 15° about a horizontal axis (the
    // tilt of a figure eight), at eight headings, with the daemon's
    // settings: the requested body force's world vertical component is
    // m·g to rounding (the law's force at zero error is the weight; this
    // checks the wiring through the step: attitude, error, box), and every
    // bundle has a law. What the net alone asks there is printed.
    for (bundle, frame, _) in BUNDLES {
        let af = airframe(frame);
        let load = || Bundle::load(&root().join("models").join(bundle), &af).unwrap();
        let mut decoupled = ControlStep::new(&af, load()).unwrap();
        decoupled.configure(&wrenchpilot::daemon::DaemonConfig::default().step_settings());
        let law = *decoupled
            .vertical_law()
            .unwrap_or_else(|| panic!("{bundle}: no vertical law identified"));
        assert!(law.k_p > 0.5 && law.k_d > 0.5, "{bundle}: {law:?}");
        let mut net = ControlStep::new(&af, load()).unwrap();
        let weight = af.mass * wrenchpilot::airframe::GRAVITY;
        let p = Vector3::new(3.0, -2.0, 1.5);
        let mut net_worst = 0.0f64;
        let mut yielded = 0;
        let mut own = load();
        let guard = wrenchpilot::daemon::Guard::new(
            wrenchpilot::allocation::AllocationProblem::from_airframe(&af),
            own.meta.guard_residual_bound,
        )
        .unwrap();
        let mut u = vec![0.0; af.rotor_count()];
        for deg in HEADINGS_DEG {
            for axis in [
                Vector3::x(),
                Vector3::y(),
                Vector3::new(1.0, 1.0, 0.0).normalize(),
            ] {
                let yaw = f64::to_radians(deg);
                let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
                    * UnitQuaternion::from_scaled_axis(axis * 15f64.to_radians());
                let state = VehicleEstimate {
                    time_usec: 0,
                    position: p,
                    velocity: Vector3::zeros(),
                    attitude: q,
                    body_rates: Vector3::zeros(),
                };
                let reference = Reference::hold(p).with_yaw(yaw);
                decoupled.reset();
                net.reset();
                let c = decoupled.step(&state, &reference, Duration::ZERO).unwrap();
                let n = net.step(&state, &reference, Duration::ZERO).unwrap();
                net_worst = net_worst.max(((q * n.wrench.force()).z - weight).abs() / weight);
                if c.wrench.0 == n.wrench.0 && n.decision == GuardDecision::Net {
                    // The decoupling yielded, which it may only where the
                    // guard would replace the net's thrusts for its
                    // collective: checked here with a guard and net of
                    // our own on the law's wrench (clipped to the box as
                    // the step clips it).
                    let mut w = law.decouple(&n.wrench, &q, &Vector3::zeros(), 0.0, 0.0);
                    let (lo, hi) = own.meta.wrench_box.collective_range(&w);
                    w.0[2] = w.0[2].clamp(lo, hi);
                    let ok = own.allocation.allocate_into(&w, &mut u).is_ok();
                    assert!(
                        !guard.accepts(&w, &u, ok),
                        "{bundle} at {deg}°, tilted about {axis:?}: yielded on a wrench the guard takes"
                    );
                    yielded += 1;
                    continue;
                }
                let vertical = (q * c.wrench.force()).z;
                assert!(
                    (vertical - weight).abs() < 1e-9 * weight,
                    "{bundle} at {deg}°, tilted about {axis:?}: {vertical} N, weight {weight} N"
                );
            }
        }
        println!(
            "{bundle}: the net alone is off the weight by up to {:.1} %; the decoupling yielded on {yielded} of 24",
            100.0 * net_worst
        );
        // Measured 2026-12-24: none yield but hex_random's, all 24 of which
        // do (fully actuated, it asks lateral force and torque to level
        // itself, and with the weight's collective that leaves its set).
    }
}

#[test]
fn every_bundle_follows_the_lissajous_holding_its_height_at_four_headings() {
    // Lockstep, high fidelity, the daemon's defaults (feed-forward with the
    // tracking preview and the periodic correction, height decoupling,
    // integral action, the figure's 1 s ramp from hover and its learnt
    // start): measured 2026-12-22, tracking 0.003–0.010 m at eight
    // headings (0.008–0.033 m when the figure started at full speed with no
    // start correction) and height within 5 mm (without the decoupling the
    // height swung 3–9 cm; with the preview alone tracking was 0.04–0.12
    // m, with the per-axis lead instead 0.06–0.15 m).
    for (bundle, frame, _) in BUNDLES {
        for deg in [0.0, 90.0, 180.0, -90.0] {
            let r = flight(bundle, frame, Scenario::Lissajous, deg);
            assert_eq!(r.end, EndReason::Completed, "{bundle} at {deg}°: {r:?}");
            assert!(
                r.tracking_error_mean < 0.02,
                "{bundle} at {deg}°: tracking error {:.3} m",
                r.tracking_error_mean
            );
            assert!(
                r.height_error_max <= 0.03,
                "{bundle} at {deg}°: height error up to {:.3} m",
                r.height_error_max
            );
        }
    }
}

#[test]
fn on_the_true_state_the_lissajous_is_flown_to_within_two_millimetres_at_every_heading() {
    // What is deterministic of the figure's error: the plant's sensor
    // noise off, everything else as flown. hex_x, the bundle whose
    // heading spread was largest, measured 2026-12-24: 0.4, 1.2, 0.6 and
    // 1.1 mm at 0, 90, 180 and −90°; before the daemon's model was
    // integrated as the plant is and the correction carried the 5th and
    // 6th harmonics, 2.3, 4.1, 2.2 and 3.8 mm.
    for deg in [0.0, 90.0, 180.0, -90.0] {
        let r = flight_with_noise("hex_x", "hex_x", Scenario::Lissajous, deg, SensorNoise::OFF);
        assert_eq!(r.end, EndReason::Completed, "hex_x at {deg}°: {r:?}");
        assert!(
            r.tracking_error_mean < 0.002,
            "hex_x at {deg}°: tracking error {:.4} m on the true state",
            r.tracking_error_mean
        );
    }
}
