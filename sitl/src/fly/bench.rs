//! The flight benchmark (`bench --flight`): the daemon's numbers of
//! issue 5, measured on the shipped bundles.
//!
//! - control step compute: the states of a lockstep hover flight replayed
//!   through a fresh step, every call timed (net path, then forced QP);
//! - end-to-end latency: a real-time hover over loopback UDP at 250 Hz
//!   (state frame received → setpoint frame sent), and missed deadlines;
//! - lockstep speed: offboard seconds flown per wall second, both MAVLink
//!   ends included;
//! - flight quality: hover steady-state and Lissajous tracking error, high
//!   fidelity, quad_x and hex_x.

use std::path::Path;
use std::time::{Duration, Instant};

use wrenchpilot::Airframe;
use wrenchpilot::daemon::{Percentiles, validate_bundle};

use super::{FlyError, FlyOptions, Scenario, fly};
use crate::bench::BenchRow;
use crate::serve::Pacing;

fn runtime() -> Result<tokio::runtime::Runtime, FlyError> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// The rows; `realtime_s` is the length of the real-time latency flight
/// (60 s in the full benchmark).
pub fn flight_rows(repo: &Path, realtime_s: f64) -> Result<Vec<BenchRow>, FlyError> {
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

    // Flight quality.
    for name in ["quad_x", "hex_x"] {
        let flown = |scenario| {
            rt.block_on(fly(&FlyOptions::new(
                &af_path(name),
                &models(name),
                scenario,
            )))
            .map(|f| f.report)
        };
        let hover = flown(Scenario::Hover)?;
        rows.push(BenchRow::at_most(
            format!("{name} hover steady-state error (high fidelity, lockstep)"),
            hover.steady_state_error,
            "m",
            0.05,
        ));
        let liss = flown(Scenario::Lissajous)?;
        rows.push(BenchRow::at_most(
            format!("{name} Lissajous mean tracking error (5.5 s loop, from 1 s)"),
            liss.tracking_error_mean,
            "m",
            0.15,
        ));
    }
    Ok(rows)
}
