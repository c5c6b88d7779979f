//! The flight benchmark (`bench --flight`): the daemon's numbers of
//! issue 5, measured on the shipped bundles.
//!
//! - control step compute: the states of a lockstep hover flight replayed
//!   through a fresh step, every call timed (net path, then forced QP);
//! - end-to-end latency: a real-time hover over loopback UDP at 250 Hz
//!   (state frame received → setpoint frame sent), and missed deadlines;
//! - the same over uXRCE-DDS: PX4's odometry sample received →
//!   `actuator_motors` sent, timed by the daemon's link task, in a
//!   real-time hover on 100 Hz odometry, with where its time goes and
//!   this machine's floor (a loopback echo with nothing in between); hover and
//!   Lissajous error through XRCE against MAVLink;
//! - lockstep speed: offboard seconds flown per wall second, both MAVLink
//!   ends included;
//! - flight quality: hover steady-state and Lissajous tracking error (and
//!   the Lissajous' largest height error), high fidelity, quad_x, quad_x_constrained, hex_x and
//!   hex_random, each the worst of eight headings (each heading the mean
//!   of several noise seeds), and for reference the Lissajous on the true
//!   state (sensor noise off: the deterministic part); the paper's setting
//!   (no feed-forward) beside its real flights.

use std::path::Path;
use std::time::{Duration, Instant};

use wrenchpilot::Airframe;
use wrenchpilot::daemon::{Percentiles, validate_bundle};

use super::{FlyError, FlyOptions, Scenario, Transport, fly};
use crate::bench::BenchRow;
use crate::plant::SensorNoise;
use crate::serve::Pacing;

