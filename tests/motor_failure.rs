//! A motor stuck at zero mid-flight (issue #12): the daemon learns of it
//! from ESC telemetry (ESC_STATUS rpm far below the commanded thrust) and
//! from then on allocates through the QP expert with that rotor producing
//! nothing. The hexarotor is measured; the quadrotor is expected to fail
//! safe.

use std::path::PathBuf;

use wrenchpilot::daemon::{EndReason, FailsafeReason};
use wrenchpilot_sitl::fly::{Flight, FlyOptions, Scenario, fly};
use wrenchpilot_sitl::serve::FaultPlan;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn fly_with_failure(name: &str, seconds: f64) -> Flight {
    let mut o = FlyOptions::new(
        &root().join(format!("params/airframes/{name}.toml")),
        &root().join(format!("models/{name}")),
        Scenario::Hover,
    );
    o.duration_s = Some(seconds);
    o.vehicle.faults = FaultPlan {
        motor_failure: Some((0, 3.0)),
        ..FaultPlan::default()
    };
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
        .block_on(fly(&o))
        .unwrap_or_else(|e| panic!("{e}"))
}

/// (largest height error, largest horizontal error, m; yaw rate at the
/// end, rad/s) after the failure, from the truth, against the position at
/// the failure (the hover set-point, reached by then).
fn after_failure(f: &Flight) -> (f64, f64, f64) {
    let t0 = f.truth.iter().find(|s| s.offboard).unwrap().time_usec;
    let start = f
        .truth
        .iter()
        .find(|s| s.time_usec >= t0 + 3_000_000)
        .unwrap();
    let p0 = start.state.position;
    let mut drop: f64 = 0.0;
    let mut drift: f64 = 0.0;
    for s in f
        .truth
        .iter()
        .filter(|s| s.offboard && s.time_usec > start.time_usec)
    {
        let d = s.state.position - p0;
        drop = drop.max(d.z.abs());
        drift = drift.max(d.xy().norm());
    }
    let last = f.truth.iter().rev().find(|s| s.offboard).unwrap();
    (drop, drift, (last.state.attitude * last.state.body_rates).z)
}

#[test]
fn the_hexarotor_detects_a_failed_motor_and_flies_on_without_it() {
    let f = fly_with_failure("hex_x", 30.0);
    let r = &f.report;
    assert_eq!(r.daemon.failed_motors, vec![0], "{r:?}");
    let detected = f
        .ticks
        .iter()
        .find(|k| k.command.thrusts[0] == 0.0 && k.t > 3.0)
        .map(|k| k.t - 3.0)
        .unwrap();
    eprintln!(
        "hex_x: motor failure detected {:.0} ms after it",
        detected * 1e3
    );
    assert!(detected < 0.2, "{detected} s");
    let (drop, drift, yaw_rate) = after_failure(&f);
    eprintln!(
        "hex_x, motor 1 stuck at zero at 3 s: end {:?}, height error up to {drop:.3} m, drift {drift:.3} m, final yaw rate {yaw_rate:.2} rad/s, steady-state error {:.3} m",
        r.end, r.steady_state_error
    );
    // Measured (see the README): within 9 cm of height and 20 cm
    // horizontally over 27 s, turning slowly; bounds loose enough for any
    // healthy run, tight enough to catch a climb or a flip.
    assert_eq!(r.end, EndReason::Completed, "{r:?}");
    assert!(
        drop < 0.3 && drift < 0.5,
        "{drop} m height error, {drift} m off"
    );
    assert!(yaw_rate.abs() < 5.0, "spinning at {yaw_rate} rad/s");
}

#[test]
fn the_quadrotor_with_a_failed_motor_fails_safe() {
    let f = fly_with_failure("quad_x", 20.0);
    let r = &f.report;
    eprintln!(
        "quad_x, motor 1 stuck at zero at 3 s: end {:?}, failed motors {:?}, flown {:.2} s",
        r.end, r.daemon.failed_motors, r.flight_s
    );
    // Detected, then lost anyway (a quad without one rotor cannot hold
    // attitude): the envelope hands it back.
    assert_eq!(r.daemon.failed_motors, vec![0], "{r:?}");
    assert!(
        matches!(r.end, EndReason::Failsafe(FailsafeReason::Envelope(_))),
        "{r:?}"
    );
    assert!(r.handed_back, "{r:?}");
}
