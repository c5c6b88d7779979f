//! Benchmarks printed as one table (DESIGN.md §9): each measurement is a
//! [`BenchRow`]; other modules (e.g. QP labelling) add their own rows to the
//! same table.

use std::fmt::Write as _;
use std::hint::black_box;
use std::time::Instant;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::Airframe;
use wrenchpilot::allocation::{
    AllocationError, AllocationProblem, Allocator, LabelKind, Labeler, QpExpert, WrenchBox,
};
use wrenchpilot::wrench::Wrench;

use crate::plant::{BatchPlant, Fidelity, Plant, PlantConfig, PlantError, VehicleState};

/// One line of the benchmark table.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchRow {
    /// What was measured, including the conditions.
    pub name: String,
    /// The measured value (a median over repeats).
    pub value: f64,
    /// Unit of `value` and `target`.
    pub unit: String,
    /// Acceptable bound, if there is a target: a minimum, or a maximum when
    /// `lower_is_better`.
    pub target: Option<f64>,
    /// The target is a maximum (times, latencies).
    pub lower_is_better: bool,
}

impl BenchRow {
    /// A row.
    pub fn new(
        name: impl Into<String>,
        value: f64,
        unit: impl Into<String>,
        target: Option<f64>,
    ) -> Self {
        BenchRow {
            name: name.into(),
            value,
            unit: unit.into(),
            target,
            lower_is_better: false,
        }
    }

    /// A row whose target is a maximum.
    pub fn at_most(name: impl Into<String>, value: f64, unit: impl Into<String>, max: f64) -> Self {
        BenchRow {
            lower_is_better: true,
            ..BenchRow::new(name, value, unit, Some(max))
        }
    }

    /// Whether the value reaches the target (`None` without a target).
    pub fn meets_target(&self) -> Option<bool> {
        self.target.map(|t| {
            if self.lower_is_better {
                self.value <= t
            } else {
                self.value >= t
            }
        })
    }
}

/// The rows as an aligned text table with a header.
pub fn format_table(rows: &[BenchRow]) -> String {
    let name_w = rows
        .iter()
        .map(|r| r.name.chars().count())
        .max()
        .unwrap_or(0)
        .max(9);
    let unit_w = rows
        .iter()
        .map(|r| r.unit.chars().count())
        .max()
        .unwrap_or(0)
        .max(4);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<name_w$}  {:>12}  {:<unit_w$}  {:>10}  ok",
        "benchmark", "value", "unit", "target"
    );
    for r in rows {
        let sign = if r.lower_is_better { "≤" } else { "≥" };
        let target = r.target.map_or("-".to_string(), |t| format!("{sign} {t}"));
        let ok = match r.meets_target() {
            Some(true) => "yes",
            Some(false) => "NO",
            None => "-",
        };
        let _ = writeln!(
            out,
            "{:<name_w$}  {:>12.3}  {:<unit_w$}  {:>10}  {ok}",
            r.name, r.value, r.unit, target
        );
    }
    out
}

/// Median of `values` (sorted in place); NaN for an empty slice.
pub fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// Sizes of the plant benchmark.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantBenchOptions {
    /// Steps of the single-vehicle plant per repeat.
    pub single_steps: usize,
    /// Vehicles in the batch.
    pub batch_envs: usize,
    /// Batch steps per repeat.
    pub batch_steps: usize,
    /// Timed repeats (the median is reported), ≥ 5.
    pub repeats: usize,
    /// Time step, s.
    pub dt: f64,
}

impl PlantBenchOptions {
    /// The full run (about 10 s in release).
    pub fn full() -> Self {
        PlantBenchOptions {
            single_steps: 2_000_000,
            batch_envs: 4096,
            batch_steps: 500,
            repeats: 7,
            dt: 0.01,
        }
    }

    /// A short run (about 1 s in release) for smoke checks.
    pub fn quick() -> Self {
        PlantBenchOptions {
            single_steps: 200_000,
            batch_envs: 4096,
            batch_steps: 50,
            repeats: 5,
            dt: 0.01,
        }
    }
}