fn runtime() -> Result<tokio::runtime::Runtime, FlyError> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// The rows; `realtime_s` is the length of the real-time latency flight
/// (60 s in the full benchmark), `hover_seeds` the hovers flown at each
/// heading (plant seeds 1, 2, …; one hover's steady-state error is mostly
/// its sensor noise's draw: four seeds at one heading spread over
/// 1.7–2.6 mm, so a heading's error is their mean).
pub fn flight_rows(
    repo: &Path,
    realtime_s: f64,
    hover_seeds: usize,
) -> Result<Vec<BenchRow>, FlyError> {
    let rt = runtime()?;
    let af_path = |n: &str| repo.join(format!("params/airframes/{n}.toml"));
    let models = |n: &str| repo.join(format!("models/{n}"));
    let mut rows = Vec::new();

    // Control-step compute on the states of a real flight.
    let hover = rt.block_on(fly(&FlyOptions::new(
        &af_path("quad_x"),
        &models("quad_x"),
        Scenario::Hover,
    )))?;
    let airframe = Airframe::load(&af_path("quad_x"))?;
    for (label, force) in [("net", false), ("forced QP fallback", true)] {
        let (mut step, _) = validate_bundle(&airframe, &models("quad_x"))?;
        step.guard_mut().force_fallback(force);
        let mut times = Vec::with_capacity(hover.ticks.len() * 10);
        for _ in 0..10 {
            for k in &hover.ticks {
                let t0 = Instant::now();
                let c = step.step(&k.state, &k.reference, Duration::ZERO);
                times.push(t0.elapsed().as_secs_f64());
                std::hint::black_box(c.ok());
            }
        }
        let p = Percentiles::of(&times);
        if force {
            rows.push(BenchRow::at_most(
                format!("control step p99, {label} (quad_x, {} ticks)", p.count),
                p.p99,
                "µs",
                200.0,
            ));
        } else {
            rows.push(BenchRow::at_most(
                format!("control step median, {label} (quad_x, {} ticks)", p.count),
                p.p50,
                "µs",
                10.0,
            ));
            rows.push(BenchRow::at_most(
                format!("control step p99, {label} (quad_x)"),
                p.p99,
                "µs",
                50.0,
            ));
        }
    }

    // End-to-end latency in real time.
    let mut o = FlyOptions::new(&af_path("quad_x"), &models("quad_x"), Scenario::Hover);
    o.pacing = Pacing::RealTime;
    o.duration_s = Some(realtime_s);
    let r = rt.block_on(fly(&o))?.report;
    let cond = format!("real-time hover {realtime_s:.0} s at 250 Hz, loopback UDP");
    rows.push(BenchRow::at_most(
        format!("latency state→setpoint median ({cond})"),
        r.latency_us.p50,
        "µs",
        100.0,
    ));
    rows.push(BenchRow::at_most(
        "latency state→setpoint p99 (same flight)",
        r.latency_us.p99,
        "µs",
        500.0,
    ));
    rows.push(BenchRow::at_most(
        "missed deadlines (same flight)",
        r.deadline_misses as f64,
        "ticks",
        0.0,
    ));

    // The same over uXRCE-DDS: the plant plays PX4 1.16's client and
    // publishes vehicle_odometry at PX4's 100 Hz; the link task times each
    // sample received to its actuator_motors sent.
    let mut o = FlyOptions::new(&af_path("quad_x"), &models("quad_x"), Scenario::Hover);
    o.pacing = Pacing::RealTime;
    o.duration_s = Some(realtime_s);
    o.transport = Transport::Xrce;
    let r = rt.block_on(fly(&o))?.report;
    let wire = r.daemon.link.wire_latency_us.unwrap_or_default();
    let cond = format!(
        "real-time hover {realtime_s:.0} s, 100 Hz odometry, loopback UDP, {} samples",
        wire.count
    );
    rows.push(BenchRow::at_most(
        format!("uXRCE-DDS latency odometry received→actuator_motors sent median ({cond})"),
        wire.p50,
        "µs",
        30.0,
    ));
    rows.push(BenchRow::at_most(
        "uXRCE-DDS latency odometry received→actuator_motors sent p99 (same flight)",
        wire.p99,
        "µs",
        100.0,
    ));
    rows.push(BenchRow::at_most(
        "uXRCE-DDS missed deadlines (same flight)",
        r.deadline_misses as f64,
        "ticks",
        0.0,
    ));
    // Where that time goes, and this machine's floor under it.
    rows.push(BenchRow::new(
        "uXRCE-DDS flight: control step compute median (same flight; reference)",
        r.compute_us.p50,
        "µs",
        None,
    ));
    rows.push(BenchRow::new(
        "uXRCE-DDS flight: odometry received → step done median (same flight; reference)",
        r.latency_us.p50,
        "µs",
        None,
    ));
    let floor = udp_echo_floor_us(Duration::from_millis(10), 200)?;
    rows.push(BenchRow::new(
        "loopback UDP echo, nothing in between: an odometry-sized datagram from another thread \
         every 10 ms (PX4's odometry period), received → an actuator_motors-sized reply sent, \
         median of 200: this machine's floor under the uXRCE-DDS latency (reference)",
        floor,
        "µs",
        None,
    ));
    let warm = udp_echo_floor_us(Duration::ZERO, 2000)?;
    rows.push(BenchRow::new(
        "the same echo back to back, median of 2000 (reference)",
        warm,
        "µs",
        None,
    ));
    // Flight quality through each link, lockstep: XRCE within 5 % of
    // MAVLink.
    for scenario in [Scenario::Hover, Scenario::Lissajous] {
        let flown = |transport| {
            let mut o = FlyOptions::new(&af_path("quad_x"), &models("quad_x"), scenario);
            o.transport = transport;
            rt.block_on(fly(&o)).map(|f| f.report)
        };
        let (m, x) = (flown(Transport::Mavlink)?, flown(Transport::Xrce)?);
        let (what, a, b) = match scenario {
            Scenario::Hover => (
                "hover steady-state error",
                m.steady_state_error,
                x.steady_state_error,
            ),
            _ => (
                "Lissajous mean tracking error",
                m.tracking_error_mean,
                x.tracking_error_mean,
            ),
        };
        rows.push(BenchRow::at_most(
            format!("quad_x {what} over uXRCE-DDS / over MAVLink ({b:.4} m / {a:.4} m; lockstep)"),
            b / a,
            "×",
            1.05,
        ));
    }

    // Lockstep speed.
    let mut o = FlyOptions::new(&af_path("quad_x"), &models("quad_x"), Scenario::Hover);
    o.duration_s = Some(60.0);
    let r = rt.block_on(fly(&o))?.report;
    rows.push(BenchRow::new(
        "lockstep 60 s hover: simulated s per wall s (both MAVLink ends)",
        r.realtime_factor,
        "×",
        Some(20.0),
    ));

    // Flight quality, at eight headings: the worst heading is the number.
    // (bundle, its airframe)
    for (name, frame) in [
        ("quad_x", "quad_x"),
        ("quad_x_constrained", "quad_x"),
        ("hex_x", "hex_x"),
        ("hex_random", "hex_random"),
    ] {
        // `aided`: the daemon's defaults (feed-forward with the tracking
        // preview, height decoupling, integral action); otherwise the net
        // alone, as the paper flew it.
        let flown_with = |scenario, yaw_deg: f64, aided: bool, seed: u64, noise: SensorNoise| {
            let mut o = FlyOptions::new(&af_path(frame), &models(name), scenario);
            o.vehicle.start_yaw = yaw_deg.to_radians();
            o.vehicle.seed = seed;
            o.vehicle.sensor_noise = noise;
            o.daemon.feedforward = aided;
            o.daemon.height_decoupling = aided;
            if !aided {
                o.daemon.integral_gain = 0.0;
            }
            rt.block_on(fly(&o)).map(|f| f.report)
        };
        let flown = |scenario, yaw_deg: f64, aided: bool, seed: u64| {
            flown_with(scenario, yaw_deg, aided, seed, SensorNoise::default())
        };
        // Half as many Lissajous flights as hovers (each learns its
        // correction first).
        let liss_seeds = (hover_seeds as u64 / 2).max(1);
        let mut hover = Vec::new();
        let mut liss = Vec::new();
        let mut height = Vec::new();
        for yaw in HEADINGS_DEG {
            let mut sum = 0.0;
            for seed in 1..=hover_seeds as u64 {
                sum += flown(Scenario::Hover, yaw, true, seed)?.steady_state_error;
            }
            hover.push(sum / hover_seeds.max(1) as f64);
            // The Lissajous' tracking error at one heading is a few mm, of
            // which the plant's noise moves ±15 % from seed to seed: each
            // heading is the mean of a few seeds (its height the worst).
            let (mut sum, mut highest) = (0.0, 0.0f64);
            for seed in 1..=liss_seeds {
                let l = flown(Scenario::Lissajous, yaw, true, seed)?;
                sum += l.tracking_error_mean;
                highest = highest.max(l.height_error_max);
            }
            liss.push(sum / liss_seeds as f64);
            height.push(highest);
        }
        let worst = |v: &[f64]| v.iter().copied().fold(f64::MIN, f64::max);
        let best = |v: &[f64]| v.iter().copied().fold(f64::MAX, f64::min);
        rows.push(BenchRow::at_most(
            format!(
                "{name} hover steady-state error, mean of {hover_seeds} seeds, worst of 8 headings (best {:.4} m; high fidelity, lockstep)",
                best(&hover)
            ),
            worst(&hover),
            "m",
            0.02,
        ));
        rows.push(BenchRow::at_most(
            format!("{name} hover: worst heading over best (each the mean of {hover_seeds} seeds)"),
            worst(&hover) / best(&hover),
            "×",
            1.10,
        ));
        rows.push(BenchRow::at_most(
            format!(
                "{name} Lissajous mean tracking error with feed-forward, tracking preview and height decoupling, mean of {liss_seeds} seeds, worst of 8 headings (best {:.4} m)",
                best(&liss)
            ),
            worst(&liss),
            "m",
            0.10,
        ));
        rows.push(BenchRow::at_most(
            format!(
                "{name} Lissajous: worst heading's tracking error over best (each the mean of {liss_seeds} seeds)"
            ),
            worst(&liss) / best(&liss),
            "×",
            1.10,
        ));
        rows.push(BenchRow::at_most(
            format!("{name} Lissajous largest height error, worst of 8 headings"),
            worst(&height),
            "m",
            0.03,
        ));
        // What of the Lissajous' error is deterministic: one flight per
        // heading on the true state (the ratio above is then the loop's
        // answer to the noise on top of this).
        let mut exact = Vec::new();
        for yaw in HEADINGS_DEG {
            exact.push(
                flown_with(Scenario::Lissajous, yaw, true, 1, SensorNoise::OFF)?
                    .tracking_error_mean,
            );
        }
        rows.push(BenchRow::new(
            format!(
                "{name} Lissajous on the true state (sensor noise off), worst of 8 headings (best {:.2} mm, worst over best {:.2}; reference)",
                best(&exact) * 1e3,
                worst(&exact) / best(&exact)
            ),
            worst(&exact) * 1e3,
            "mm",
            None,
        ));
        let paper = flown(Scenario::Lissajous, 0.0, false, 1)?;
        rows.push(BenchRow::new(
            format!(
                "{name} Lissajous mean tracking error of the net alone: no feed-forward, height decoupling or integral action (the paper's setting; its real flights: {})",
                match name {
                    "quad_x" => "0.26 m",
                    "quad_x_constrained" => "none, it flew the constrained quad on a set-point only",
                    "hex_x" => "0.17 m",
                    _ => "0.24 m, non-planar hex",
                }
            ),
            paper.tracking_error_mean,
            "m",
            None,
        ));
    }
    Ok(rows)
}

