//! `wrenchpilot run` as a process against the SITL vehicle (in this test's
//! process) over loopback UDP: a timed flight, and SIGTERM mid-flight
//! handing control back before the process exits.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use wrenchpilot::Airframe;
use wrenchpilot::link::{Peer, Px4Mode, udp_halves};
use wrenchpilot_sitl::fly::free_loopback;
use wrenchpilot_sitl::serve::{Pacing, SimVehicle, VehicleConfig, serve};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Starts the vehicle, then the daemon process with `extra` flags; on
/// `signal_after`, sends SIGTERM. Returns (exit success, stdout, vehicle).
fn flight(extra: &[&str], signals: &[(Duration, &str)]) -> (bool, String, SimVehicle) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let addr = free_loopback().unwrap();
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let vehicle = SimVehicle::new(&af, VehicleConfig::default()).unwrap();
    let (stop, stop_rx) = tokio::sync::watch::channel(false);
    let socket = rt
        .block_on(tokio::net::UdpSocket::bind("127.0.0.1:0"))
        .unwrap();
    let (rx, tx, peer) = udp_halves(Arc::new(socket), Some(Peer::Udp(addr)));
    let task = rt.spawn(serve(vehicle, Pacing::Lockstep, rx, tx, peer, stop_rx));
    let link = format!("udpin:{addr}");
    // The shipped settings, with staleness widened as `fly` does in
    // lockstep (LOCKSTEP_STALE_S): the vehicle waits for each setpoint, and
    // a loaded CI machine has descheduled a process for longer than the
    // three periods (12 ms) the real-time default allows.
    let shipped_path = root().join("params/daemon.toml");
    let rate = wrenchpilot::daemon::DaemonConfig::load(&shipped_path)
        .unwrap()
        .rate_hz;
    let shipped = std::fs::read_to_string(&shipped_path).unwrap();
    let stale = format!(
        "stale_periods = {}",
        wrenchpilot_sitl::fly::LOCKSTEP_STALE_S * rate
    );
    let settings: String = shipped
        .lines()
        .map(|l| {
            if l.starts_with("stale_periods") {
                stale.as_str()
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert!(
        settings.contains(&stale),
        "params/daemon.toml has no stale_periods"
    );
    let config = std::env::temp_dir()
        .join(format!("wrenchpilot-run-cli-{}-{addr}.toml", std::process::id()).replace(':', "_"));
    std::fs::write(&config, settings).unwrap();
    let config_arg = config.display().to_string();
    let mut args = vec![
        "run",
        "--config",
        &config_arg,
        "--airframe",
        "params/airframes/quad_x.toml",
        "--models",
        "models/quad_x",
        "--link",
        &link,
        "--json",
    ];
    args.extend_from_slice(extra);
    let child = Command::new(env!("CARGO_BIN_EXE_wrenchpilot"))
        .args(&args)
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    for (wait, signal) in signals {
        std::thread::sleep(*wait);
        let ok = Command::new("kill")
            .args([&format!("-{signal}"), &child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok);
    }
    let out = child.wait_with_output().unwrap();
    std::fs::remove_file(&config).ok();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    if !out.status.success() {
        eprintln!("{}", String::from_utf8_lossy(&out.stderr));
    }
    let _ = stop.send(true);
    let vehicle = rt.block_on(task).unwrap();
    (out.status.success(), stdout, vehicle)
}

#[test]
fn a_timed_flight_completes_and_hands_back() {
    let (ok, stdout, vehicle) = flight(&["--duration", "5", "--setpoint", "0.5,-0.5,0.2"], &[]);
    assert!(ok, "{stdout}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["end"]["kind"], "completed", "{v}");
    assert_eq!(v["handed_back"], true);
    assert!(v["offboard_ticks"].as_u64().unwrap() >= 1200, "{v}");
    assert_eq!(vehicle.mode(), Px4Mode::Hold);
    let p = vehicle.state().position;
    assert!(
        (p - nalgebra::Vector3::new(0.5, -0.5, 0.2)).norm() < 0.15,
        "{p:?}"
    );
}

#[test]
fn sighup_swaps_the_bundle_and_sigterm_hands_control_back_before_exiting() {
    // SIGHUP first: the bundle is validated again and swapped in.
    let (ok, stdout, vehicle) = flight(
        &["--duration", "100000"],
        &[
            (Duration::from_millis(1000), "HUP"),
            (Duration::from_millis(800), "TERM"),
        ],
    );
    assert!(ok, "{stdout}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["end"]["kind"], "shutdown", "{v}");
    assert_eq!(v["handed_back"], true);
    assert_eq!(v["swaps"]["accepted"], 1, "{v}");
    assert_eq!(vehicle.mode(), Px4Mode::Hold);
}

#[test]
fn a_bad_bundle_is_refused_before_the_link_opens() {
    let out = Command::new(env!("CARGO_BIN_EXE_wrenchpilot"))
        .args([
            "run",
            "--airframe",
            "params/airframes/hex_x.toml",
            "--models",
            "models/quad_x",
            "--link",
            "udpin:127.0.0.1:1",
        ])
        .current_dir(root())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("made for airframe `quad_x`, not `hex_x`"), "{e}");
}
