//! The serial link end to end: the daemon and the SITL vehicle each open
//! one end of a pseudo-terminal pair (tests/fixtures/pty_bridge.py copies
//! bytes between them, a null-modem cable in software) and fly a lockstep
//! hover over `serial:` addresses (MAVLink) and over `xrce-serial:`
//! (uXRCE-DDS with XRCE's serial framing).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};

use wrenchpilot::Airframe;
use wrenchpilot::daemon::{DaemonConfig, DaemonControl, EndReason, validate_bundle};
use wrenchpilot::link::{LinkAddress, open};
use wrenchpilot_sitl::serve::{Pacing, SimVehicle, VehicleConfig, serve};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The pty bridge and its two ends.
fn bridge() -> (std::process::Child, Vec<String>) {
    let mut bridge = Command::new("python3")
        .arg(root().join("tests/fixtures/pty_bridge.py"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 runs the pty bridge");
    let mut line = String::new();
    BufReader::new(bridge.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let ends: Vec<String> = line.split_whitespace().map(str::to_string).collect();
    assert_eq!(ends.len(), 2, "bridge said `{line}`");
    (bridge, ends)
}

/// A 3 s lockstep hover with the daemon on one end of the pty pair at
/// `scheme:END:921600` and the vehicle on the other, speaking the same.
fn hover_over(scheme: &str) {
    let (mut bridge, ends) = bridge();
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let (step, _) = validate_bundle(&af, &root().join("models/quad_x")).unwrap();
    let config = DaemonConfig {
        link: Some(format!("{scheme}:{}:921600", ends[1])),
        duration_s: Some(3.0),
        stale_periods: 50.0,
        engage: wrenchpilot::daemon::Engage::Auto,
        ..DaemonConfig::default()
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let report = rt.block_on(async {
        let vehicle = SimVehicle::new(&af, VehicleConfig::default()).unwrap();
        let (stop, stop_rx) = tokio::sync::watch::channel(false);
        let task = if scheme == "xrce-serial" {
            let port = wrenchpilot::xrce::XrcePort::serial(
                &ends[0],
                921_600,
                wrenchpilot::xrce::PX4_ADDRESS,
                wrenchpilot::xrce::AGENT_ADDRESS,
            )
            .unwrap();
            tokio::spawn(wrenchpilot_sitl::serve::serve_xrce(
                vehicle,
                Pacing::Lockstep,
                port,
                wrenchpilot_sitl::serve::Px4Client::default(),
                stop_rx,
            ))
        } else {
            let vehicle_end = LinkAddress::Serial {
                device: ends[0].clone(),
                baud: 921_600,
            };
            let (rx, tx, peer) = open(&vehicle_end).await.unwrap();
            tokio::spawn(serve(
                vehicle,
                Pacing::Lockstep,
                rx,
                tx,
                peer,
                None,
                stop_rx,
            ))
        };
        let (_keep, shutdown) = tokio::sync::watch::channel(false);
        let mut ticks = Vec::new();
        let report =
            wrenchpilot::daemon::run(&config, step, DaemonControl::new(shutdown), &mut ticks)
                .await
                .unwrap();
        let _ = stop.send(true);
        let vehicle = task.await.unwrap();
        (report, vehicle.state().position)
    });
    drop(bridge.stdin.take());
    let _ = bridge.wait();
    let (r, p) = report;
    assert_eq!(r.end, EndReason::Completed, "{scheme}: {r:?}");
    assert!(r.handed_back);
    assert!(r.offboard_ticks >= 700, "{scheme}: {r:?}");
    assert!(p.norm() < 0.1, "{scheme}: drifted to {p:?}");
}

#[test]
fn a_hover_over_a_serial_line() {
    hover_over("serial");
}

#[test]
fn a_hover_over_xrce_on_a_serial_line() {
    hover_over("xrce-serial");
}