/// The headings the flight quality is measured at, degrees ENU.
pub const HEADINGS_DEG: [f64; 8] = [0.0, 45.0, 90.0, 135.0, 180.0, -135.0, -90.0, -45.0];

/// The median time, µs, from a datagram received to the reply sent when
/// nothing happens in between: another thread plays PX4 and sends an
/// odometry-sized datagram after each `idle` (PX4's odometry period, or
/// none: back to back), this thread blocks in `recv_from` as the daemon's
/// loop does and answers with an `actuator_motors`-sized one at once. It
/// is this machine's kernel alone on the path the XRCE latency times.
/// Sizes: message header without a client key (4, PX4's session 0x81),
/// submessage header (4), object request (4), the sample.
fn udp_echo_floor_us(idle: Duration, count: usize) -> Result<f64, FlyError> {
    use std::net::UdpSocket;
    use wrenchpilot::xrce::{ActuatorMotors, VehicleOdometry};
    let daemon = UdpSocket::bind("127.0.0.1:0")?;
    let vehicle = UdpSocket::bind("127.0.0.1:0")?;
    let timeout = Some(Duration::from_secs(1));
    daemon.set_read_timeout(timeout)?;
    vehicle.set_read_timeout(timeout)?;
    let to_daemon = daemon.local_addr()?;
    let px4 = std::thread::spawn(move || -> std::io::Result<()> {
        let odometry = [0u8; 12 + VehicleOdometry::SIZE];
        let mut reply = [0u8; 256];
        for _ in 0..count {
            if !idle.is_zero() {
                std::thread::sleep(idle);
            }
            vehicle.send_to(&odometry, to_daemon)?;
            vehicle.recv(&mut reply)?;
        }
        Ok(())
    });
    let motors = [0u8; 12 + ActuatorMotors::SIZE];
    let mut buf = [0u8; 256];
    let mut times = Vec::with_capacity(count);
    for _ in 0..count {
        let (_, from) = daemon.recv_from(&mut buf)?;
        let received = Instant::now();
        daemon.send_to(&motors, from)?;
        times.push(received.elapsed().as_secs_f64());
    }
    px4.join()
        .map_err(|_| std::io::Error::other("the vehicle thread panicked"))??;
    Ok(Percentiles::of(&times).p50)
}
