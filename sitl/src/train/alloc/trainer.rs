//! Supervised training of an allocation net on QP-expert labels: minibatch
//! Adam on the mean squared error, cosine learning-rate decay, validation on
//! held-out samples every epoch with the Table II error measures.

use std::time::Instant;

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use serde::Serialize;

use super::Accuracy;
use super::dataset::{ALLOC_INPUTS, AllocDataset};
use crate::nn::{Activation, Adam, AdamConfig, ChunkedGrads, Mlp, MlpShape, Workspace, mse_scaled};

/// Rows per gradient chunk (fixed, so results do not depend on threads).
pub const CHUNK_ROWS: usize = 256;

/// The paper's unconstrained allocation net: 6 → 32 → n, no activations.
pub fn unconstrained_shape(rotors: usize) -> MlpShape {
    MlpShape::new(
        ALLOC_INPUTS,
        [(32, Activation::Identity), (rotors, Activation::Identity)],
    )
}

/// The paper's constrained allocation net: three hidden layers of 100
/// LeakyReLU units, linear output.
pub fn constrained_shape(rotors: usize) -> MlpShape {
    MlpShape::new(
        ALLOC_INPUTS,
        [
            (100, Activation::LEAKY_RELU),
            (100, Activation::LEAKY_RELU),
            (100, Activation::LEAKY_RELU),
            (rotors, Activation::Identity),
        ],
    )
}

/// Hyper-parameters of a supervised run.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SupervisedConfig {
    /// Passes over the training set.
    pub epochs: usize,
    /// Minibatch rows.
    pub batch: usize,
    /// Initial learning rate.
    pub lr: f64,
    /// Learning rate at the end of the cosine decay.
    pub lr_final: f64,
    /// Seed of the shuffling.
    pub seed: u64,
}

/// One line of the learning curve.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct EpochRecord {
    /// Epoch number, from 1.
    pub epoch: usize,
    /// Mean training MSE over the epoch (normalized thrust²).
    pub train_mse: f64,
    /// Validation error after the epoch.
    pub validation: Accuracy,
    /// Learning rate used in the epoch's last step.
    pub lr: f64,
    /// Wall time since the start of training, s.
    pub elapsed_s: f64,
}

/// Predicts normalized thrusts for every sample of `data` (f64 output).
pub fn predict(mlp: &Mlp<f32>, data: &AllocDataset) -> Vec<f64> {
    let rows = 4096;
    let mut ws: Workspace<f32> = mlp.workspace(rows);
    let mut out = Vec::with_capacity(data.len() * data.outputs);
    for chunk in data.inputs.chunks(rows * ALLOC_INPUTS) {
        out.extend(mlp.forward(chunk, &mut ws).iter().map(|v| *v as f64));
    }
    out
}

/// Trains `mlp` with `adam` (whose learning rate the schedule overwrites),
/// calling `on_epoch` after every epoch. Deterministic for a seed and
/// independent of the number of rayon threads.
pub fn train_supervised(
    mlp: &mut Mlp<f32>,
    adam: &mut Adam<f32>,
    train: &AllocDataset,
    validation: &AllocDataset,
    config: &SupervisedConfig,
    mut on_epoch: impl FnMut(&EpochRecord),
) -> Vec<EpochRecord> {
    let n_out = train.outputs;
    let mut rng = StdRng::seed_from_u64(config.seed);
    let mut order: Vec<usize> = (0..train.len()).collect();
    let mut xb = vec![0.0f32; config.batch * ALLOC_INPUTS];
    let mut yb = vec![0.0f32; config.batch * n_out];
    let mut grads = mlp.zero_grads();
    let mut chunks = ChunkedGrads::new(CHUNK_ROWS);
    let steps_per_epoch = train.len().div_ceil(config.batch);
    let total_steps = (steps_per_epoch * config.epochs).max(1);
    let start = Instant::now();
    let mut curve = Vec::with_capacity(config.epochs);
    let mut step = 0usize;
    for epoch in 1..=config.epochs {
        order.shuffle(&mut rng);
        let mut loss_sum = 0.0;
        let mut lr = config.lr;
        for batch_idx in order.chunks(config.batch) {
            let rows = batch_idx.len();
            for (r, &s) in batch_idx.iter().enumerate() {
                xb[r * ALLOC_INPUTS..(r + 1) * ALLOC_INPUTS]
                    .copy_from_slice(&train.inputs[s * ALLOC_INPUTS..(s + 1) * ALLOC_INPUTS]);
                yb[r * n_out..(r + 1) * n_out]
                    .copy_from_slice(&train.targets[s * n_out..(s + 1) * n_out]);
            }
            let (x, y) = (&xb[..rows * ALLOC_INPUTS], &yb[..rows * n_out]);
            let elements = rows * n_out;
            let loss = chunks.compute(mlp, rows, &mut grads, |net, range, slot| {
                let pred = net.forward(
                    &x[range.start * ALLOC_INPUTS..range.end * ALLOC_INPUTS],
                    &mut slot.ws,
                );
                let target = &y[range.start * n_out..range.end * n_out];
                slot.scratch.resize(pred.len(), 0.0);
                let l = mse_scaled(pred, target, &mut slot.scratch, elements);
                let d = std::mem::take(&mut slot.scratch);
                net.backward(&mut slot.ws, &d, &mut slot.grads, None);
                slot.scratch = d;
                l
            });
            let progress = step as f64 / total_steps as f64;
            lr = config.lr_final
                + 0.5
                    * (config.lr - config.lr_final)
                    * (1.0 + (std::f64::consts::PI * progress).cos());
            adam.set_lr(lr);
            adam.step(mlp.params_mut(), &grads);
            loss_sum += loss * rows as f64;
            step += 1;
        }
        let pred = predict(mlp, validation);
        let record = EpochRecord {
            epoch,
            train_mse: loss_sum / train.len().max(1) as f64,
            validation: Accuracy::measure(&pred, &validation.targets_f64, validation.outputs),
            lr,
            elapsed_s: start.elapsed().as_secs_f64(),
        };
        on_epoch(&record);
        curve.push(record);
    }
    curve
}

/// A fresh Adam for `mlp` with PyTorch's defaults and learning rate `lr`.
pub fn adam_for(mlp: &Mlp<f32>, lr: f64) -> Adam<f32> {
    Adam::for_mlp(AdamConfig::with_lr(lr), mlp)
}
