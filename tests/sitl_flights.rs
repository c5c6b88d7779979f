//! End-to-end flights: the daemon and the SITL vehicle talking MAVLink 2
//! over loopback UDP, in lockstep (deterministic, faster than real time).
//! Bounds are loose enough for any healthy run and tight enough to catch a
//! sign or frame error (which crashes or drifts by metres).

use std::path::{Path, PathBuf};
use std::time::Duration;

use mavlink::dialects::common::MavFrame;
use wrenchpilot::daemon::{Breach, EndReason, FailsafeReason, Phase};
use wrenchpilot_sitl::fly::{Flight, FlyOptions, Scenario, Transport, fly, fly_until};
use wrenchpilot_sitl::serve::FaultPlan;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn options(name: &str, scenario: Scenario) -> FlyOptions {
    FlyOptions::new(
        &root().join(format!("params/airframes/{name}.toml")),
        &root().join(format!("models/{name}")),
        scenario,
    )
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn go(opts: &FlyOptions) -> Flight {
    runtime()
        .block_on(fly(opts))
        .unwrap_or_else(|e| panic!("{e}"))
}

/// The last offboard tick's time, s.
fn last_command_t(f: &Flight) -> f64 {
    f.ticks
        .iter()
        .filter(|k| k.phase == Phase::Offboard)
        .map(|k| k.t)
        .fold(f64::NAN, f64::max)
}

#[test]
fn quad_hovers_and_hands_back() {
    let f = go(&options("quad_x", Scenario::Hover));
    let r = &f.report;
    assert_eq!(r.end, EndReason::Completed, "{r:?}");
    assert!(r.handed_back);
    assert!((r.flight_s - 10.0).abs() < 0.05, "{}", r.flight_s);
    assert!(
        r.steady_state_error < 0.08,
        "steady-state error {}",
        r.steady_state_error
    );
    assert_eq!(r.guard_fallbacks, 0);
    assert!(
        r.daemon.offboard_ticks >= 2400,
        "{}",
        r.daemon.offboard_ticks
    );
}

#[test]
fn quad_steps_to_a_set_point_and_hex_hovers() {
    let f = go(&options("quad_x", Scenario::Step));
    let r = &f.report;
    assert_eq!(r.end, EndReason::Completed);
    assert!(r.steady_state_error < 0.1, "{r:?}");
    // It really went there: the true final position is near (1, −1, 0.5).
    let last = f.truth.iter().rev().find(|s| s.offboard).unwrap();
    let target = nalgebra::Vector3::from(wrenchpilot_sitl::fly::STEP_SETPOINT);
    assert!(
        (last.state.position - target).norm() < 0.1,
        "{:?}",
        last.state.position
    );

    let r = go(&options("hex_x", Scenario::Hover)).report;
    assert_eq!(r.end, EndReason::Completed);
    assert!(r.steady_state_error < 0.08, "{r:?}");
}

#[test]
fn quad_follows_the_lissajous_better_with_feedforward() {
    let with = go(&options("quad_x", Scenario::Lissajous)).report;
    assert_eq!(with.end, EndReason::Completed);
    assert!(with.tracking_error_mean < 0.2, "{with:?}");
    assert!(with.tracking_error_max < 0.5, "{with:?}");
    let mut o = options("quad_x", Scenario::Lissajous);
    o.daemon.trajectory_ramp_s = 0.0;
    let full_speed = go(&o).report;
    o.daemon.trajectory_ramp_s = wrenchpilot::daemon::LISSAJOUS_RAMP_S;
    o.daemon.periodic_correction = false;
    let preview = go(&o).report;
    o.daemon.tracking_preview = false;
    let lead = go(&o).report;
    o.daemon.feedforward = false;
    let without = go(&o).report;
    assert!(without.tracking_error_mean < 0.6, "{without:?}");
    // Measured 2026-12-22 (twelve periodic steps): 0.0030 m with the periodic and start
    // corrections learnt on the daemon's model and the figure's 1 s ramp
    // from hover, 0.0096 m started at full speed (no ramp, no start
    // correction), 0.039 m with the tracking preview alone, 0.074 m with
    // the per-axis lead instead, 0.35 m without the feed-forward.
    assert!(
        with.tracking_error_mean < 0.6 * preview.tracking_error_mean
            && with.tracking_error_mean < 0.6 * full_speed.tracking_error_mean
            && preview.tracking_error_mean < 0.8 * lead.tracking_error_mean
            && lead.tracking_error_mean < 0.5 * without.tracking_error_mean,
        "corrected {} m, preview {} m, lead {} m, none {} m",
        with.tracking_error_mean,
        preview.tracking_error_mean,
        lead.tracking_error_mean,
        without.tracking_error_mean
    );
}

#[test]
fn latency_compensation_removes_the_limit_cycle_a_command_delay_starts() {
    // 8 ms between the state and the thrust that answers it, at PX4's
    // 100 Hz odometry: the shipped net limit-cycles in roll and pitch
    // (README: 3.0 rad/s rms) unless the daemon predicts over it (0.18).
    let fly_with = |compensated_ms: f64| {
        let mut o = options("quad_x", Scenario::Hover);
        o.vehicle.rate_hz = 100.0;
        o.vehicle.command_delay_s = 0.008;
        o.daemon.latency_compensation_ms = compensated_ms;
        o.duration_s = Some(6.0);
        let f = go(&o);
        assert_eq!(f.report.end, EndReason::Completed, "{:?}", f.report);
        f.report.tilt_rate_rms
    };
    let (raw, compensated) = (fly_with(0.0), fly_with(8.0));
    assert!(
        raw > 1.5,
        "the delay no longer starts a limit cycle: {raw} rad/s"
    );
    assert!(
        compensated < 0.4,
        "compensated: {compensated} rad/s (uncompensated {raw})"
    );
}

#[test]
fn lockstep_flights_replay_identically() {
    let a = go(&options("quad_x", Scenario::Step));
    let b = go(&options("quad_x", Scenario::Step));
    let pa: Vec<_> = a
        .truth
        .iter()
        .filter(|s| s.offboard)
        .map(|s| s.state.position)
        .collect();
    let pb: Vec<_> = b
        .truth
        .iter()
        .filter(|s| s.offboard)
        .map(|s| s.state.position)
        .collect();
    assert!(pa.len() > 2000);
    assert_eq!(pa, pb);
}

#[test]
fn stale_state_fails_safe() {
    // Over MAVLink and over uXRCE-DDS alike.
    for transport in [Transport::Mavlink, Transport::Xrce] {
        let mut o = options("quad_x", Scenario::Hover);
        o.transport = transport;
        o.vehicle.faults = FaultPlan {
            stop_state_from_s: Some(2.0),
            ..FaultPlan::default()
        };
        let f = go(&o);
        assert_eq!(
            f.report.end,
            EndReason::Failsafe(FailsafeReason::StaleState)
        );
        assert!(f.report.handed_back, "the vehicle must be back in hold");
        assert!(
            last_command_t(&f) < 2.01,
            "commanded after the state stopped"
        );
    }
}

#[test]
fn a_nan_state_fails_safe_and_never_reaches_the_motors() {
    // Over MAVLink and over uXRCE-DDS alike.
    for transport in [Transport::Mavlink, Transport::Xrce] {
        let mut o = options("quad_x", Scenario::Hover);
        o.transport = transport;
        o.vehicle.faults = FaultPlan {
            nan_state_from_s: Some(2.0),
            ..FaultPlan::default()
        };
        let f = go(&o);
        assert!(
            matches!(
                f.report.end,
                EndReason::Failsafe(FailsafeReason::NonFiniteState(_))
            ),
            "{:?}",
            f.report.end
        );
        assert!(f.report.handed_back);
        assert!(
            f.ticks
                .iter()
                .all(|k| k.command.active_controls().iter().all(|c| c.is_finite()))
        );
        assert!(last_command_t(&f) < 2.01);
    }
}

#[test]
fn an_implausible_state_fails_safe_and_is_never_flown() {
    // Over MAVLink and over uXRCE-DDS alike.
    for transport in [Transport::Mavlink, Transport::Xrce] {
        let mut o = options("quad_x", Scenario::Hover);
        o.transport = transport;
        o.vehicle.faults = FaultPlan {
            huge_state_from_s: Some(2.0),
            ..FaultPlan::default()
        };
        let f = go(&o);
        assert!(
            matches!(
                f.report.end,
                EndReason::Failsafe(FailsafeReason::Envelope(Breach::PositionError(d))) if d > 1e29
            ),
            "{:?}",
            f.report.end
        );
        assert!(f.report.handed_back);
        // No tick was computed on it.
        assert!(f.ticks.iter().all(|k| k.state.position.norm() < 10.0));
        assert!(last_command_t(&f) < 2.01);
    }
}

#[test]
fn a_state_stamped_an_hour_ahead_is_dropped_and_the_flight_goes_on() {
    let mut o = options("quad_x", Scenario::Hover);
    o.vehicle.faults = FaultPlan {
        stamp_jump_at_s: Some(1.0),
        ..FaultPlan::default()
    };
    let f = go(&o);
    let r = &f.report;
    assert_eq!(r.end, EndReason::Completed, "{r:?}");
    assert_eq!(r.daemon.clock_faults, 1, "{r:?}");
    // The full 10 s were flown, not cut short by the leap.
    assert!((r.flight_s - 10.0).abs() < 0.05, "{}", r.flight_s);
    assert!(r.steady_state_error < 0.08, "{r:?}");
}

#[test]
fn a_frozen_vehicle_clock_trips_the_stale_state_failsafe() {
    let mut o = options("quad_x", Scenario::Hover);
    o.duration_s = Some(600.0);
    o.vehicle.faults = FaultPlan {
        frozen_clock_from_s: Some(1.0),
        ..FaultPlan::default()
    };
    let f = go(&o);
    assert_eq!(
        f.report.end,
        EndReason::Failsafe(FailsafeReason::StaleState),
        "{:?}",
        f.report
    );
    assert!(f.report.handed_back);
}

#[test]
fn a_lost_heartbeat_fails_safe() {
    // Over MAVLink and over uXRCE-DDS alike.
    for transport in [Transport::Mavlink, Transport::Xrce] {
        let mut o = options("quad_x", Scenario::Hover);
        o.transport = transport;
        o.duration_s = Some(600.0);
        o.daemon.link_timeout_s = 0.5;
        o.vehicle.faults = FaultPlan {
            stop_heartbeat_from_s: Some(1.0),
            ..FaultPlan::default()
        };
        let f = go(&o);
        assert_eq!(f.report.end, EndReason::Failsafe(FailsafeReason::LinkLost));
        assert!(f.report.handed_back);
    }
}

#[test]
fn deadline_overruns_fail_safe() {
    // Over MAVLink and over uXRCE-DDS alike.
    for transport in [Transport::Mavlink, Transport::Xrce] {
        let mut o = options("quad_x", Scenario::Hover);
        o.transport = transport;
        o.daemon.deadline_us = Some(0.0);
        o.daemon.deadline_misses = 3;
        let f = go(&o);
        assert_eq!(
            f.report.end,
            EndReason::Failsafe(FailsafeReason::DeadlineOverrun)
        );
        assert_eq!(f.report.daemon.offboard_ticks, 3);
        assert!(f.report.handed_back);
    }
}

#[test]
fn garbage_and_strangers_do_not_stop_the_flight() {
    let mut o = options("quad_x", Scenario::Hover);
    o.vehicle.faults = FaultPlan {
        garbage_from_s: Some(0.0),
        ..FaultPlan::default()
    };
    // Lockstep flies 10 s in a fraction of a second: fly longer so that
    // the 50 ms garbage bursts (wall clock) hit it many times.
    o.duration_s = Some(120.0);
    let f = go(&o);
    let r = &f.report;
    assert_eq!(r.end, EndReason::Completed, "{r:?}");
    assert!(r.steady_state_error < 0.08);
    let link = &r.daemon.link;
    let dropped: u64 = link.dropped.values().sum();
    assert!(dropped > 10, "{link:?}");
    assert!(link.foreign > 3, "{link:?}");
    // The gimbal's heartbeats (hold) did not end the flight above, and its
    // odometry 100 m off was not flown on.
    assert!(every_tick_near_home(&f), "a foreign state was flown on");
}

fn every_tick_near_home(f: &Flight) -> bool {
    f.ticks.iter().all(|k| k.state.position.norm() < 1.0)
}

#[test]
fn the_attitude_plus_position_fallback_and_ned_velocity_fly_too() {
    let mut o = options("quad_x", Scenario::Hover);
    o.vehicle.no_odometry = true;
    let r = go(&o).report;
    assert_eq!(r.end, EndReason::Completed, "{r:?}");
    assert!(r.steady_state_error < 0.08, "{r:?}");

    let mut o = options("quad_x", Scenario::Step);
    o.vehicle.velocity_frame = MavFrame::MAV_FRAME_LOCAL_NED;
    let r = go(&o).report;
    assert_eq!(r.end, EndReason::Completed);
    assert!(r.steady_state_error < 0.1, "{r:?}");
}

#[test]
fn the_forced_qp_guard_flies_the_quad() {
    let mut o = options("quad_x", Scenario::Step);
    o.daemon.force_qp = true;
    let r = go(&o).report;
    assert_eq!(r.end, EndReason::Completed, "{r:?}");
    assert_eq!(r.guard_fallbacks, r.daemon.ticks);
    assert!(r.steady_state_error < 0.1, "{r:?}");
}

#[test]
fn shutdown_hands_back_mid_flight() {
    let mut o = options("quad_x", Scenario::Hover);
    o.duration_s = Some(3600.0);
    let rt = runtime();
    let (tx, rx) = tokio::sync::watch::channel(false);
    let f = rt
        .block_on(async {
            // Late enough that the daemon has taken over whatever its
            // start-up took (the feed-forward identification, the link):
            // after 600 ms it had not, now and then, and had nothing to hand
            // back.
            tokio::spawn(async move {
                tokio::time::sleep(Duration::from_millis(2500)).await;
                let _ = tx.send(true);
            });
            fly_until(&o, rx).await
        })
        .unwrap();
    assert_eq!(f.report.end, EndReason::Shutdown);
    assert!(f.report.handed_back);
    assert!(f.report.flight_s > 1.0);
}

#[test]
fn a_missing_bundle_is_a_clear_error() {
    let mut o = options("quad_x", Scenario::Hover);
    o.models = Path::new("/nonexistent/bundle").to_path_buf();
    let e = runtime().block_on(fly(&o)).err().unwrap().to_string();
    assert!(e.contains("/nonexistent/bundle"), "{e}");
}

/// Copies a bundle directory's files (not its subdirectories).
fn copy_bundle(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        if p.is_file() {
            std::fs::copy(&p, to.join(p.file_name().unwrap())).unwrap();
        }
    }
}

