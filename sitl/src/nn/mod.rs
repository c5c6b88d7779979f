//! Small neural networks of our own: dense layers, batched forward and
//! backward passes, Adam with exportable state, checkpoints, ONNX export.
//!
//! - [`Mlp<T>`](Mlp) over [`Scalar`] `f32` (training, inference) or `f64`
//!   (gradient checks): parameters in one flat vector, weight row-major
//!   `[outputs × inputs]` then bias per layer (PyTorch `nn.Linear`).
//! - [`Mlp::forward`] / [`Mlp::backward`] on row-major batches through a
//!   reusable [`Workspace`]: `f32` layers through our register-tiled kernel
//!   (`kernel.rs`), `f64` through `matrixmultiply` GEMMs (the reference in
//!   tests). The `f32` passes allocate nothing once the workspace has grown
//!   to the batch (`tests/nn_no_alloc.rs`); `matrixmultiply` allocates one
//!   packing buffer per GEMM call on the `f64` path.
//! - [`Adam`] with its moments and step as plain data ([`AdamState`]),
//!   [`clip_global_norm`], [`mse`].
//! - [`ChunkedGrads`]: minibatch gradients on rayon, bit-identical for any
//!   thread count.
//! - [`checkpoint`]: safetensors + TOML.
//! - Training is deterministic for a seed: initialisation from
//!   [`Mlp::new`]'s seed, and every reduction in a fixed order.

mod activation;
mod adam;
mod bench;
pub mod checkpoint;
mod error;
mod kernel;
mod layer_ops;
mod loss;
mod mlp;
mod parallel;
mod scalar;
mod shape;
#[cfg(test)]
mod tests;

pub use activation::Activation;
pub use adam::{Adam, AdamConfig, AdamState, clip_global_norm, global_norm};
pub use bench::bench_rows;
pub use checkpoint::{CheckpointError, CheckpointMeta};
pub use error::NnError;
pub use loss::{mse, mse_scaled};
pub use mlp::{LayerView, Mlp, Workspace};
pub use parallel::{ChunkSlot, ChunkedGrads};
pub use scalar::{Scalar, tanh_f32};
pub use shape::{LayerSpec, MlpShape};
