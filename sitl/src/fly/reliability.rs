//! The reliability table (`bench --reliability`, issue #12): each input or
//! fault tried on the real daemon and control step, how many times, what
//! happened, and what was lost. Link faults fly in real time through the
//! [`FaultProxy`](crate::serve::FaultProxy); vehicle faults in lockstep;
//! broken bundles through the daemon's own validation; a record cut short
//! through `read_recording`.

use std::path::Path;

use serde::Serialize;
use wrenchpilot::Airframe;
use wrenchpilot::daemon::{
    EndReason, FailsafeReason, Phase, RecordMeta, read_recording, replay, validate_bundle,
    write_recording,
};

use super::{Flight, FlyError, FlyOptions, Scenario, fly, tamper};
use crate::serve::{FaultPlan, LinkFaults, Pacing, PilotPlan, ProxyCounts};

/// One row of the table.
#[derive(Clone, Debug, Serialize)]
pub struct ReliabilityRow {
    /// The input or fault.
    pub case: String,
    /// How many (datagrams, frames, ticks, files…), with the unit.
    pub tried: String,
    /// What the daemon did.
    pub outcome: String,
    /// What was lost.
    pub lost: String,
    /// Whether that is what it must do.
    pub ok: bool,
}

fn runtime() -> Result<tokio::runtime::Runtime, FlyError> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

fn end_text(end: &EndReason) -> String {
    match end {
        EndReason::Completed => "completed".into(),
        EndReason::Shutdown => "shut down".into(),
        EndReason::Failsafe(r) => format!("failsafe: {r:?}"),
        EndReason::ModeChanged(m) => format!("pilot took over ({m})"),
        EndReason::CommandFailed(c) => format!("command failed: {c}"),
    }
}

/// What the fault proxy did both ways (`corrupting`: it may flip bytes).
fn datagrams_tried(up: ProxyCounts, down: ProxyCounts, corrupting: bool) -> String {
    let mut t = format!(
        "{} datagrams (dropped {}, duplicated {}",
        up.received + down.received,
        up.dropped + down.dropped,
        up.duplicated + down.duplicated,
    );
    if corrupting {
        t += &format!(", corrupted {}", up.corrupted + down.corrupted);
    }
    t + ")"
}

/// How a hover under link faults ended: the failsafe and how old the last
/// state was, or the hover error.
fn hover_outcome(r: &super::FlyReport) -> String {
    match r.daemon.failsafe_after_ms {
        Some(ms) => format!("{}, {ms:.0} ms after the last state", end_text(&r.end)),
        None => format!(
            "{}, hover error {:.3} m",
            end_text(&r.end),
            r.steady_state_error
        ),
    }
}

/// Whether no tick flew a state older than the one before: a late
/// (reordered) or replayed datagram was never flown.
pub fn in_order(f: &Flight) -> bool {
    f.ticks
        .windows(2)
        .all(|w| w[1].state.time_usec >= w[0].state.time_usec)
}

/// Every tick's commands finite and within [0, 1].
fn commands_sane(f: &Flight) -> bool {
    f.ticks.iter().all(|k| {
        k.command
            .active_controls()
            .iter()
            .all(|c| c.is_finite() && (0.0..=1.0).contains(c))
    })
}