#[test]
fn a_corrupted_bundle_is_refused_and_a_good_one_swapped_in_mid_flight() {
    let tmp = std::env::temp_dir().join(format!("wp-swap-{}", std::process::id()));
    let good = tmp.join("quad_x_constrained");
    let bad = tmp.join("corrupted");
    copy_bundle(&root().join("models/quad_x_constrained"), &good);
    copy_bundle(&root().join("models/quad_x"), &bad);
    let onnx = bad.join("controller.onnx");
    let mut bytes = std::fs::read(&onnx).unwrap();
    let k = bytes.len() / 2;
    bytes[k] ^= 0x01;
    std::fs::write(&onnx, bytes).unwrap();

    let mut o = options("quad_x", Scenario::Hover);
    o.duration_s = Some(3600.0);
    let rt = runtime();
    let (stop, shutdown) = tokio::sync::watch::channel(false);
    let (swap, requests) = tokio::sync::mpsc::channel(4);
    let f = rt
        .block_on(async {
            tokio::spawn(async move {
                tokio::time::sleep(Duration::from_millis(500)).await;
                swap.send(bad).await.unwrap();
                tokio::time::sleep(Duration::from_millis(300)).await;
                swap.send(good).await.unwrap();
                // Validation (probe flights included) runs at the lowest
                // priority: give a loaded debug build time.
                tokio::time::sleep(Duration::from_millis(4000)).await;
                let _ = stop.send(true);
            });
            wrenchpilot_sitl::fly::fly_with(&o, shutdown, Some(requests)).await
        })
        .unwrap();
    let r = &f.report;
    assert_eq!(r.end, EndReason::Shutdown, "{r:?}");
    assert_eq!(
        (r.daemon.swaps.accepted, r.daemon.swaps.rejected),
        (1, 1),
        "{:?}",
        r.daemon.swaps
    );
    let why = r.daemon.swaps.last_error.as_deref().unwrap();
    assert!(
        why.contains("controller.onnx") && why.contains("SHA-256"),
        "{why}"
    );
    // Both bundles flew, the second after the first, and the vehicle kept
    // hovering across the swap.
    let first_new = f
        .ticks
        .iter()
        .position(|k| k.model == 1)
        .expect("no tick on the new bundle");
    assert!(f.ticks[..first_new].iter().all(|k| k.model == 0));
    assert!(f.ticks[first_new..].iter().all(|k| k.model == 1));
    let errors = wrenchpilot_sitl::fly::tracking_errors(&f.ticks, &f.truth);
    assert!(
        errors.iter().all(|(_, e)| *e < 0.15),
        "left the hover during the swap: largest error {:.3} m",
        errors.iter().map(|(_, e)| *e).fold(0.0, f64::max)
    );
    std::fs::remove_dir_all(&tmp).ok();
}

