//! The soak run (`bench --soak`, issue #12): a long lockstep flight of the
//! real daemon and the vehicle, the reference moving the whole time (the
//! Lissajous figure), a model swap every few seconds of wall time
//! (alternating quad_x and quad_x_constrained), every tick recorded to
//! MCAP, wind gusts on the vehicle the whole time ([`SOAK_GUSTS`]), and the
//! process's resident memory sampled once a second. Ticks are
//! not kept in memory (`keep_ticks = false`) and the vehicle keeps no truth
//! log, so memory must stay flat however long it runs.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

use super::{FlyError, FlyOptions, Scenario, fly_with};
use crate::plant::Gusts;
use wrenchpilot::daemon::GuardCounts;

/// The soak's wind: gusts of σ 0.25 N horizontally and 0.1 N vertically
/// (about 7 % and 3 % of quad_x's 3.66 N weight), 2 s correlation, seeded.
pub const SOAK_GUSTS: Gusts = Gusts {
    mean_n: [0.0; 3],
    sigma_n: [0.25, 0.25, 0.1],
    tau_s: 2.0,
    seed: 5,
};

/// What the soak measured.
#[derive(Clone, Debug, Serialize)]
pub struct SoakReport {
    /// Simulated offboard time, min.
    pub simulated_min: f64,
    /// The wind on the vehicle.
    pub wind: String,
    /// Wall time, s.
    pub wall_s: f64,
    /// How the flight ended.
    pub end: String,
    /// Control ticks.
    pub ticks: u64,
    /// Ticks written to the record, and dropped.
    pub recorded: u64,
    /// Ticks the recorder dropped.
    pub record_dropped: u64,
    /// Model swaps accepted and refused.
    pub swaps_accepted: u64,
    /// Refused.
    pub swaps_rejected: u64,
    /// Guard decisions.
    pub guard: GuardCounts,
    /// Ticks later than one period (wall clock; lockstep does not wait for
    /// them).
    pub late_ticks: u64,
    /// Resident memory after the first 10 s, at most, and at the end, MiB.
    pub rss_after_10s_mib: f64,
    /// Largest resident memory, MiB.
    pub rss_max_mib: f64,
    /// At the end, MiB.
    pub rss_end_mib: f64,
}

/// Resident memory of this process, bytes (Linux; 0 elsewhere).
fn rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse::<u64>().ok())
        .map_or(0, |pages| pages * 4096)
}

/// Flies `minutes` of simulated time; the record goes to `out`.
pub fn soak(
    repo: &Path,
    minutes: f64,
    swap_every: Duration,
    out: &Path,
) -> Result<SoakReport, FlyError> {
    let quad = repo.join("params/airframes/quad_x.toml");
    let a = repo.join("models/quad_x");
    let b = repo.join("models/quad_x_constrained");
    let mut o = FlyOptions::new(&quad, &a, Scenario::Lissajous);
    o.duration_s = Some(minutes * 60.0);
    o.keep_ticks = false;
    // Lockstep: the vehicle waits for each setpoint, so a tick delayed by
    // the machine (the recorder, a swap's validation) is no missed deadline
    // of the flight; they are counted, not failed on.
    o.daemon.deadline_misses = 1_000_000;
    o.vehicle.keep_truth = false;
    o.vehicle.faults.gusts = Some(SOAK_GUSTS);
    std::fs::create_dir_all(out)?;
    o.record = Some(out.to_path_buf());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let done = Arc::new(AtomicBool::new(false));
    let (max, after10) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
    let sampler = {
        let (done, max, after10) = (done.clone(), max.clone(), after10.clone());
        std::thread::spawn(move || {
            let start = Instant::now();
            while !done.load(Ordering::Relaxed) {
                let r = rss_bytes();
                max.fetch_max(r, Ordering::Relaxed);
                if start.elapsed() >= Duration::from_secs(10)
                    && after10.load(Ordering::Relaxed) == 0
                {
                    after10.store(r, Ordering::Relaxed);
                }
                std::thread::sleep(Duration::from_secs(1));
            }
        })
    };
    let started = Instant::now();
    let flight = rt.block_on(async {
        let (_keep, shutdown) = tokio::sync::watch::channel(false);
        let (tx, requests) = tokio::sync::mpsc::channel(4);
        let (a, b) = (a.clone(), b.clone());
        let swapper = tokio::spawn(async move {
            for k in 0u64.. {
                tokio::time::sleep(swap_every).await;
                let next = if k % 2 == 0 { b.clone() } else { a.clone() };
                if tx.send(next).await.is_err() {
                    return;
                }
            }
        });
        let f = fly_with(&o, shutdown, Some(requests)).await;
        swapper.abort();
        f
    })?;
    done.store(true, Ordering::Relaxed);
    let _ = sampler.join();
    let mib = |b: u64| b as f64 / (1 << 20) as f64;
    let r = &flight.report;
    let (recorded, record_dropped) = flight.recorded.unwrap_or((0, 0));
    Ok(SoakReport {
        simulated_min: r.flight_s / 60.0,
        wind: format!(
            "gusts σ {:?} N, τ {} s, seed {}",
            SOAK_GUSTS.sigma_n, SOAK_GUSTS.tau_s, SOAK_GUSTS.seed
        ),
        wall_s: started.elapsed().as_secs_f64(),
        end: format!("{:?}", r.end),
        ticks: r.daemon.ticks,
        recorded,
        record_dropped,
        swaps_accepted: r.daemon.swaps.accepted,
        swaps_rejected: r.daemon.swaps.rejected,
        guard: r.daemon.guard,
        late_ticks: r.daemon.deadline_misses,
        rss_after_10s_mib: mib(after10.load(Ordering::Relaxed)),
        rss_max_mib: mib(max.load(Ordering::Relaxed)),
        rss_end_mib: mib(rss_bytes()),
    })
}
