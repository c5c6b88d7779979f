//! Timing of the batched passes, for the benchmark table (DESIGN.md §9).

use std::hint::black_box;
use std::time::Instant;

use crate::bench::BenchRow;

use super::{Activation, Mlp, MlpShape};

/// Median over `repeats` of the wall time of `iters` calls, per call, in ns.
fn median_ns(repeats: usize, iters: usize, mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..iters {
                f();
            }
            t.elapsed().as_nanos() as f64 / iters as f64
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// Cost of one `f32` forward + backward pass (parameter gradients, no input
/// gradient) per sample at batch 1024, on the calling thread, for the
/// allocation nets 6→32→6 (identity) and 6→100→100→100→6 (LeakyReLU 0.01,
/// identity output) and the controller 15→32→24→6 (tanh). Rows in
/// ns/sample (lower is better, so no target). Median of 11 repeats after a
/// warm-up; takes about a second in release.
pub fn bench_rows() -> Vec<BenchRow> {
    const BATCH: usize = 1024;
    let cases = [
        (
            "6→32→6 identity",
            MlpShape::dense(6, &[32], Activation::Identity, 6, Activation::Identity),
        ),
        (
            "6→100→100→100→6 leaky_relu",
            MlpShape::dense(
                6,
                &[100, 100, 100],
                Activation::LEAKY_RELU,
                6,
                Activation::Identity,
            ),
        ),
        (
            "15→32→24→6 tanh",
            MlpShape::dense(15, &[32, 24], Activation::Tanh, 6, Activation::Tanh),
        ),
    ];
    cases
        .into_iter()
        .map(|(label, shape)| {
            let mlp = Mlp::<f32>::new(shape, 1);
            let mut ws = mlp.workspace(BATCH);
            let input: Vec<f32> = (0..BATCH * mlp.inputs())
                .map(|k| ((k * 37 % 101) as f32 / 50.0) - 1.0)
                .collect();
            let d_out: Vec<f32> = (0..BATCH * mlp.outputs())
                .map(|k| ((k * 13 % 29) as f32 / 14.0) - 1.0)
                .collect();
            let mut grads = mlp.zero_grads();
            let mut step = || {
                black_box(mlp.forward(black_box(&input), &mut ws));
                mlp.backward(&mut ws, &d_out, &mut grads, None);
            };
            // Warm-up; then aim for ~30 ms per repeat.
            let probe = median_ns(3, 3, &mut step);
            let iters = ((30e6 / probe) as usize).clamp(1, 10_000);
            let ns = median_ns(11, iters, &mut step);
            black_box(&grads);
            BenchRow::new(
                format!("nn f32 forward+backward {label}, batch {BATCH}, 1 thread"),
                ns / BATCH as f64,
                "ns/sample",
                None,
            )
        })
        .collect()
}
