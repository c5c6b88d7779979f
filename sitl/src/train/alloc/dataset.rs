//! Supervised data for allocation nets (paper §III-B-1): box coordinates
//! drawn uniformly in `[−1, 1]⁶`, mapped through the PCA box to wrenches and
//! labelled by the QP expert. Targets are thrusts normalized to the thrust
//! range: `x_i = (u_i − u_min,i) / (u_max,i − u_min,i)` (in `[0, 1]` for the
//! bounded expert; the unbounded one may leave it).

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::allocation::{
    AllocationError, AllocationProblem, LabelKind, LabelReport, Labeler, WrenchBox,
};
use wrenchpilot::wrench::Wrench;

/// Inputs of an allocation net: the six box coordinates.
pub const ALLOC_INPUTS: usize = 6;

/// A labelled sample set, row-major `f32` ready for training.
#[derive(Clone, Debug)]
pub struct AllocDataset {
    /// Box coordinates, `len × 6`.
    pub inputs: Vec<f32>,
    /// Normalized thrust targets, `len × n`.
    pub targets: Vec<f32>,
    /// The same targets in f64 (for exact fits and error evaluation).
    pub targets_f64: Vec<f64>,
    /// The same inputs in f64.
    pub inputs_f64: Vec<f64>,
    /// Number of rotors n.
    pub outputs: usize,
    /// What the labeller did.
    pub report: LabelReport,
}

impl AllocDataset {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.inputs.len() / ALLOC_INPUTS
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.inputs.is_empty()
    }
}

/// Draws `count` box coordinates with `seed`, labels them with the expert of
/// `kind` (on rayon's current pool) and normalizes the thrusts.
pub fn sample_dataset(
    problem: &AllocationProblem,
    wrench_box: &WrenchBox,
    kind: LabelKind,
    count: usize,
    seed: u64,
) -> Result<AllocDataset, AllocationError> {
    let n = problem.rotor_count();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut inputs_f64 = Vec::with_capacity(count * ALLOC_INPUTS);
    let mut wrenches: Vec<Wrench> = Vec::with_capacity(count);
    for _ in 0..count {
        let c: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
        inputs_f64.extend_from_slice(&c);
        wrenches.push(wrench_box.to_wrench(&c));
    }
    let mut thrusts = vec![0.0; count * n];
    let report = Labeler::new(problem.clone(), kind)?.label(&wrenches, &mut thrusts)?;
    let targets_f64: Vec<f64> = thrusts
        .chunks(n)
        .flat_map(|u| {
            (0..n).map(move |i| (u[i] - problem.thrust_min()[i]) / problem.thrust_range(i))
        })
        .collect();
    Ok(AllocDataset {
        inputs: inputs_f64.iter().map(|v| *v as f32).collect(),
        targets: targets_f64.iter().map(|v| *v as f32).collect(),
        targets_f64,
        inputs_f64,
        outputs: n,
        report,
    })
}
