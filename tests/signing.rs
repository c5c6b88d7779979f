//! MAVLink 2 signing on the flight path (issue #12): an attacker on the
//! link between the daemon and the vehicle injects unsigned, forged,
//! tampered and replayed frames both ways during a flight. With signing on
//! it changes nothing and every frame is counted; without signing the same
//! attacker takes the flight away (so the attack is a real one).

use std::path::{Path, PathBuf};

use wrenchpilot::daemon::{EndReason, RunError};
use wrenchpilot_sitl::fly::{FlyError, FlyOptions, Scenario, fly_blocking as go};
use wrenchpilot_sitl::serve::{LinkFaults, Pacing};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn key_file(name: &str, passphrase: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("wp-signing-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("mavlink-signing-key.bin");
    let key = wrenchpilot::link::SigningKey::from_passphrase(passphrase);
    key.save(&path, 0).unwrap();
    assert_eq!(wrenchpilot::link::SigningKey::load(&path).unwrap().0, key);
    path
}

fn options(daemon_key: Option<&Path>, vehicle_key: Option<&Path>, attack: bool) -> FlyOptions {
    let mut o = FlyOptions::new(
        &root().join("params/airframes/quad_x.toml"),
        &root().join("models/quad_x"),
        Scenario::Hover,
    );
    o.pacing = Pacing::RealTime;
    o.duration_s = Some(4.0);
    o.daemon.deadline_misses = 1_000_000;
    o.daemon.signing_key = daemon_key.map(Path::to_path_buf);
    o.vehicle_signing_key = vehicle_key.map(Path::to_path_buf);
    o.link_faults = Some(LinkFaults {
        attack,
        ..LinkFaults::default()
    });
    o
}

#[test]
fn an_attacker_on_the_link_changes_nothing_when_both_ends_sign() {
    let key = key_file("attack", "the vehicle's key");
    let f = go(&options(Some(&key), Some(&key), true)).unwrap_or_else(|e| panic!("{e}"));
    let r = &f.report;
    assert_eq!(r.end, EndReason::Completed, "{r:?}");
    assert!(r.handed_back, "{r:?}");
    assert!(r.steady_state_error < 0.08, "{r:?}");
    let [to_daemon, to_vehicle] = f.proxy.unwrap();
    let (d, v) = (&r.daemon.link.dropped, &r.vehicle_link_drops);
    let count =
        |m: &std::collections::BTreeMap<String, u64>, k: &str| m.get(k).copied().unwrap_or(0);
    eprintln!(
        "hover error {:.3} m; injected to the daemon {to_daemon:?}, to the vehicle {to_vehicle:?}; dropped by the daemon {d:?}, by the vehicle {v:?}",
        r.steady_state_error
    );
    // Batches every 50 ms for about 4 s both ways.
    assert!(to_daemon.injected.unsigned > 40, "{to_daemon:?}");
    assert!(to_vehicle.injected.unsigned > 40, "{to_vehicle:?}");
    // Every injected frame that arrived was dropped for what it was
    // (frames queued when an end stopped listening are the difference).
    for (name, dropped, injected) in [
        (
            "unsigned",
            count(d, "unsigned"),
            to_daemon.injected.unsigned,
        ),
        (
            "bad_signature",
            count(d, "bad_signature"),
            to_daemon.injected.forged + to_daemon.injected.tampered,
        ),
        ("replay", count(d, "replay"), to_daemon.injected.replayed),
        (
            "unsigned",
            count(v, "unsigned"),
            to_vehicle.injected.unsigned,
        ),
        (
            "bad_signature",
            count(v, "bad_signature"),
            to_vehicle.injected.forged + to_vehicle.injected.tampered,
        ),
        ("replay", count(v, "replay"), to_vehicle.injected.replayed),
    ] {
        assert!(
            dropped <= injected && dropped * 10 >= injected * 8,
            "{name}: {dropped} dropped of {injected} injected; daemon {d:?}, vehicle {v:?}"
        );
    }
}

#[test]
fn without_signing_the_same_attacker_takes_the_flight_away() {
    let f = go(&options(None, None, true)).unwrap_or_else(|e| panic!("{e}"));
    let r = &f.report;
    // The spoofed disarm, hold and zero setpoints reach the vehicle; the
    // spoofed heartbeat and odometry reach the daemon.
    assert_ne!(r.end, EndReason::Completed, "{r:?}");
}

#[test]
fn a_signing_daemon_does_not_lock_onto_an_unsigned_or_wrongly_keyed_vehicle() {
    let key = key_file("lock", "the vehicle's key");
    let other = key_file("other", "somebody else's key");
    for vehicle_key in [None, Some(other.as_path())] {
        let mut o = options(Some(&key), vehicle_key, false);
        o.daemon.wait_vehicle_s = 1.5;
        match go(&o) {
            Err(FlyError::Daemon(RunError::NoVehicle { .. })) => {}
            Err(e) => panic!("{vehicle_key:?}: {e}"),
            Ok(f) => panic!("{vehicle_key:?}: flew {:?}", f.report.end),
        }
    }
}
