//! The flight verbs: `fly` (vehicle + daemon over loopback MAVLink) and
//! `serve` (the vehicle alone, for a daemon started separately).

use std::path::PathBuf;
use std::sync::Arc;

use crate::shipped::Shipped;
use anyhow::{Context, Result};
use mavlink::dialects::common::MavFrame;
use tokio::sync::watch;
use wrenchpilot::Airframe;
use wrenchpilot::daemon::{DaemonConfig, EndReason};
use wrenchpilot::link::{LinkAddress, Peer, open, udp_halves};
use wrenchpilot_sitl::fly::{FlyOptions, Scenario, fly, plot};
use wrenchpilot_sitl::plant::{Fidelity, SensorNoise};
use wrenchpilot_sitl::serve::{Pacing, SimVehicle, VehicleConfig, serve};

#[derive(clap::Args, Debug)]
pub struct FlyArgs {
    /// Airframe file.
    #[arg(long)]
    airframe: Option<PathBuf>,
    /// Model bundle directory.
    #[arg(long)]
    models: Option<PathBuf>,
    /// hover | step | lissajous.
    #[arg(long, default_value = "hover")]
    scenario: Scenario,
    /// Lockstep pacing (default); `--realtime` paces on the wall clock.
    #[arg(long, conflicts_with = "realtime")]
    lockstep: bool,
    /// Real-time pacing (for latency measurements).
    #[arg(long)]
    realtime: bool,
    /// Plant fidelity.
    #[arg(long, default_value = "high")]
    fidelity: Fidelity,
    /// Control and physics rate, Hz.
    #[arg(long, default_value_t = 250.0, value_parser = wrenchpilot::arg_range::real(1.0, 2000.0))]
    rate: f64,
    /// Offboard time, s (default: the scenario's).
    #[arg(long, value_parser = wrenchpilot::arg_range::real(0.001, 86_400.0))]
    duration: Option<f64>,
    /// Plant noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Initial heading of the vehicle, degrees ENU (0 east, 90 north =
    /// PX4's yaw 0); the daemon holds the heading it takes over at.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_yaw)]
    yaw: f64,
    /// Daemon settings file (params/daemon.toml format).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Force the QP fallback on every tick.
    #[arg(long)]
    force_qp: bool,
    /// Who engages offboard: `auto` (the daemon arms and switches, the
    /// default here) or `operator` (the daemon waits; a simulated pilot
    /// arms and switches to offboard `--pilot-after` seconds after the
    /// setpoint stream starts).
    #[arg(long, default_value = "auto")]
    engage: wrenchpilot::daemon::Engage,
    /// With `--engage operator`: the simulated pilot's delay, s (wall clock).
    #[arg(long, default_value_t = 0.5, value_parser = wrenchpilot::arg_range::real(0.0, 600.0))]
    pilot_after: f64,
    /// Write every daemon tick to this MCAP file (Foxglove opens it;
    /// `wrenchpilot replay` checks it).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Wind gusts on the vehicle: standard deviation of the gust force, N,
    /// horizontal[,vertical] (default vertical: 40 % of horizontal), 2 s
    /// correlation, seeded by --seed.
    #[arg(long)]
    gusts: Option<String>,
    /// Transport delay of the daemon's motor commands on their way to the
    /// vehicle's motors, ms (state age, link, autopilot, ESC; within
    /// [0, 100]), on top of the link's own: to measure how much a bundle
    /// tolerates. Deterministic in lockstep.
    #[arg(long, default_value_t = 0.0, value_parser = wrenchpilot::arg_range::real(0.0, 100.0))]
    command_delay: f64,
    /// The plant's sensor noise (high fidelity) as a multiple of its
    /// default σ (position 1 cm, velocity 2 cm/s, attitude 0.29°, rates
    /// 0.01 rad/s; within [0, 10]): 0 flies on the true state, to tell
    /// what of an error is deterministic.
    #[arg(long, default_value_t = 1.0, value_parser = wrenchpilot::arg_range::real(0.0, 10.0))]
    sensor_noise: f64,
    /// MAVLink 2 signing key file for both ends (mode 0600; see `wrenchpilot
    /// run --signing-key`).
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// How the daemon and the plant talk: `mavlink` (the default) or
    /// `xrce` (uXRCE-DDS: the plant plays PX4 1.16's client, the daemon is
    /// its agent).
    #[arg(long, default_value = "mavlink")]
    transport: wrenchpilot_sitl::fly::Transport,
    /// Write the flight plot here (PNG).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

pub fn fly_cmd(args: &FlyArgs, shipped: &Shipped) -> Result<()> {
    let airframe = shipped.or(&args.airframe, "params/airframes/quad_x.toml")?;
    let models = shipped.or(&args.models, "models/quad_x")?;
    let mut opts = FlyOptions::new(&airframe, &models, args.scenario);
    if let Some(c) = &args.config {
        opts.daemon = DaemonConfig::load(c)?;
    }
    opts.daemon.force_qp |= args.force_qp;
    opts.daemon.engage = args.engage;
    if args.engage == wrenchpilot::daemon::Engage::Operator {
        opts.vehicle.pilot.offboard_after_s = Some(args.pilot_after);
    }
    opts.pacing = if args.realtime {
        Pacing::RealTime
    } else {
        Pacing::Lockstep
    };
    opts.duration_s = args.duration;
    opts.transport = args.transport;
    opts.vehicle.fidelity = args.fidelity;
    opts.vehicle.rate_hz = args.rate;
    opts.vehicle.seed = args.seed;
    opts.vehicle.start_yaw = args.yaw.to_radians();
    opts.vehicle.command_delay_s = args.command_delay * 1e-3;
    opts.vehicle.sensor_noise = SensorNoise::default().scaled(args.sensor_noise);
    opts.record = args.record.clone();
    if let Some(g) = &args.gusts {
        opts.vehicle.faults.gusts = Some(parse_gusts(g, args.seed)?);
    }
    if args.signing_key.is_some() {
        opts.daemon.signing_key = args.signing_key.clone();
        opts.vehicle_signing_key = args.signing_key.clone();
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let flight = runtime.block_on(fly(&opts))?;
    if let Some(p) = &args.plot {
        let af = Airframe::load(&airframe)?;
        plot(p, &flight, af.rotor_count().min(8))?;
    }
    let r = &flight.report;
    if args.json {
        wrenchpilot::outln!("{}", serde_json::to_string_pretty(r)?);
    } else {
        wrenchpilot::outln!(
            "{} ({}, {} fidelity): {:.1} s flown in {:.2} s wall ({:.1}× real time), end: {:?}, handed back: {}",
            r.scenario,
            r.pacing,
            r.fidelity,
            r.flight_s,
            r.wall_s,
            r.realtime_factor,
            r.end,
            r.handed_back
        );
        wrenchpilot::outln!(
            "  steady-state error {:.3} m | tracking error mean {:.3} m, max {:.3} m | heading offset {:.1}° | tilt rate rms {:.2} rad/s | guard fallbacks {} | deadline misses {}",
            r.steady_state_error,
            r.tracking_error_mean,
            r.tracking_error_max,
            r.heading_offset_deg,
            r.tilt_rate_rms,
            r.guard_fallbacks,
            r.deadline_misses
        );
        wrenchpilot::outln!(
            "  latency state→setpoint p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs | control step p50 {:.1} µs, p99 {:.1} µs",
            r.latency_us.p50,
            r.latency_us.p99,
            r.latency_us.max,
            r.compute_us.p50,
            r.compute_us.p99
        );
        if let Some(p) = &args.plot {
            wrenchpilot::outln!("  plot: {}", p.display());
        }
        if let Some(p) = &args.record {
            wrenchpilot::outln!("  record: {} ({} ticks)", p.display(), flight.ticks.len());
        }
    }
    // The report is out (and the files written) either way; a flight that
    // did not complete is a failed command.
    if r.end != EndReason::Completed {
        anyhow::bail!("the flight did not complete: {:?}", r.end);
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    /// Airframe file.
    #[arg(long)]
    airframe: PathBuf,
    /// Where the daemon is (`udpout:HOST:PORT`, like PX4's onboard link
    /// sending to 14540) or where to listen (`udpin:HOST:PORT`); or, with
    /// `xrce-udp:HOST:PORT`, the daemon's uXRCE-DDS agent to connect to as
    /// PX4 1.16's client does.
    #[arg(long, default_value = "udpout:127.0.0.1:14540")]
    link: String,
    /// Advance the physics one period per received setpoint while offboard.
    #[arg(long)]
    lockstep: bool,
    /// Plant fidelity.
    #[arg(long, default_value = "high")]
    fidelity: Fidelity,
    /// Physics rate, Hz.
    #[arg(long, default_value_t = 250.0, value_parser = wrenchpilot::arg_range::real(1.0, 2000.0))]
    rate: f64,
    /// Plant noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Initial heading of the vehicle, degrees ENU (0 east, 90 north =
    /// PX4's yaw 0); the daemon holds the heading it takes over at.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_yaw)]
    yaw: f64,
    /// ODOMETRY velocity frame: body-frd (PX4 ≥ 1.14) or local-ned.
    #[arg(long, default_value = "body-frd")]
    velocity_frame: String,
    /// Refuse ODOMETRY, so the daemon falls back to ATTITUDE_QUATERNION +
    /// LOCAL_POSITION_NED.
    #[arg(long)]
    no_odometry: bool,
    /// Start disarmed (frozen until armed): PX4's boot state, and the
    /// default (kept for scripts that ask for it).
    #[arg(long, conflicts_with = "armed")]
    disarmed: bool,
    /// Start armed, in the air in hold (a vehicle a pilot has flown up).
    #[arg(long)]
    armed: bool,
    /// A simulated pilot arms and switches to offboard this many seconds
    /// after the daemon's setpoint stream starts (for a daemon that waits
    /// for the operator, its default).
    #[arg(long, value_parser = wrenchpilot::arg_range::real(0.0, 600.0))]
    pilot_after: Option<f64>,
    /// MAVLink 2 signing key file (mode 0600): the vehicle signs all it
    /// sends and, as PX4 v1.18 does, takes unsigned only HEARTBEAT,
    /// RADIO_STATUS, ADSB_VEHICLE and COLLISION.
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// uXRCE-DDS links: the PX4 release whose topic names and layouts the
    /// plant's client uses (1.15, 1.16, 1.17, main-2026-03, 1.18).
    #[arg(long, default_value = "1.16")]
    px4_version: String,
    /// uXRCE-DDS links: put the topics under this namespace, as
    /// `uxrce_dds_client -n NS` does (`rt/NS/fmu/…`).
    #[arg(long, value_name = "NS")]
    namespace: Option<String>,
}

pub fn serve_cmd(args: &ServeArgs) -> Result<()> {
    let airframe = Airframe::load(&args.airframe)?;
    let address: LinkAddress = args.link.parse()?;
    let px4_version = wrenchpilot::xrce::Px4Version::parse(&args.px4_version)
        .map_err(|e| anyhow::anyhow!("--px4-version: {e}"))?;
    if let Some(ns) = &args.namespace {
        wrenchpilot::xrce::check_namespace(ns)
            .map_err(|e| anyhow::anyhow!("--namespace {ns:?}: {e}"))?;
    }
    let velocity_frame = match args.velocity_frame.as_str() {
        "body-frd" => MavFrame::MAV_FRAME_BODY_FRD,
        "local-ned" => MavFrame::MAV_FRAME_LOCAL_NED,
        other => anyhow::bail!("--velocity-frame `{other}`: expected body-frd or local-ned"),
    };
    let config = VehicleConfig {
        fidelity: args.fidelity,
        rate_hz: args.rate,
        seed: args.seed,
        start_yaw: args.yaw.to_radians(),
        start_armed: args.armed,
        velocity_frame,
        no_odometry: args.no_odometry,
        keep_truth: false,
        pilot: wrenchpilot_sitl::serve::PilotPlan {
            offboard_after_s: args.pilot_after,
            hold_after_s: None,
        },
        ..VehicleConfig::default()
    };
    let vehicle = SimVehicle::new(&airframe, config)?;
    let signing = match &args.signing_key {
        Some(path) => {
            let (key, stored) = wrenchpilot::link::SigningKey::load(path)?;
            Some(wrenchpilot::link::Signing::new(key, 0, None, stored)?)
        }
        None => None,
    };
    let pacing = if args.lockstep {
        Pacing::Lockstep
    } else {
        Pacing::RealTime
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let xrce = match &address {
            // PX4's uxrce_dds_client: to the agent (the daemon).
            LinkAddress::XrceUdp(agent) => Some(wrenchpilot::xrce::XrcePort::udp(
                tokio::net::UdpSocket::bind("0.0.0.0:0").await?,
                Some(*agent),
            )),
            LinkAddress::XrceSerial { device, baud } => Some(
                wrenchpilot::xrce::XrcePort::serial(
                    device,
                    *baud,
                    wrenchpilot::xrce::PX4_ADDRESS,
                    wrenchpilot::xrce::AGENT_ADDRESS,
                )
                .with_context(|| format!("open {address}"))?,
            ),
            _ => None,
        };
        if let Some(s) = xrce {
            if signing.is_some() {
                anyhow::bail!("--signing-key is MAVLink's: not with a uXRCE-DDS link");
            }
            let (stop, stop_rx) = watch::channel(false);
            tracing::info!(link = %address, airframe = %airframe.name, "vehicle up (uXRCE-DDS client)");
            let task = tokio::spawn(wrenchpilot_sitl::serve::serve_xrce(
                vehicle,
                pacing,
                s,
                wrenchpilot_sitl::serve::Px4Client {
                    version: px4_version,
                    namespace: args.namespace.clone(),
                    time_sync: true,
                },
                stop_rx,
            ));
            tokio::signal::ctrl_c().await?;
            let _ = stop.send(true);
            let v = task.await?;
            tracing::info!(steps = v.truth().len(), "vehicle stopped");
            return anyhow::Ok(());
        }
        let (rx, tx, peer) = match &address {
            LinkAddress::UdpOut(a) => {
                let s = tokio::net::UdpSocket::bind("0.0.0.0:0").await?;
                udp_halves(Arc::new(s), Some(Peer::Udp(*a)))
            }
            other => open(other).await.with_context(|| format!("open {other}"))?,
        };
        let (stop, stop_rx) = watch::channel(false);
        tracing::info!(link = %address, airframe = %airframe.name, "vehicle up");
        let task = tokio::spawn(serve(vehicle, pacing, rx, tx, peer, signing, stop_rx));
        tokio::signal::ctrl_c().await?;
        let _ = stop.send(true);
        let v = task.await?;
        tracing::info!(steps = v.truth().len(), dropped = ?v.link_drops(), "vehicle stopped");
        anyhow::Ok(())
    })
}

/// `--gusts H[,V]`: gust force standard deviations, N, each in [0, 100].
fn parse_gusts(s: &str, seed: u64) -> Result<wrenchpilot_sitl::plant::Gusts> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let value = |p: &str| -> Result<f64> {
        let v: f64 = p
            .parse()
            .map_err(|_| anyhow::anyhow!("--gusts `{s}`: `{p}` is not a number of newtons"))?;
        if !(v.is_finite() && (0.0..=100.0).contains(&v)) {
            anyhow::bail!("--gusts `{s}`: {v} N must be within [0, 100]");
        }
        Ok(v)
    };
    let (h, v) = match parts[..] {
        [h] => (value(h)?, 0.4 * value(h)?),
        [h, v] => (value(h)?, value(v)?),
        _ => anyhow::bail!("--gusts `{s}`: expected H or H,V (N)"),
    };
    Ok(wrenchpilot_sitl::plant::Gusts::new(h, v, seed))
}

/// `--yaw`: a finite angle in degrees, within ±360.
fn parse_yaw(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("`{s}` is not a number of degrees"))?;
    if v.is_finite() && v.abs() <= 360.0 {
        Ok(v)
    } else {
        Err(format!("{v}: must be a finite angle within ±360°"))
    }
}
