//! The controller-training benchmark (issue numbers): the quadrotor from
//! scratch to 95 % success, low fidelity, position-only reward, on the
//! machine's threads; wall time, interactions used, and interactions per
//! second with training included.

use std::path::Path;

use super::run::{TrainError, TrainOptions, setup, train};
use crate::bench::BenchRow;
use crate::env::RewardKind;
use crate::plant::Fidelity;

/// Success rate the benchmark trains to.
pub const BENCH_SUCCESS: f64 = 0.95;

/// Runs the benchmark (about a minute on 2 cores; `max_steps` caps it) and
/// returns its rows.
pub fn train_rows(n_envs: usize, max_steps: u64, seed: u64) -> Result<Vec<BenchRow>, TrainError> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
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
    let out = train(&mut s.ppo, &opts, |_| {})?;
    let threads = rayon::current_num_threads();
    let reached = out.reached.is_some();
    let what = if reached {
        "to 95 % success"
    } else {
        "NOT reaching 95 % success"
    };
    Ok(vec![
        BenchRow::at_most(
            format!(
                "PPO quad_x from scratch {what}, low fidelity, position-only, {n_envs} envs, {threads} threads: wall time"
            ),
            if reached { out.wall_s } else { f64::INFINITY },
            "s",
            60.0,
        ),
        BenchRow::new(
            "  … environment interactions used",
            out.env_steps as f64 / 1e6,
            "M",
            None,
        ),
        BenchRow::new(
            "  … training throughput (interactions/s, training included)",
            out.env_steps as f64 / out.wall_s / 1e3,
            "k/s",
            Some(200.0),
        ),
    ])
}