/// The plant rows: vehicle-steps per second (millions) of the single-vehicle
/// plant and of the batch on 1 and 2 threads. High fidelity (given inertia,
/// motor lag), RK4, hover command `weight / n` per rotor from the hover
/// thrust state; sensor noise is configured but not drawn (the plant draws it
/// only when the measured state is read), so these are the dynamics costs.
pub fn plant_rows(
    airframe: &Airframe,
    opts: &PlantBenchOptions,
) -> Result<Vec<BenchRow>, PlantError> {
    let n = airframe.rotor_count();
    let hover = vec![airframe.weight() / n as f64; n];
    let config = PlantConfig::new(Fidelity::High, opts.dt);
    let tag = format!("{}, RK4, motor lag, dt {}", airframe.name, opts.dt);

    let mut plant = Plant::new(airframe, config)?;
    let mut single = Vec::with_capacity(opts.repeats);
    for _ in 0..opts.repeats {
        plant.reset_with_thrusts(VehicleState::default(), &hover)?;
        let start = Instant::now();
        for _ in 0..opts.single_steps {
            plant.step(black_box(&hover))?;
        }
        single.push(opts.single_steps as f64 / start.elapsed().as_secs_f64() / 1e6);
        black_box(plant.state());
    }

    let cmds: Vec<f64> = hover
        .iter()
        .copied()
        .cycle()
        .take(n * opts.batch_envs)
        .collect();
    let mut rows = vec![BenchRow::new(
        format!("plant single vehicle, 1 thread ({tag})"),
        median(&mut single),
        "M veh-steps/s",
        None,
    )];
    for (threads, target) in [(1usize, 5.0), (2, 10.0)] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| PlantError::Config(format!("rayon pool: {e}")))?;
        let mut batch = BatchPlant::new(airframe, config, opts.batch_envs)?;
        let mut rates = Vec::with_capacity(opts.repeats);
        pool.install(|| -> Result<(), PlantError> {
            for _ in 0..opts.repeats {
                for env in 0..opts.batch_envs {
                    batch.reset_with_thrusts(env, VehicleState::default(), &hover)?;
                }
                let start = Instant::now();
                for _ in 0..opts.batch_steps {
                    batch.step(black_box(&cmds))?;
                }
                let steps = (opts.batch_steps * opts.batch_envs) as f64;
                rates.push(steps / start.elapsed().as_secs_f64() / 1e6);
            }
            Ok(())
        })?;
        black_box(batch.state(0)?);
        rows.push(BenchRow::new(
            format!(
                "plant batch {} vehicles, {threads} thread(s) ({tag})",
                opts.batch_envs
            ),
            median(&mut rates),
            "M veh-steps/s",
            Some(target),
        ));
    }
    Ok(rows)
}

/// Sizes of the QP labelling benchmark.
#[derive(Clone, Copy, Debug)]
pub struct QpBenchOptions {
    /// Wrenches labelled per repeat.
    pub samples: usize,
    /// Solves of the clarabel reference per repeat.
    pub reference_samples: usize,
    /// Timed repeats (the median is reported).
    pub repeats: usize,
}

impl QpBenchOptions {
    /// The full run.
    pub fn full() -> Self {
        QpBenchOptions {
            samples: 200_000,
            reference_samples: 2_000,
            repeats: 5,
        }
    }

    /// A short run.
    pub fn quick() -> Self {
        QpBenchOptions {
            samples: 20_000,
            reference_samples: 300,
            repeats: 5,
        }
    }
}

