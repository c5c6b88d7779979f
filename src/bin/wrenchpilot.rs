//! `wrenchpilot`: the companion-computer command line.

use std::path::PathBuf;
use std::process::ExitCode;

use std::io::Write as _;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use wrenchpilot::Airframe;
use wrenchpilot::allocation::{AllocationProblem, Allocator, Method, allocator};
use wrenchpilot::check::AirframeReport;
use wrenchpilot::daemon::{
    DaemonConfig, DaemonControl, EndReason, McapRecorder, ModelSwap, NoSink, RecordMeta,
    read_recording, record_file, replay_supervisor, replay_with, validate_bundle,
    validate_bundle_for,
};
use wrenchpilot::policy::{AllocationKind, NetAllocator};
use wrenchpilot::wrench::Wrench;

#[derive(Parser)]
#[command(
    name = "wrenchpilot",
    version,
    about = "Physics-aware neural flight control for multirotors of any rotor layout"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate an airframe and print its mass, inertia, effectiveness matrix,
    /// hover thrust, thrust-to-weight, rank and PCA box. Exit 1 if it is bad or
    /// cannot fly.
    Check {
        /// Airframe file (params/airframes/NAME.toml).
        #[arg(long)]
        airframe: PathBuf,
        /// Also validate this model bundle for the airframe, as the daemon
        /// does before flying it or swapping it in (checksums, airframe,
        /// shapes, finite commands on probe states, allocation residual
        /// against the QP on probe wrenches).
        #[arg(long)]
        models: Option<PathBuf>,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// The companion daemon: fly a model bundle on a vehicle over MAVLink
    /// until the duration ends or SIGINT/SIGTERM, then hand control back to
    /// the autopilot (AUTO.LOITER). Prints the run report.
    Run(RunArgs),
    /// Replay a flight record (MCAP, from `run --record` or `fly --record`)
    /// through the bundle and check that every setpoint comes out
    /// identical, and re-drive the flight supervisor from the record's
    /// journal and check that it does what it did. Exit 1 on any
    /// difference.
    Replay {
        /// The MCAP file.
        #[arg(long)]
        record: PathBuf,
        /// Airframe file.
        #[arg(long)]
        airframe: PathBuf,
        /// The bundle that flew it.
        #[arg(long)]
        models: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Allocate a body wrench to per-rotor thrusts.
    Allocate {
        /// Airframe file.
        #[arg(long)]
        airframe: PathBuf,
        /// Body-frame wrench FX,FY,FZ,TX,TY,TZ in N and N·m (FLU).
        #[arg(long, allow_hyphen_values = true)]
        wrench: String,
        /// qp (clarabel, bounded), qp-unbounded, qp-active-set (fast path),
        /// pinv, net (a trained allocation net; needs --models).
        #[arg(long, default_value = "qp")]
        method: Method,
        /// Model directory with allocation.{onnx,toml} (and the
        /// `_constrained` pair), for `--method net`.
        #[arg(long)]
        models: Option<PathBuf>,
        /// With `--method net`: the constrained net.
        #[arg(long)]
        constrained: bool,
        /// Print JSON: {"method", "thrusts", "achieved", "residual"}.
        #[arg(long)]
        json: bool,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// Settings file (params/daemon.toml); the flags below override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Airframe file.
    #[arg(long)]
    airframe: Option<PathBuf>,
    /// Model bundle directory.
    #[arg(long)]
    models: Option<PathBuf>,
    /// udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE:BAUD (MAVLink),
    /// or xrce-udp:HOST:PORT / xrce-serial:DEVICE:BAUD (uXRCE-DDS: the
    /// agent PX4 ≥ 1.15 connects to).
    #[arg(long)]
    link: Option<String>,
    /// Control rate, Hz.
    #[arg(long, value_parser = wrenchpilot::arg_range::real(1.0, 2000.0))]
    rate: Option<f64>,
    /// Set-point X,Y,Z, m, ENU local frame (default: hold where offboard
    /// begins).
    #[arg(long, allow_hyphen_values = true)]
    setpoint: Option<String>,
    /// hover | lissajous.
    #[arg(long)]
    trajectory: Option<wrenchpilot::daemon::Trajectory>,
    /// Hand back after this many seconds in offboard.
    #[arg(long, value_parser = wrenchpilot::arg_range::real(0.001, 1e6))]
    duration: Option<f64>,
    /// Who puts the vehicle into offboard: `operator` (default: the pilot
    /// or ground station switches the armed vehicle into offboard; the
    /// daemon never arms and never takes control by itself) or `auto` (the
    /// daemon arms and switches to offboard: SITL only).
    #[arg(long)]
    engage: Option<wrenchpilot::daemon::Engage>,
    /// Record every tick to this MCAP file (open it in Foxglove; replay it
    /// with `wrenchpilot replay`).
    #[arg(long)]
    record: Option<PathBuf>,
    /// MAVLink 2 signing key file (PX4's mavlink-signing-key.bin, 32 raw
    /// bytes, or 64 hex digits; mode 0600): sign every frame, drop every
    /// frame that is unsigned, wrongly signed or replayed.
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// Signing timestamp file (default: the key's path + `.timestamp`).
    #[arg(long)]
    signing_timestamp: Option<PathBuf>,
    /// uXRCE-DDS links: fly only the PX4 whose topics are under namespace
    /// NS (its `uxrce_dds_client -n NS`: `rt/NS/fmu/…`); unset, any.
    #[arg(long, value_name = "NS")]
    namespace: Option<String>,
    /// Watch the bundle's bundle.toml and swap the bundle in (after full
    /// validation) whenever it changes. SIGHUP always does the same.
    #[arg(long)]
    watch: bool,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes on one line.
fn one_line(e: &anyhow::Error) -> String {
    wrenchpilot::error_line(e)
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Run(args) => run_daemon(args),
        Command::Replay {
            record,
            airframe,
            models,
            json,
        } => {
            let af = Airframe::load(&airframe)?;
            let recording = read_recording(&record)?;
            let (mut step, _) = validate_bundle(&af, &models)?;
            // The supervisor's replay builds each step as the flight did
            // (with what the recorded settings learn on it); the ticks'
            // replay feeds the recorded references and needs none of that.
            let config = recording.meta.daemon.clone().unwrap_or_default();
            let load = |bundle: &str| {
                validate_bundle_for(&af, std::path::Path::new(bundle), &config)
                    .map(|(s, _)| s)
                    .map_err(|e| e.to_string())
            };
            let mut r = replay_with(&recording, &mut step, |_, bundle| {
                validate_bundle(&af, std::path::Path::new(bundle))
                    .map(|(s, _)| s)
                    .map_err(|e| e.to_string())
            });
            if recording.meta.daemon.is_some() && !recording.journal.is_empty() {
                let (first, _) = validate_bundle_for(&af, &models, &config)?;
                r.supervisor = replay_supervisor(&recording, first, load);
            }
            if json {
                wrenchpilot::outln!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                wrenchpilot::outln!(
                    "{}: {} ticks replayed with {} bundle(s), {} differ (largest control difference {:.3e}){}{}",
                    record.display(),
                    r.ticks,
                    1 + recording.models.len(),
                    r.mismatches,
                    r.max_control_diff,
                    if r.after_swap > 0 {
                        format!(
                            ", {} after a model swap NOT replayed: {}",
                            r.after_swap,
                            r.bundle_errors.join("; ")
                        )
                    } else {
                        String::new()
                    },
                    match &r.truncated {
                        Some(why) => format!(" (the record ends early, cut short: {why})"),
                        None => String::new(),
                    }
                );
                match &r.supervisor {
                    Some(sr) => wrenchpilot::outln!(
                        "supervisor: {} inputs re-driven, {} differ{}{}{}",
                        sr.inputs,
                        sr.mismatches,
                        sr.end.as_ref().map_or(String::new(), |e| format!(
                            "; the replayed run ended: {e:?}"
                        )),
                        sr.first_mismatch
                            .as_ref()
                            .map_or(String::new(), |m| format!("; first: {m}")),
                        sr.stopped
                            .as_ref()
                            .map_or(String::new(), |m| format!(" (stopped: {m})")),
                    ),
                    None => wrenchpilot::outln!(
                        "supervisor: the record has no journal (recorded before it existed, or from ticks kept in memory)"
                    ),
                }
            }
            let supervisor_ok = r
                .supervisor
                .as_ref()
                .is_none_or(|s| s.mismatches == 0 && s.stopped.is_none());
            Ok(
                if r.mismatches == 0 && r.ticks > 0 && r.after_swap == 0 && supervisor_ok {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::FAILURE
                },
            )
        }
        Command::Check {
            airframe,
            models: Some(models),
            json,
        } => {
            let af = Airframe::load(&airframe)?;
            let (_, check) = validate_bundle(&af, &models)?;
            if json {
                wrenchpilot::outln!("{}", serde_json::to_string_pretty(&check)?);
            } else {
                wrenchpilot::outln!(
                    "bundle {} for {} ({} allocation): OK\n  {} probe states flown through the step: all commands finite in [0, 1]\n  {} admissible probe wrenches: residual max {:.2e} (bound {:.2e}, {:.1}% over), largest thrust gap to the QP {:.1}% of range",
                    check.dir.display(),
                    check.airframe,
                    check.allocation_kind,
                    check.probe_states,
                    check.probe_wrenches,
                    check.residual_max,
                    check.residual_bound,
                    100.0 * check.over_bound,
                    100.0 * check.thrust_gap_max
                );
                for (flights, what) in [
                    (&check.probe_flights, ""),
                    (&check.decoupled_probe_flights, ", height decoupled"),
                ] {
                    let worst = |f: fn(&wrenchpilot::daemon::ProbeFlight) -> f64| {
                        flights.iter().map(f).fold(0.0, f64::max)
                    };
                    wrenchpilot::outln!(
                        "  {} closed-loop probe flights of {} s (8 headings, 0.4 m off, 10° tilt{what}): worst final error {:.3} m (bound {}), final speed {:.3} m/s (bound {}), excursion {:.3} m (bound {})",
                        flights.len(),
                        wrenchpilot::daemon::PROBE_FLIGHT_S,
                        worst(|f| f.final_error_m),
                        wrenchpilot::daemon::PROBE_SETTLED_M,
                        worst(|f| f.final_speed),
                        wrenchpilot::daemon::PROBE_SETTLED_SPEED,
                        worst(|f| f.max_error_m),
                        wrenchpilot::daemon::PROBE_MAX_EXCURSION_M
                    );
                }
                let r = &check.resting;
                wrenchpilot::outln!(
                    "  at rest on the set-point (noise-free, no integral action): collective {:.3} N = {:.1} % of hover {:.3} N, yaw torque {:+.2e} N·m; settles {:+.1}° off the heading it is told to hold",
                    r.collective_n,
                    100.0 * r.collective_ratio,
                    r.hover_n,
                    r.torque_nm[2],
                    r.heading_offset_deg
                );
                match &check.vertical_law {
                    Some(l) => wrenchpilot::outln!(
                        "  vertical law (flown by the height decoupling): k_p {:.2} /s², k_d {:.2} /s, vertical force {:.3}–{:.3} N (weight {:.3} N)",
                        l.k_p,
                        l.k_d,
                        l.force_min,
                        l.force_max,
                        l.mass * wrenchpilot::airframe::GRAVITY
                    ),
                    None => wrenchpilot::outln!(
                        "  vertical law: none identified (the net does not climb for a height deficit or damp a climb): the height decoupling flies the net's own collective"
                    ),
                }
                let gains = wrenchpilot::daemon::PREVIEW_REPORT_HZ
                    .iter()
                    .zip(check.tracking_preview_gain)
                    .map(|(hz, g)| format!("{g:.2} at {hz} Hz"))
                    .collect::<Vec<_>>()
                    .join(", ");
                wrenchpilot::outln!(
                    "  tracking preview: {}; asks the trajectory's acceleration times {gains}",
                    if check.tracking_preview {
                        "identified from the closed loop"
                    } else {
                        "not identified (the feed-forward leads each axis by its tilt lag)"
                    }
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Check {
            airframe,
            models: None,
            json,
        } => {
            let af = Airframe::load(&airframe)?;
            let report = AirframeReport::of(&af)
                .with_context(|| format!("{}: analysing the airframe", airframe.display()))?;
            if json {
                wrenchpilot::outln!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                write!(std::io::stdout().lock(), "{}", report.to_text())
                    .context("writing to stdout")?;
            }
            if report.flyable {
                Ok(ExitCode::SUCCESS)
            } else {
                eprintln!(
                    "error: {}: airframe cannot fly: {}",
                    airframe.display(),
                    report.problems.join("; ")
                );
                Ok(ExitCode::FAILURE)
            }
        }
        Command::Allocate {
            airframe,
            wrench,
            method,
            models,
            constrained,
            json,
        } => {
            let af = Airframe::load(&airframe)?;
            let w = parse_wrench(&wrench)?;
            let mut alloc: Box<dyn Allocator> = match (method, models) {
                (Method::Net, Some(dir)) => {
                    let kind = if constrained {
                        AllocationKind::Constrained
                    } else {
                        AllocationKind::Unconstrained
                    };
                    Box::new(NetAllocator::load(&dir, kind, &af)?)
                }
                (Method::Net, None) => bail!("--method net needs --models DIR"),
                (other, Some(_)) => bail!("--models is only used with --method net, not {other}"),
                (other, None) => allocator(other, AllocationProblem::from_airframe(&af))?,
            };
            let a = alloc.allocate(&w)?;
            if json {
                let out = serde_json::json!({
                    "method": method.name(),
                    "thrusts": a.thrusts,
                    "achieved": a.achieved.to_array(),
                    "residual": a.unallocated.to_array(),
                });
                wrenchpilot::outln!("{out}");
            } else {
                wrenchpilot::outln!("method    {method}");
                wrenchpilot::outln!("thrusts   {:?} N", a.thrusts);
                wrenchpilot::outln!("achieved  {:?}", a.achieved.to_array());
                wrenchpilot::outln!("residual  {:?}", a.unallocated.to_array());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn parse_setpoint(text: &str) -> Result<[f64; 3]> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        bail!("--setpoint needs X,Y,Z (m, ENU), got `{text}`");
    }
    let mut p = [0.0; 3];
    for (k, s) in parts.iter().enumerate() {
        p[k] = s
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .with_context(|| {
                format!(
                    "--setpoint component {} (`{s}`) is not a finite number",
                    k + 1
                )
            })?;
    }
    Ok(p)
}

fn run_daemon(args: RunArgs) -> Result<ExitCode> {
    let mut config = match &args.config {
        Some(path) => DaemonConfig::load(path)?,
        None => DaemonConfig::default(),
    };
    if args.airframe.is_some() {
        config.airframe = args.airframe.clone();
    }
    if args.models.is_some() {
        config.models = args.models.clone();
    }
    if args.link.is_some() {
        config.link = args.link.clone();
    }
    if let Some(r) = args.rate {
        config.rate_hz = r;
    }
    if let Some(s) = &args.setpoint {
        config.setpoint = Some(parse_setpoint(s)?);
    }
    if let Some(t) = args.trajectory {
        config.trajectory = t;
    }
    if args.duration.is_some() {
        config.duration_s = args.duration;
    }
    if let Some(e) = args.engage {
        config.engage = e;
    }
    if args.record.is_some() {
        config.record = args.record.clone();
    }
    if args.signing_key.is_some() {
        config.signing_key = args.signing_key.clone();
    }
    if args.signing_timestamp.is_some() {
        config.signing_timestamp = args.signing_timestamp.clone();
    }
    if args.namespace.is_some() {
        config.xrce_namespace = args.namespace.clone();
    }
    config.validate()?;
    let airframe_path = config
        .airframe
        .clone()
        .context("no airframe: give --airframe FILE (or `airframe` in --config)")?;
    let models = config
        .models
        .clone()
        .context("no model bundle: give --models DIR (or `models` in --config)")?;
    let af = Airframe::load(&airframe_path)?;
    let (step, check) = validate_bundle_for(&af, &models, &config)?;
    let af_name = af.name.clone();
    tracing::info!(bundle = %models.display(), residual_max = check.residual_max, "bundle validated");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let report = runtime.block_on(async {
        let (tx, shutdown) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            wait_for_signal().await;
            tracing::info!("signal: handing back");
            let _ = tx.send(true);
            // Keep the sender alive so the daemon does not read a drop as
            // another request.
            std::future::pending::<()>().await;
        });
        let (swap_tx, requests) = tokio::sync::mpsc::channel(4);
        spawn_swap_triggers(models.clone(), args.watch, swap_tx);
        let control = DaemonControl {
            shutdown,
            swap: Some(ModelSwap {
                airframe: std::sync::Arc::new(af),
                requests,
            }),
        };
        match &config.record {
            Some(path) => {
                let meta = RecordMeta {
                    airframe: af_name.clone(),
                    bundle: models.display().to_string(),
                    step: config.step_settings(),
                    daemon: Some(config.clone()),
                };
                let path = &record_file(path);
                let mut rec = McapRecorder::create(path, &meta)?;
                tracing::info!(file = %path.display(), "recording");
                let report = wrenchpilot::daemon::run(&config, step, control, &mut rec).await;
                let (written, dropped) = rec.finish()?;
                tracing::info!(written, dropped, file = %path.display(), "flight record closed");
                Ok::<_, anyhow::Error>(report?)
            }
            None => Ok(wrenchpilot::daemon::run(&config, step, control, &mut NoSink).await?),
        }
    });
    // A swap still being validated (bounded, but maybe slow) must not hold
    // the exit after the hand-back.
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    let report = report?;
    if args.json {
        wrenchpilot::outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        wrenchpilot::outln!(
            "end: {:?} (handed back: {}) | engagements {} | {} offboard ticks, {:.1} s | guard fallbacks {} | latency p50 {:.0} µs, p99 {:.0} µs | deadline misses {} | clock faults {} | foreign frames {}",
            report.end,
            report.handed_back,
            report.engagements,
            report.offboard_ticks,
            report.offboard_s,
            report.guard.fallbacks(),
            report.latency_us.p50,
            report.latency_us.p99,
            report.deadline_misses,
            report.clock_faults,
            report.link.foreign
        );
    }
    Ok(exit_code(&report.end))
}

/// `run`'s exit status when a failsafe ended the flight: the shipped
/// systemd unit does not restart on it (`RestartPreventExitStatus=`), so
/// a failsafe is never followed by a new attempt without a person.
const EXIT_FAILSAFE: u8 = 3;

/// 0: completed, shut down, or (`engage = "auto"`) the pilot took the
/// vehicle back; 3: a failsafe; 1: a command refused or unacknowledged.
fn exit_code(end: &EndReason) -> ExitCode {
    match end {
        EndReason::Completed | EndReason::Shutdown | EndReason::ModeChanged(_) => ExitCode::SUCCESS,
        EndReason::Failsafe(_) => ExitCode::from(EXIT_FAILSAFE),
        EndReason::CommandFailed(_) => ExitCode::FAILURE,
    }
}

/// SIGHUP, and with `watch` a change of `models/bundle.toml` (polled once
/// a second), each ask the daemon to swap to the bundle in `models`.
fn spawn_swap_triggers(models: PathBuf, watch: bool, tx: tokio::sync::mpsc::Sender<PathBuf>) {
    #[cfg(unix)]
    {
        let (models, tx) = (models.clone(), tx.clone());
        tokio::spawn(async move {
            use tokio::signal::unix::{SignalKind, signal};
            let Ok(mut hup) = signal(SignalKind::hangup()) else {
                return;
            };
            while hup.recv().await.is_some() {
                tracing::info!("SIGHUP: swapping to {}", models.display());
                if tx.send(models.clone()).await.is_err() {
                    return;
                }
            }
        });
    }
    if watch {
        tokio::spawn(async move {
            let file = models.join(wrenchpilot::policy::BUNDLE_FILE);
            let stamp = |f: &std::path::Path| std::fs::metadata(f).and_then(|m| m.modified()).ok();
            let mut last = stamp(&file);
            loop {
                tokio::time::sleep(std::time::Duration::from_secs(1)).await;
                let now = stamp(&file);
                if now != last {
                    last = now;
                    tracing::info!("{} changed: swapping", file.display());
                    if tx.send(models.clone()).await.is_err() {
                        return;
                    }
                }
            }
        });
    }
}

/// SIGINT or SIGTERM (SIGINT only where there are no Unix signals).
async fn wait_for_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

fn parse_wrench(text: &str) -> Result<Wrench> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 6 {
        bail!(
            "--wrench needs 6 comma-separated values FX,FY,FZ,TX,TY,TZ, got {} in `{text}`",
            parts.len()
        );
    }
    let mut values = [0.0; 6];
    for (k, p) in parts.iter().enumerate() {
        let v: f64 = p
            .parse()
            .with_context(|| format!("--wrench component {} (`{p}`) is not a number", k + 1))?;
        if !v.is_finite() {
            bail!("--wrench component {} is not finite ({v})", k + 1);
        }
        values[k] = v;
    }
    Ok(Wrench::from_array(values))
}