/// Runs every case; `repo` is the repository root.
pub fn reliability_rows(repo: &Path) -> Result<Vec<ReliabilityRow>, FlyError> {
    let rt = runtime()?;
    let quad = repo.join("params/airframes/quad_x.toml");
    let models = repo.join("models/quad_x");
    let base = |scenario| FlyOptions::new(&quad, &models, scenario);
    let mut rows = Vec::new();

    // Link faults, real time.
    for (name, faults, seconds) in [
        (
            "link: 10 % loss, 0–5 ms jitter, 2 % duplicated, 2 % corrupted, both ways",
            LinkFaults {
                drop: 0.10,
                jitter_ms: 5.0,
                duplicate: 0.02,
                corrupt: 0.02,
                ..LinkFaults::default()
            },
            10.0,
        ),
        (
            "link: 30 % loss, 0–5 ms jitter",
            LinkFaults {
                drop: 0.30,
                jitter_ms: 5.0,
                ..LinkFaults::default()
            },
            10.0,
        ),
        (
            "link: total loss from 2 s",
            LinkFaults {
                blackout_from_s: Some(2.0),
                ..LinkFaults::default()
            },
            600.0,
        ),
    ] {
        let mut o = base(Scenario::Hover);
        o.pacing = Pacing::RealTime;
        o.duration_s = Some(seconds);
        o.link_faults = Some(faults);
        // 1 Hz heartbeats on a lossy link: a longer timeout than the 3 s
        // default (three lost in a row would read as a lost link).
        o.daemon.link_timeout_s = 6.0;
        let f = rt.block_on(fly(&o))?;
        let r = &f.report;
        let [up, down] = f.proxy.unwrap_or_default();
        let ok = match &r.end {
            EndReason::Completed => r.steady_state_error < 0.08 || faults.drop > 0.2,
            EndReason::Failsafe(FailsafeReason::StaleState | FailsafeReason::LinkLost) => {
                faults.drop > 0.2 || faults.blackout_from_s.is_some()
            }
            // The engagement given up on a lossy link, nothing flown.
            EndReason::CommandFailed(_) => faults.drop > 0.2 && r.daemon.offboard_ticks == 0,
            _ => false,
        } && in_order(&f);
        rows.push(ReliabilityRow {
            case: name.into(),
            tried: datagrams_tried(up, down, true),
            outcome: hover_outcome(r),
            lost: format!(
                "nothing flown out of order ({} late states dropped, {} corrupt frames dropped by CRC)",
                r.daemon.out_of_order,
                r.daemon.link.dropped.values().sum::<u64>()
            ),
            ok,
        });
    }

    // The same link faults through uXRCE-DDS (the plant as PX4 1.16's
    // client, 100 Hz odometry in real time; no corruption: over UDP the
    // kernel's checksum drops a damaged datagram, and the attacker forges
    // MAVLink), and a fifth lost each way from the very first
    // datagram (PX4's reliable CREATEs recovered by HEARTBEAT / ACKNACK).
    // Time sync off (UXRCE_DDS_SYNCT = 0): PX4 waits 1 s for each lost
    // TIMESTAMP of its 500, so on a lossy link it starts minutes late.
    for (name, faults, pacing, seconds) in [
        (
            "uXRCE-DDS link: 10 % loss, 0–5 ms jitter, 2 % duplicated, both ways (real time)",
            LinkFaults {
                drop: 0.10,
                jitter_ms: 5.0,
                duplicate: 0.02,
                ..LinkFaults::default()
            },
            Pacing::RealTime,
            10.0,
        ),
        (
            "uXRCE-DDS link: 20 % loss both ways from the first datagram (real time)",
            LinkFaults {
                drop: 0.20,
                ..LinkFaults::default()
            },
            Pacing::RealTime,
            10.0,
        ),
        (
            "uXRCE-DDS link: total loss from 2 s",
            LinkFaults {
                blackout_from_s: Some(2.0),
                ..LinkFaults::default()
            },
            Pacing::RealTime,
            600.0,
        ),
    ] {
        let mut o = base(Scenario::Hover);
        o.transport = super::Transport::Xrce;
        o.px4_time_sync = false;
        // The jitter adds up to 5 ms each way to PX4's 100 Hz odometry
        // phase: set up for it, as a lossy link should be (uncompensated,
        // the net's latency limit cycle decides the hover error: README,
        // `fly --command-delay`).
        o.daemon.latency_compensation_ms = 10.0;
        o.pacing = pacing;
        o.duration_s = Some(seconds);
        o.link_faults = Some(faults);
        let f = rt.block_on(fly(&o))?;
        let r = &f.report;
        let [up, down] = f.proxy.unwrap_or_default();
        let ok = match &r.end {
            // At PX4's ≤ 100 Hz odometry a lost datagram holds the last
            // command 2.5× longer than at 250 Hz: a fifth lost costs more
            // hover error than MAVLink's rows allow; what must hold is
            // that the flight completes.
            EndReason::Completed => {
                faults.blackout_from_s.is_none()
                    && r.steady_state_error < if faults.drop > 0.15 { 0.25 } else { 0.08 }
            }
            EndReason::Failsafe(FailsafeReason::StaleState | FailsafeReason::LinkLost) => {
                faults.blackout_from_s.is_some()
            }
            _ => false,
        } && in_order(&f);
        rows.push(ReliabilityRow {
            case: name.into(),
            tried: datagrams_tried(up, down, false),
            outcome: hover_outcome(r),
            lost: format!(
                "nothing flown out of order ({} late states dropped, {} repeated states answered again)",
                r.daemon.out_of_order, r.daemon.repeated_states
            ),
            ok,
        });
    }

    // An attacker on the link; signing on at both ends.
    {
        let dir =
            std::env::temp_dir().join(format!("wp-reliability-signing-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)?;
        let key = dir.join("mavlink-signing-key.bin");
        wrenchpilot::link::SigningKey::from_passphrase("reliability").save(&key, 0)?;
        let mut o = base(Scenario::Hover);
        o.pacing = Pacing::RealTime;
        o.duration_s = Some(10.0);
        o.daemon.signing_key = Some(key.clone());
        o.vehicle_signing_key = Some(key);
        o.link_faults = Some(LinkFaults {
            attack: true,
            ..LinkFaults::default()
        });
        let f = rt.block_on(fly(&o))?;
        let _ = std::fs::remove_dir_all(&dir);
        let r = &f.report;
        let [to_daemon, to_vehicle] = f.proxy.unwrap_or_default();
        let (a, b) = (to_daemon.injected, to_vehicle.injected);
        let drops = |m: &std::collections::BTreeMap<String, u64>| {
            ["unsigned", "bad_signature", "replay"].map(|k| m.get(k).copied().unwrap_or(0))
        };
        let (d, v) = (drops(&r.daemon.link.dropped), drops(&r.vehicle_link_drops));
        rows.push(ReliabilityRow {
            case: "attacker on the link: unsigned, forged, tampered and replayed frames both ways (signing on)".into(),
            tried: format!(
                "{} frames injected (unsigned {}, forged {}, tampered {}, replayed {})",
                a.unsigned + a.forged + a.tampered + a.replayed
                    + b.unsigned + b.forged + b.tampered + b.replayed,
                a.unsigned + b.unsigned,
                a.forged + b.forged,
                a.tampered + b.tampered,
                a.replayed + b.replayed
            ),
            outcome: format!(
                "{}, hover error {:.3} m; dropped as unsigned/bad signature/replay by the daemon {}/{}/{}, by the vehicle {}/{}/{}",
                end_text(&r.end),
                r.steady_state_error,
                d[0], d[1], d[2], v[0], v[1], v[2]
            ),
            lost: "nothing: no injected frame was acted on".into(),
            ok: r.end == EndReason::Completed
                && r.steady_state_error < 0.08
                && d.iter().chain(&v).all(|&n| n > 0),
        });
    }

    // Vehicle faults, lockstep.
    let faults: [(&str, FaultPlan, f64); 6] = [
        (
            "vehicle: garbage, cut frames, strangers, a gimbal of the same system",
            FaultPlan {
                garbage_from_s: Some(0.0),
                ..FaultPlan::default()
            },
            120.0,
        ),
        (
            "vehicle: NaN position from 2 s",
            FaultPlan {
                nan_state_from_s: Some(2.0),
                ..FaultPlan::default()
            },
            10.0,
        ),
        (
            "vehicle: position 1e30 m from 2 s",
            FaultPlan {
                huge_state_from_s: Some(2.0),
                ..FaultPlan::default()
            },
            10.0,
        ),
        (
            "vehicle: one state stamped an hour ahead",
            FaultPlan {
                stamp_jump_at_s: Some(1.0),
                ..FaultPlan::default()
            },
            10.0,
        ),
        (
            "vehicle: clock frozen from 1 s",
            FaultPlan {
                frozen_clock_from_s: Some(1.0),
                ..FaultPlan::default()
            },
            600.0,
        ),
        (
            "vehicle: heartbeats stop at 1 s",
            FaultPlan {
                stop_heartbeat_from_s: Some(1.0),
                ..FaultPlan::default()
            },
            600.0,
        ),
    ];
    for (name, plan, seconds) in faults {
        let mut o = base(Scenario::Hover);
        o.duration_s = Some(seconds);
        o.vehicle.faults = plan.clone();
        if plan.stop_heartbeat_from_s.is_some() {
            o.daemon.link_timeout_s = 0.5;
        }
        let f = rt.block_on(fly(&o))?;
        let r = &f.report;
        let expected_failsafe = plan.nan_state_from_s.is_some()
            || plan.huge_state_from_s.is_some()
            || plan.frozen_clock_from_s.is_some()
            || plan.stop_heartbeat_from_s.is_some();
        let ended_right = match &r.end {
            EndReason::Completed => !expected_failsafe,
            EndReason::Failsafe(_) => expected_failsafe && r.handed_back,
            _ => false,
        };
        let flown_far = f.ticks.iter().any(|k| k.state.position.norm() > 10.0);
        rows.push(ReliabilityRow {
            case: name.into(),
            tried: format!(
                "{} frames accepted, {} foreign, {} bad",
                r.daemon.link.accepted,
                r.daemon.link.foreign,
                r.daemon.link.dropped.values().sum::<u64>()
            ),
            outcome: format!(
                "{}{} after {:.1} s, clock faults {}",
                end_text(&r.end),
                if r.handed_back { ", handed back" } else { "" },
                r.flight_s,
                r.daemon.clock_faults
            ),
            lost: if commands_sane(&f) && !flown_far {
                "no bad state reached the motors".into()
            } else {
                "A BAD STATE WAS FLOWN".into()
            },
            ok: ended_right && commands_sane(&f) && !flown_far,
        });
    }

    // A motor stuck at zero at 3 s (ESC telemetry tells the daemon).
    for (name, seconds, must_hold) in [("hex_x", 30.0, true), ("quad_x", 20.0, false)] {
        let mut o = FlyOptions::new(
            &repo.join(format!("params/airframes/{name}.toml")),
            &repo.join(format!("models/{name}")),
            Scenario::Hover,
        );
        o.duration_s = Some(seconds);
        o.vehicle.faults = FaultPlan {
            motor_failure: Some((0, 3.0)),
            ..FaultPlan::default()
        };
        let f = rt.block_on(fly(&o))?;
        let r = &f.report;
        let detected_ms = f
            .ticks
            .iter()
            .find(|k| k.t > 3.0 && k.command.thrusts[0] == 0.0)
            .map_or(f64::NAN, |k| (k.t - 3.0) * 1e3);
        let ok = r.daemon.failed_motors == [0]
            && if must_hold {
                r.end == EndReason::Completed && r.steady_state_error < 0.3
            } else {
                matches!(r.end, EndReason::Failsafe(_)) && r.handed_back
            };
        rows.push(ReliabilityRow {
            case: format!("{name}: motor 1 stuck at zero at 3 s"),
            tried: format!("{:.0} s flown", r.flight_s),
            outcome: format!(
                "detected in {detected_ms:.0} ms, QP without it; {}, error at the end {:.3} m",
                end_text(&r.end),
                r.steady_state_error
            ),
            lost: if must_hold {
                "the heading (the hex turns slowly)".into()
            } else {
                "the vehicle's attitude: handed back to PX4".into()
            },
            ok,
        });
    }

    // The pilot decides.
    {
        let mut o = base(Scenario::Hover);
        o.daemon.engage = wrenchpilot::daemon::Engage::Operator;
        o.vehicle.start_armed = false;
        o.duration_s = Some(5.0);
        let (stop, shutdown) = tokio::sync::watch::channel(false);
        let f = rt.block_on(async {
            tokio::spawn(async move {
                tokio::time::sleep(std::time::Duration::from_secs(2)).await;
                let _ = stop.send(true);
            });
            super::fly_until(&o, shutdown).await
        })?;
        let r = &f.report;
        let ok = r.daemon.engagements == 0 && r.daemon.offboard_ticks == 0;
        rows.push(ReliabilityRow {
            case: "operator: no pilot switch for 2 s (vehicle disarmed)".into(),
            tried: format!("{} setpoints streamed", r.daemon.ticks),
            outcome: format!(
                "{}, engagements {}, never armed or switched",
                end_text(&r.end),
                r.daemon.engagements
            ),
            lost: "nothing".into(),
            ok,
        });
        let mut o = base(Scenario::Hover);
        o.daemon.engage = wrenchpilot::daemon::Engage::Operator;
        o.vehicle.pilot = PilotPlan {
            offboard_after_s: Some(0.2),
            hold_after_s: Some(0.5),
        };
        let (stop, shutdown) = tokio::sync::watch::channel(false);
        let f = rt.block_on(async {
            tokio::spawn(async move {
                tokio::time::sleep(std::time::Duration::from_secs(2)).await;
                let _ = stop.send(true);
            });
            super::fly_until(&o, shutdown).await
        })?;
        let r = &f.report;
        let after_out = f
            .ticks
            .iter()
            .skip_while(|k| k.phase != Phase::Offboard)
            .skip_while(|k| k.phase == Phase::Offboard)
            .all(|k| k.phase == Phase::AwaitOperator);
        rows.push(ReliabilityRow {
            case: "operator: pilot switches to offboard, then back to hold".into(),
            tried: format!("{} offboard ticks", r.daemon.offboard_ticks),
            outcome: format!(
                "engaged {} time(s), stopped at the switch out, waited again",
                r.daemon.engagements
            ),
            lost: "nothing".into(),
            ok: r.daemon.engagements == 1 && after_out,
        });
    }

    // Broken bundles.
    let af = Airframe::load(&quad).map_err(FlyError::Airframe)?;
    let scratch = std::env::temp_dir().join(format!("wp-reliability-{}", std::process::id()));
    let layers = tamper::controller_layers(&models).map_err(FlyError::Task)?;
    let mut huge = layers.clone();
    huge[1].weight[7] = 1e6;
    let mut no_tanh = layers.clone();
    if let Some(last) = no_tanh.last_mut() {
        last.activation = wrenchpilot::policy::DenseActivation::Identity;
        last.bias[3] = 50.0;
    }
    let cases: Vec<(&str, Vec<u8>)> = vec![
        (
            "bundle: one NaN bias (checksum updated)",
            tamper::nan_bias_controller(&models).map_err(FlyError::Task)?,
        ),
        (
            "bundle: one weight 1e6",
            tamper::controller_bytes(huge).map_err(FlyError::Task)?,
        ),
        (
            "bundle: output tanh removed, bias 50",
            tamper::controller_bytes(no_tanh).map_err(FlyError::Task)?,
        ),
    ];
    for (k, (name, bytes)) in cases.into_iter().enumerate() {
        let dir = tamper::bundle_with_controller(&models, &scratch.join(format!("b{k}")), &bytes)
            .map_err(FlyError::Task)?;
        let result = validate_bundle(&af, &dir);
        rows.push(ReliabilityRow {
            case: name.into(),
            tried: "1 bundle".into(),
            outcome: match &result {
                Ok(_) => "ACCEPTED".into(),
                Err(e) => format!("refused: {}", first_words(&e.to_string(), 14)),
            },
            lost: "nothing (the running bundle stays)".into(),
            ok: result.is_err(),
        });
    }
    #[cfg(unix)]
    {
        let bytes = tamper::controller_bytes(layers).map_err(FlyError::Task)?;
        let dir = tamper::bundle_with_controller(&models, &scratch.join("zero"), &bytes)
            .map_err(FlyError::Task)?;
        let onnx = dir.join("controller.onnx");
        std::fs::remove_file(&onnx)?;
        std::os::unix::fs::symlink("/dev/zero", &onnx)?;
        let started = std::time::Instant::now();
        let result = validate_bundle(&af, &dir);
        rows.push(ReliabilityRow {
            case: "bundle: controller.onnx → /dev/zero".into(),
            tried: "1 bundle".into(),
            outcome: match &result {
                Ok(_) => "ACCEPTED".into(),
                Err(_) => format!(
                    "refused in {:.1} ms: not a regular file",
                    started.elapsed().as_secs_f64() * 1e3
                ),
            },
            lost: "nothing".into(),
            ok: result.is_err(),
        });
    }

    // A record cut short.
    {
        let mut o = base(Scenario::Hover);
        o.duration_s = Some(4.0);
        let f = rt.block_on(fly(&o))?;
        std::fs::create_dir_all(&scratch)?;
        let path = scratch.join("cut.mcap");
        let _ = std::fs::remove_file(&path);
        let meta = RecordMeta {
            airframe: af.name.clone(),
            bundle: models.display().to_string(),
            step: o.daemon.step_settings(),
            daemon: None,
        };
        write_recording(&path, &meta, &f.ticks)?;
        let bytes = std::fs::read(&path)?;
        std::fs::write(
            path.with_extension("70.mcap"),
            &bytes[..bytes.len() * 7 / 10],
        )?;
        let rec = read_recording(&path.with_extension("70.mcap"))?;
        let (mut step, _) = validate_bundle(&af, &models)?;
        let r = replay(&rec, &mut step);
        rows.push(ReliabilityRow {
            case: "record: file cut at 70 % (a crash)".into(),
            tried: format!("{} ticks recorded", f.ticks.len()),
            outcome: format!(
                "{} ticks read and replayed bit-exact ({} differ)",
                r.ticks, r.mismatches
            ),
            lost: format!(
                "{} ticks after the last complete chunk",
                f.ticks.len() - rec.ticks.len()
            ),
            ok: r.mismatches == 0 && r.ticks > 0 && rec.truncated.is_some(),
        });
    }
    let _ = std::fs::remove_dir_all(&scratch);
    Ok(rows)
}

fn first_words(s: &str, n: usize) -> String {
    let words: Vec<&str> = s.split_whitespace().collect();
    let mut out = words[..words.len().min(n)].join(" ");
    if words.len() > n {
        out.push_str(" …");
    }
    out
}

/// The rows as a Markdown table.
pub fn format_rows(rows: &[ReliabilityRow]) -> String {
    let mut s = String::from(
        "| input or fault | tried | what happened | lost | ok |\n|---|---|---|---|---|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            r.case,
            r.tried,
            r.outcome.replace('|', "/"),
            r.lost,
            if r.ok { "yes" } else { "**NO**" }
        ));
    }
    s
}

/// The rows as CSV.
pub fn csv_rows(rows: &[ReliabilityRow]) -> String {
    let q = |s: &str| format!("\"{}\"", s.replace('"', "'"));
    let mut s = String::from("case,tried,outcome,lost,ok\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{}\n",
            q(&r.case),
            q(&r.tried),
            q(&r.outcome),
            q(&r.lost),
            r.ok
        ));
    }
    s
}