/// Wind: gusts of σ 0.15 N horizontally and 0.06 N vertically (4 % and
/// 1.6 % of quad_x's 3.66 N weight, 2 s correlation) the whole flight. The
/// daemon holds the hover within 0.2 m (measured 0.06–0.09 m; the shipped
/// net is a soft position loop: σ 0.5 N pushes it 0.23–0.43 m), and the same
/// flight without wind is closer: the gusts really push.
#[test]
fn quad_holds_its_hover_in_gusts() {
    let calm = go(&options("quad_x", Scenario::Hover));
    let mut o = options("quad_x", Scenario::Hover);
    o.vehicle.faults.gusts = Some(wrenchpilot_sitl::plant::Gusts::new(0.15, 0.06, 3));
    let f = go(&o);
    let r = &f.report;
    eprintln!(
        "gusts: steady-state error {:.3} m, max {:.3} m (calm {:.3} m, max {:.3} m)",
        r.steady_state_error,
        r.tracking_error_max,
        calm.report.steady_state_error,
        calm.report.tracking_error_max
    );
    assert_eq!(r.end, EndReason::Completed, "{r:?}");
    assert!(r.steady_state_error < 0.2, "{r:?}");
    assert!(
        r.tracking_error_max > calm.report.tracking_error_max,
        "the wind did not push: {} vs calm {}",
        r.tracking_error_max,
        calm.report.tracking_error_max
    );
}
