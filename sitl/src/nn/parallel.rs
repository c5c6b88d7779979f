//! Data-parallel gradients over a batch, bit-identical for any number of
//! threads: the batch is cut into chunks of a fixed number of rows (not
//! depending on the thread count), each chunk's gradient is computed on the
//! rayon pool into its own buffer with its own workspace, and the chunk
//! gradients are summed in chunk order.

use std::ops::Range;

use rayon::prelude::*;

use super::{Mlp, MlpShape, Scalar, Workspace, loss};

/// What one chunk's computation gets: a workspace, a zeroed gradient
/// buffer to accumulate into, and a scratch vector (e.g. for `∂L/∂y`; it
/// keeps its capacity between calls).
#[derive(Clone, Debug)]
pub struct ChunkSlot<T> {
    /// Workspace for the net, sized for one chunk.
    pub ws: Workspace<T>,
    /// Gradient of this chunk, flat parameter layout, zeroed before the call.
    pub grads: Vec<T>,
    /// Free scratch space for the closure.
    pub scratch: Vec<T>,
    loss: f64,
}

/// Per-chunk buffers for [`ChunkedGrads::compute`], kept between calls so
/// that steady-state minibatches allocate no buffers of ours.
#[derive(Clone, Debug)]
pub struct ChunkedGrads<T> {
    chunk_rows: usize,
    shape: Option<MlpShape>,
    slots: Vec<ChunkSlot<T>>,
    used: usize,
}

impl<T: Scalar> ChunkedGrads<T> {
    /// Chunks of `chunk_rows` rows (the last one may be shorter).
    ///
    /// # Panics
    /// If `chunk_rows == 0`.
    pub fn new(chunk_rows: usize) -> Self {
        assert!(chunk_rows > 0, "ChunkedGrads: chunk_rows must be > 0");
        ChunkedGrads {
            chunk_rows,
            shape: None,
            slots: Vec::new(),
            used: 0,
        }
    }

    /// Rows per chunk.
    pub fn chunk_rows(&self) -> usize {
        self.chunk_rows
    }

    /// The chunk slots of the last [`ChunkedGrads::compute`], in chunk
    /// order: a caller that accumulated extra quantities in `scratch`
    /// reduces them here in a fixed order.
    pub fn last_slots(&self) -> &[ChunkSlot<T>] {
        &self.slots[..self.used]
    }

    /// Gradient of a loss over `batch` rows: calls `f(mlp, rows, slot)` for
    /// every chunk `rows` (in parallel on the current rayon pool); `f`
    /// accumulates the chunk's gradient into `slot.grads` (typically
    /// `forward` on the chunk's rows, loss gradient, `backward`) and returns
    /// the chunk's loss contribution. Writes the sum of chunk gradients,
    /// taken in chunk order, into `grads` (overwritten) and returns the sum
    /// of the chunk losses (also in chunk order). The result does not depend
    /// on the number of threads.
    ///
    /// # Panics
    /// If `grads.len() != mlp.param_count()`.
    pub fn compute<F>(&mut self, mlp: &Mlp<T>, batch: usize, grads: &mut [T], f: F) -> f64
    where
        F: Fn(&Mlp<T>, Range<usize>, &mut ChunkSlot<T>) -> f64 + Sync,
    {
        assert_eq!(grads.len(), mlp.param_count(), "ChunkedGrads: grads length");
        if self.shape.as_ref() != Some(mlp.shape()) {
            self.slots.clear();
            self.shape = Some(mlp.shape().clone());
        }
        let n_chunks = batch.div_ceil(self.chunk_rows);
        while self.slots.len() < n_chunks {
            self.slots.push(ChunkSlot {
                ws: mlp.workspace(self.chunk_rows),
                grads: mlp.zero_grads(),
                scratch: Vec::new(),
                loss: 0.0,
            });
        }
        let rows = self.chunk_rows;
        self.used = n_chunks;
        let slots = &mut self.slots[..n_chunks];
        slots.par_iter_mut().enumerate().for_each(|(c, slot)| {
            slot.grads.fill(T::ZERO);
            let range = c * rows..((c + 1) * rows).min(batch);
            slot.loss = f(mlp, range, slot);
        });
        // Reduce in chunk order for every parameter (parallel over
        // parameter blocks: the per-element order stays fixed).
        const BLOCK: usize = 1024;
        let slots = &self.slots[..n_chunks];
        grads
            .par_chunks_mut(BLOCK)
            .enumerate()
            .for_each(|(b, out)| {
                out.fill(T::ZERO);
                let range = b * BLOCK..b * BLOCK + out.len();
                for slot in slots {
                    for (o, g) in out.iter_mut().zip(&slot.grads[range.clone()]) {
                        *o += *g;
                    }
                }
            });
        slots.iter().map(|s| s.loss).sum()
    }

    /// Mean squared error of `mlp` on `inputs` (row-major
    /// `[batch × inputs]`) against `targets` (`[batch × outputs]`), mean over
    /// all `batch × outputs` elements: writes its gradient into `grads`
    /// (overwritten) and returns the loss.
    ///
    /// # Panics
    /// If the lengths do not fit the net.
    pub fn mse(&mut self, mlp: &Mlp<T>, inputs: &[T], targets: &[T], grads: &mut [T]) -> f64 {
        let (n_in, n_out) = (mlp.inputs(), mlp.outputs());
        let batch = inputs.len() / n_in;
        assert_eq!(
            inputs.len(),
            batch * n_in,
            "ChunkedGrads::mse: inputs length"
        );
        assert_eq!(
            targets.len(),
            batch * n_out,
            "ChunkedGrads::mse: targets length"
        );
        let total = batch * n_out;
        self.compute(mlp, batch, grads, |mlp, rows, slot| {
            let x = &inputs[rows.start * n_in..rows.end * n_in];
            let t = &targets[rows.start * n_out..rows.end * n_out];
            slot.scratch.resize(t.len(), T::ZERO);
            let y = mlp.forward(x, &mut slot.ws);
            let l = loss::mse_scaled(y, t, &mut slot.scratch, total);
            mlp.backward(&mut slot.ws, &slot.scratch, &mut slot.grads, None);
            l
        })
    }
}