/// QP labelling rows for one airframe: bounded-expert labels per second
/// (thousands) on 1 and 2 threads through [`Labeler`] (the exact active-set
/// path), and the clarabel two-stage reference on one thread, for wrenches
/// drawn uniformly in the PCA box (the allocation training distribution,
/// paper §III-B-1). `target` applies to the 2-thread row.
pub fn qp_rows(
    airframe: &Airframe,
    opts: &QpBenchOptions,
    target: Option<f64>,
) -> Result<Vec<BenchRow>, AllocationError> {
    let problem = AllocationProblem::from_airframe(airframe);
    let wrench_box = WrenchBox::of(&problem)?;
    let mut rng = StdRng::seed_from_u64(1);
    let wrenches: Vec<Wrench> = (0..opts.samples)
        .map(|_| wrench_box.to_wrench(&std::array::from_fn(|_| rng.random_range(-1.0..=1.0))))
        .collect();
    let n = problem.rotor_count();
    let labeler = Labeler::new(problem.clone(), LabelKind::Bounded)?;
    let mut out = vec![0.0; wrenches.len() * n];
    let mut rows = Vec::new();
    for (threads, target) in [(1usize, None), (2, target)] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| AllocationError::InvalidProblem(format!("rayon pool: {e}")))?;
        let mut rates = Vec::with_capacity(opts.repeats);
        for _ in 0..opts.repeats {
            let start = Instant::now();
            let report = pool.install(|| labeler.label(black_box(&wrenches), &mut out))?;
            rates.push(report.samples as f64 / start.elapsed().as_secs_f64() / 1e3);
        }
        rows.push(BenchRow::new(
            format!(
                "QP labels, bounded, active set, {threads} thread(s) ({}, PCA-box samples)",
                airframe.name
            ),
            median(&mut rates),
            "k labels/s",
            target,
        ));
    }
    let mut reference = QpExpert::bounded(problem)?;
    let mut u = vec![0.0; n];
    let mut rates = Vec::with_capacity(opts.repeats);
    for _ in 0..opts.repeats {
        let start = Instant::now();
        for w in wrenches.iter().take(opts.reference_samples) {
            reference.allocate_into(w, &mut u)?;
        }
        rates.push(
            opts.reference_samples.min(wrenches.len()) as f64 / start.elapsed().as_secs_f64() / 1e3,
        );
    }
    rows.push(BenchRow::new(
        format!(
            "QP solves, bounded, clarabel two-stage reference, 1 thread ({})",
            airframe.name
        ),
        median(&mut rates),
        "k labels/s",
        None,
    ));
    Ok(rows)
}

/// Cost of one single-sample run of the shipped allocation nets of `models`
/// (`models/<airframe>/`) through the runtime's [`OnnxNet`] (the engine it
/// picked is in the label), in ns per call: the figure the control tick pays.
pub fn runtime_rows(
    airframe: &Airframe,
    models: &std::path::Path,
) -> Result<Vec<BenchRow>, Box<dyn std::error::Error + Send + Sync>> {
    use wrenchpilot::policy::{AllocationKind, NetAllocator};
    let problem = AllocationProblem::from_airframe(airframe);
    let wrench_box = WrenchBox::of(&problem)?;
    let mut rng = StdRng::seed_from_u64(2);
    let wrenches: Vec<Wrench> = (0..1000)
        .map(|_| wrench_box.to_wrench(&std::array::from_fn(|_| rng.random_range(-1.0..=1.0))))
        .collect();
    let mut u = vec![0.0; problem.rotor_count()];
    let mut rows = Vec::new();
    for kind in [AllocationKind::Unconstrained, AllocationKind::Constrained] {
        let mut net = NetAllocator::load(models, kind, airframe)?;
        let engine = net.net().engine();
        let mut times = Vec::with_capacity(11);
        for _ in 0..11 {
            let start = Instant::now();
            for w in &wrenches {
                // Residual-free inputs from the box; errors cannot occur on
                // finite inputs, and would only shorten the timing.
                let _ = net.allocate_into(black_box(w), &mut u);
            }
            times.push(start.elapsed().as_nanos() as f64 / wrenches.len() as f64);
        }
        rows.push(BenchRow::new(
            format!(
                "allocation net {} ({}), runtime engine {engine}, batch 1, incl. box mapping",
                kind.name(),
                airframe.name
            ),
            median(&mut times),
            "ns/call",
            None,
        ));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_table() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&mut []).is_nan());
        let rows = [
            BenchRow::new("a", 6.0, "M/s", Some(5.0)),
            BenchRow::new("long name", 4.0, "M/s", Some(5.0)),
            BenchRow::new("c", 1.0, "ms", None),
        ];
        let t = format_table(&rows);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(
            lines[1].ends_with("yes") && lines[2].ends_with("NO") && lines[3].ends_with('-'),
            "{t}"
        );
        // A maximum: 50 s against ≤ 60 s passes, 70 s fails.
        let fast = BenchRow::at_most("t", 50.0, "s", 60.0);
        let slow = BenchRow::at_most("t", 70.0, "s", 60.0);
        assert_eq!(
            (fast.meets_target(), slow.meets_target()),
            (Some(true), Some(false))
        );
        assert!(format_table(&[fast]).contains("≤ 60"));
    }
}
