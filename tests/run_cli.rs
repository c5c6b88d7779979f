//! `wrenchpilot run` as a process against the SITL vehicle (in this test's
//! process) over loopback UDP: engagement by the pilot (the default) and
//! by the daemon, a timed flight, SIGTERM mid-flight handing control back
//! before the process exits, and the exit status of a failsafe.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use wrenchpilot::Airframe;
use wrenchpilot::link::{Peer, Px4Mode, udp_halves};
use wrenchpilot_sitl::fly::free_loopback;
use wrenchpilot_sitl::serve::{FaultPlan, Pacing, PilotPlan, SimVehicle, VehicleConfig, serve};

/// What a `wrenchpilot run` process did.
struct Outcome {
    /// Its exit status (`None`: killed by a signal).
    code: Option<i32>,
    stdout: String,
    vehicle: SimVehicle,
}

/// A vehicle whose pilot switches to offboard 0.3 s into the setpoint
/// stream.
fn piloted() -> VehicleConfig {
    VehicleConfig {
        pilot: PilotPlan {
            offboard_after_s: Some(0.3),
            hold_after_s: None,
        },
        ..VehicleConfig::default()
    }
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// When [`flight_until`] sends a signal.
enum Until {
    /// This long after the previous one (or the start).
    After(Duration),
    /// Once the daemon's log shows this text (at most [`LOG_DEADLINE`]).
    Logged(&'static str),
}

/// How long a [`Until::Logged`] line may take.
const LOG_DEADLINE: Duration = Duration::from_secs(120);

/// Starts the vehicle, then the daemon process with `extra` flags; sends
/// each signal after its wait.
fn flight(vehicle: VehicleConfig, extra: &[&str], signals: &[(Duration, &str)]) -> Outcome {
    let signals: Vec<_> = signals
        .iter()
        .map(|(wait, signal)| (Until::After(*wait), *signal))
        .collect();
    flight_until(vehicle, extra, &signals)
}

/// [`flight`], each signal sent when its [`Until`] says.
fn flight_until(vehicle: VehicleConfig, extra: &[&str], signals: &[(Until, &str)]) -> Outcome {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let addr = free_loopback().unwrap();
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let vehicle = SimVehicle::new(&af, vehicle).unwrap();
    let (stop, stop_rx) = tokio::sync::watch::channel(false);
    let socket = rt
        .block_on(tokio::net::UdpSocket::bind("127.0.0.1:0"))
        .unwrap();
    let (rx, tx, peer) = udp_halves(Arc::new(socket), Some(Peer::Udp(addr)));
    let task = rt.spawn(serve(
        vehicle,
        Pacing::Lockstep,
        rx,
        tx,
        peer,
        None,
        stop_rx,
    ));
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
    let mut child = Command::new(env!("CARGO_BIN_EXE_wrenchpilot"))
        .args(&args)
        .current_dir(root())
        // Info lines too: a signal may wait for one.
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The log, read as it comes (a signal may wait for a line of it).
    let log = Arc::new(std::sync::Mutex::new(String::new()));
    let reader = {
        let log = log.clone();
        let mut stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            let mut chunk = [0u8; 4096];
            while let Ok(n) = std::io::Read::read(&mut stderr, &mut chunk) {
                if n == 0 {
                    break;
                }
                log.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&chunk[..n]));
            }
        })
    };
    for (until, signal) in signals {
        match until {
            Until::After(wait) => std::thread::sleep(*wait),
            Until::Logged(text) => {
                let start = std::time::Instant::now();
                while !log.lock().unwrap().contains(text) {
                    assert!(
                        start.elapsed() < LOG_DEADLINE,
                        "`{text}` not logged within {LOG_DEADLINE:?}:\n{}",
                        log.lock().unwrap()
                    );
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        }
        let ok = Command::new("kill")
            .args([&format!("-{signal}"), &child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok);
    }
    let out = child.wait_with_output().unwrap();
    reader.join().unwrap();
    std::fs::remove_file(&config).ok();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    if !out.status.success() {
        eprintln!("{}", log.lock().unwrap());
    }
    let _ = stop.send(true);
    let vehicle = rt.block_on(task).unwrap();
    Outcome {
        code: out.status.code(),
        stdout,
        vehicle,
    }
}

fn json(o: &Outcome) -> serde_json::Value {
    serde_json::from_str(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", o.stdout))
}

#[test]
fn a_timed_flight_engaged_by_the_pilot_completes_and_hands_back() {
    let o = flight(
        piloted(),
        &["--duration", "5", "--setpoint", "0.5,-0.5,0.2"],
        &[],
    );
    assert_eq!(o.code, Some(0), "{}", o.stdout);
    let v = json(&o);
    let vehicle = o.vehicle;
    assert_eq!(v["end"]["kind"], "completed", "{v}");
    assert_eq!(v["handed_back"], true);
    assert_eq!(v["engagements"], 1, "{v}");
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
    // In control, SIGHUP: the bundle is validated again and swapped in.
    // The validation runs at nice 19 (never before a tick): on a loaded
    // machine with a debug build it takes seconds, so each signal waits
    // for what it follows to be logged, not for a time.
    let o = flight_until(
        VehicleConfig::default(),
        &["--duration", "100000", "--engage", "auto"],
        &[
            (Until::Logged("offboard engaged"), "HUP"),
            (Until::Logged("model swapped in"), "TERM"),
        ],
    );
    assert_eq!(o.code, Some(0), "{}", o.stdout);
    let v = json(&o);
    assert_eq!(v["end"]["kind"], "shutdown", "{v}");
    assert_eq!(v["handed_back"], true, "{v}");
    assert_eq!(v["swaps"]["accepted"], 1, "{v}");
    assert_eq!(o.vehicle.mode(), Px4Mode::Hold);
}

#[test]
fn by_default_the_daemon_never_arms_nor_takes_control_by_itself() {
    // A disarmed vehicle and no pilot: the daemon streams and waits.
    let o = flight(
        VehicleConfig {
            start_armed: false,
            ..VehicleConfig::default()
        },
        &["--duration", "5"],
        &[(Duration::from_millis(2500), "TERM")],
    );
    assert_eq!(o.code, Some(0), "{}", o.stdout);
    let v = json(&o);
    assert_eq!(v["end"]["kind"], "shutdown", "{v}");
    assert_eq!(v["engagements"], 0, "{v}");
    assert_eq!(v["offboard_ticks"], 0, "{v}");
    assert!(v["ticks"].as_u64().unwrap() > 0, "it streamed: {v}");
    assert!(!o.vehicle.armed());
    assert_eq!(o.vehicle.mode(), Px4Mode::Hold);
    assert!(o.vehicle.offboard_time().is_none());
}

#[test]
fn when_the_pilot_takes_over_the_daemon_stops_and_waits_for_the_next_switch() {
    let o = flight(
        VehicleConfig {
            pilot: PilotPlan {
                offboard_after_s: Some(0.3),
                hold_after_s: Some(0.7),
            },
            ..VehicleConfig::default()
        },
        &[],
        &[(Duration::from_millis(2500), "TERM")],
    );
    assert_eq!(o.code, Some(0), "{}", o.stdout);
    let v = json(&o);
    assert_eq!(v["end"]["kind"], "shutdown", "{v}");
    assert_eq!(v["engagements"], 1, "{v}");
    assert!(v["offboard_ticks"].as_u64().unwrap() > 0, "{v}");
    // The pilot's hold, not a hand-back the daemon asked for.
    assert_eq!(v["handed_back"], false, "{v}");
    assert_eq!(o.vehicle.mode(), Px4Mode::Hold);
}

#[test]
fn a_failsafe_exits_with_status_3_which_the_systemd_unit_does_not_restart() {
    let o = flight(
        VehicleConfig {
            faults: FaultPlan {
                stop_state_from_s: Some(1.0),
                ..FaultPlan::default()
            },
            ..piloted()
        },
        &["--duration", "10"],
        &[],
    );
    let v = json(&o);
    assert_eq!(v["end"]["kind"], "failsafe", "{v}");
    assert_eq!(o.code, Some(3), "{v}");
    let unit = std::fs::read_to_string(root().join("deploy/wrenchpilot.service")).unwrap();
    assert!(
        unit.lines()
            .any(|l| l.trim() == "RestartPreventExitStatus=3"),
        "deploy/wrenchpilot.service must not restart after a failsafe"
    );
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

#[test]
fn a_set_point_too_far_is_refused_and_an_absurd_one_is_a_settings_error() {
    let o = flight(
        VehicleConfig::default(),
        &[
            "--duration",
            "5",
            "--setpoint",
            "10,0,0",
            "--engage",
            "auto",
        ],
        &[],
    );
    let v = json(&o);
    assert_eq!(o.code, Some(3), "{v}");
    assert_eq!(v["end"]["kind"], "failsafe", "{v}");
    assert!(
        v["end"]["detail"]["setpoint_too_far"].as_f64().unwrap() > 9.9,
        "{v}"
    );
    assert_eq!(v["offboard_ticks"], 0, "{v}");
    assert!(o.vehicle.offboard_time().is_none(), "never in offboard");

    let out = Command::new(env!("CARGO_BIN_EXE_wrenchpilot"))
        .args([
            "run",
            "--airframe",
            "params/airframes/quad_x.toml",
            "--models",
            "models/quad_x",
            "--link",
            "udpin:127.0.0.1:1",
            "--setpoint",
            "1e6,0,0",
        ])
        .current_dir(root())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("`setpoint`") && e.contains("1000000"), "{e}");
}

#[test]
fn a_killed_daemon_leaves_a_record_readable_up_to_its_last_chunk() {
    let dir = std::env::temp_dir().join(format!("wp-run-kill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let dir_arg = dir.display().to_string();
    // A directory: the daemon makes a new file in it.
    let o = flight(
        piloted(),
        &["--record", &dir_arg],
        &[(Duration::from_millis(2500), "KILL")],
    );
    assert_eq!(o.code, None, "killed by the signal");
    let files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let name = files[0].file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.starts_with("flight-") && name.ends_with(".mcap"),
        "{name}"
    );
    let rec = wrenchpilot::daemon::read_recording(&files[0]).unwrap();
    assert!(rec.truncated.is_some(), "no footer after SIGKILL");
    assert!(rec.ticks.len() > 100, "{} ticks salvaged", rec.ticks.len());
}

#[test]
fn a_vehicle_left_in_offboard_by_a_previous_run_is_not_taken_over() {
    // As after a daemon restart mid-flight: the vehicle is still in
    // offboard. The new daemon must not stream into it (the vehicle would
    // fly its setpoints unengaged); only a switch out and back in engages.
    let o = flight(
        VehicleConfig {
            start_offboard: true,
            // A long COM_OF_LOSS_T: still in offboard when the daemon is up.
            offboard_timeout_s: 30.0,
            ..VehicleConfig::default()
        },
        &[],
        &[(Duration::from_millis(2500), "TERM")],
    );
    assert_eq!(o.code, Some(0), "{}", o.stdout);
    let v = json(&o);
    assert_eq!(v["engagements"], 0, "{v}");
    assert_eq!(v["offboard_ticks"], 0, "{v}");
    assert_eq!(
        v["ticks"],
        0,
        "streamed into an offboard vehicle ({:?}): {v}",
        o.vehicle.mode()
    );
    assert!(v["envelope_holds"].as_u64().unwrap() > 0, "{v}");
}
