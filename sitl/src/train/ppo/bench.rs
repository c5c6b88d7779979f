//! The controller-training benchmark (issue numbers): the quadrotor from
//! scratch to 95 % deterministic success (the mean action on 100 fixed
//! episodes over the full yaw circle, `PolicyEvaluator`), low fidelity,
//! position-only reward, on the machine's threads; wall time (the
//! deterministic evaluations included), interactions used, and interactions
//! per second with training included; median and range over the seeds.

use std::path::Path;

use super::run::{TrainError, TrainOptions, setup, train};
use super::trainer::CurvePoint;
use crate::bench::{BenchRow, median};
use crate::env::RewardKind;
use crate::plant::Fidelity;

/// Success rate the benchmark trains to.
pub const BENCH_SUCCESS: f64 = 0.95;

/// Seeds of the benchmark: runs differ from seed to seed by as much as
/// 1.5× in interactions, so one seed is not a measurement.
pub const BENCH_SEEDS: [u64; 3] = [0, 1, 2];

/// One training run of the benchmark.
#[derive(Clone, Copy, Debug)]
struct Run {
    reached: bool,
    wall_s: f64,
    env_steps: u64,
}

fn run_seed(
    root: &Path,
    n_envs: usize,
    max_steps: u64,
    seed: u64,
    on_iteration: impl FnMut(&CurvePoint),
) -> Result<Run, TrainError> {
    let mut opts = TrainOptions::new(
        root.join("params/airframes/quad_x.toml"),
        std::env::temp_dir().join("wrenchpilot-train-bench"),
    );
    opts.fidelity = Fidelity::Low;
    opts.reward = RewardKind::PositionOnly;
    opts.n_envs = n_envs;
    opts.max_steps = max_steps;
    opts.target_success = Some(BENCH_SUCCESS);
    opts.seed = seed;
    let mut s = setup(&opts)?;
    let out = train(&mut s, &opts, on_iteration)?;
    Ok(Run {
        reached: out.reached.is_some(),
        wall_s: out.wall_s,
        env_steps: out.env_steps,
    })
}

/// Runs the benchmark (quad_x of the checkout at `root`) once per seed of
/// `seeds` (about 40 s each on 2 cores;
/// `max_steps` caps a run) and returns its rows: one line per seed, then
/// the medians over the seeds, which carry the targets. A run that does not
/// reach the success rate counts as infinitely slow. `on_iteration` sees the
/// seed and every learning-curve point (for a progress display).
pub fn train_rows(
    root: &Path,
    n_envs: usize,
    max_steps: u64,
    seeds: &[u64],
    mut on_iteration: impl FnMut(u64, &CurvePoint),
) -> Result<Vec<BenchRow>, TrainError> {
    assert!(!seeds.is_empty(), "train_rows: no seeds");
    let threads = rayon::current_num_threads();
    let mut rows = Vec::new();
    let mut runs = Vec::new();
    for &seed in seeds {
        tracing::info!(seed, "training benchmark run");
        let run = run_seed(root, n_envs, max_steps, seed, |p| on_iteration(seed, p))?;
        let what = if run.reached {
            ""
        } else {
            ", NOT reaching 95 %"
        };
        rows.push(BenchRow::new(
            format!(
                "  … seed {seed}: {:.2} M interactions, {:.0} k/s{what}: wall time",
                run.env_steps as f64 / 1e6,
                run.env_steps as f64 / run.wall_s / 1e3
            ),
            run.wall_s,
            "s",
            None,
        ));
        runs.push(run);
    }
    let wall = median(
        &mut runs
            .iter()
            .map(|r| if r.reached { r.wall_s } else { f64::INFINITY })
            .collect::<Vec<_>>(),
    );
    let steps = median(&mut runs.iter().map(|r| r.env_steps as f64).collect::<Vec<_>>());
    let rate = median(
        &mut runs
            .iter()
            .map(|r| r.env_steps as f64 / r.wall_s)
            .collect::<Vec<_>>(),
    );
    let finite: Vec<f64> = runs
        .iter()
        .map(|r| if r.reached { r.wall_s } else { f64::INFINITY })
        .collect();
    let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut out = vec![
        BenchRow::at_most(
            format!(
                "PPO quad_x from scratch to 95 % deterministic success (full yaw circle), low fidelity, position-only, {n_envs} envs, {threads} threads, median of {} seeds (range {lo:.1}–{hi:.1} s): wall time",
                seeds.len()
            ),
            wall,
            "s",
            20.0,
        ),
        BenchRow::new(
            "  … environment interactions used (median)",
            steps / 1e6,
            "M",
            None,
        ),
        BenchRow::new(
            "  … training throughput (interactions/s, training included, median)",
            rate / 1e3,
            "k/s",
            Some(200.0),
        ),
    ];
    out.extend(rows);
    Ok(out)
}
