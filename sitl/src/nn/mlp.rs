//! The multilayer perceptron: parameters in one flat vector, batched forward
//! and backward passes through a reusable [`Workspace`].

use std::ops::Range;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::layer_ops::LayerDims;
use super::{Activation, MlpShape, NnError, Scalar};

/// A dense feed-forward network `y = f_L(W_L … f_1(W_1 x + b_1) … + b_L)`.
///
/// All parameters live in one flat vector (see [`Mlp::params`]), layer by
/// layer: the weight of layer `i`, row-major `[outputs × inputs]` (PyTorch
/// `nn.Linear.weight` layout), then its bias `[outputs]`. Gradients and Adam
/// moments use the same layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp<T> {
    shape: MlpShape,
    params: Vec<T>,
    /// Start of layer `i`'s weight in `params`; `offsets[L] = params.len()`.
    offsets: Vec<usize>,
}

/// Read-only view of one dense layer (what the ONNX exporter needs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LayerView<'a, T> {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    /// Activation after the affine map.
    pub activation: Activation,
    /// Row-major `[outputs × inputs]`: `weight[o·inputs + i]` multiplies input `i`
    /// into output `o`.
    pub weight: &'a [T],
    /// `[outputs]`.
    pub bias: &'a [T],
}

fn offsets_of(shape: &MlpShape) -> Vec<usize> {
    let mut offsets = Vec::with_capacity(shape.layers.len() + 1);
    let mut at = 0;
    for i in 0..shape.layers.len() {
        offsets.push(at);
        at += (shape.layer_inputs(i) + 1) * shape.layers[i].outputs;
    }
    offsets.push(at);
    offsets
}

impl<T: Scalar> Mlp<T> {
    /// A net with seeded PyTorch-default initialisation: every weight and
    /// bias of a layer with `fan_in` inputs drawn independently from
    /// `U(−1/√fan_in, 1/√fan_in)` (what `nn.Linear.reset_parameters` gives).
    /// The draws are made in `f64` from `StdRng::seed_from_u64(seed)` and
    /// rounded to `T`, so the same seed gives the same net (an `f32` net is
    /// the rounded `f64` one).
    ///
    /// # Panics
    /// If `shape` is invalid ([`MlpShape::validate`]).
    pub fn new(shape: MlpShape, seed: u64) -> Self {
        if let Err(e) = shape.validate() {
            panic!("Mlp::new: {e}");
        }
        let mut rng = StdRng::seed_from_u64(seed);
        let offsets = offsets_of(&shape);
        let mut params = Vec::with_capacity(shape.param_count());
        for i in 0..shape.layers.len() {
            let fan_in = shape.layer_inputs(i);
            let bound = 1.0 / (fan_in as f64).sqrt();
            let n = (fan_in + 1) * shape.layers[i].outputs;
            params.extend((0..n).map(|_| T::from_f64(rng.random_range(-bound..bound))));
        }
        Mlp {
            shape,
            params,
            offsets,
        }
    }

    /// A net from given parameters in the flat layout of [`Mlp::params`].
    pub fn from_params(shape: MlpShape, params: Vec<T>) -> Result<Self, NnError> {
        shape.validate()?;
        if params.len() != shape.param_count() {
            return Err(NnError::ParamCount {
                shape: shape.to_string(),
                expected: shape.param_count(),
                found: params.len(),
            });
        }
        let offsets = offsets_of(&shape);
        Ok(Mlp {
            shape,
            params,
            offsets,
        })
    }

    /// The same net with parameters converted to `U` (through `f64`).
    pub fn cast<U: Scalar>(&self) -> Mlp<U> {
        Mlp {
            shape: self.shape.clone(),
            params: self
                .params
                .iter()
                .map(|p| U::from_f64(p.to_f64()))
                .collect(),
            offsets: self.offsets.clone(),
        }
    }

    /// The architecture.
    pub fn shape(&self) -> &MlpShape {
        &self.shape
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.shape.inputs
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        self.shape.outputs()
    }

    /// Number of dense layers.
    pub fn layer_count(&self) -> usize {
        self.shape.layers.len()
    }

    /// Number of parameters (length of [`Mlp::params`] and of gradients).
    pub fn param_count(&self) -> usize {
        self.params.len()
    }

    /// All parameters, flat (layout in the type's documentation).
    pub fn params(&self) -> &[T] {
        &self.params
    }

    /// All parameters, mutable (for optimizers).
    pub fn params_mut(&mut self) -> &mut [T] {
        &mut self.params
    }

    /// Range of layer `i`'s weight `[outputs × inputs]` in the flat layout.
    pub fn weight_range(&self, i: usize) -> Range<usize> {
        let start = self.offsets[i];
        start..start + self.shape.layers[i].outputs * self.shape.layer_inputs(i)
    }

    /// Range of layer `i`'s bias `[outputs]` in the flat layout.
    pub fn bias_range(&self, i: usize) -> Range<usize> {
        self.weight_range(i).end..self.offsets[i + 1]
    }

    /// View of layer `i`.
    ///
    /// # Panics
    /// If `i ≥ layer_count()`.
    pub fn layer(&self, i: usize) -> LayerView<'_, T> {
        LayerView {
            inputs: self.shape.layer_inputs(i),
            outputs: self.shape.layers[i].outputs,
            activation: self.shape.layers[i].activation,
            weight: &self.params[self.weight_range(i)],
            bias: &self.params[self.bias_range(i)],
        }
    }

    /// A zeroed gradient buffer (`param_count()` elements).
    pub fn zero_grads(&self) -> Vec<T> {
        vec![T::ZERO; self.params.len()]
    }

    /// A workspace for this net's shape, sized for `max_batch` rows.
    pub fn workspace(&self, max_batch: usize) -> Workspace<T> {
        Workspace::new(&self.shape, max_batch)
    }

    /// Batched forward pass. `input` is row-major `[batch × inputs]`; the
    /// returned slice is row-major `[batch × outputs]` inside `ws`, which
    /// also keeps what [`Mlp::backward`] needs. In `f32`, allocates only
    /// when `ws` must grow to a larger batch than it has seen (the `f64`
    /// path's `matrixmultiply` allocates a packing buffer per layer).
    ///
    /// # Panics
    /// If `input.len()` is not a multiple of `inputs()`, or `ws` was made
    /// for another shape.
    pub fn forward<'w>(&self, input: &[T], ws: &'w mut Workspace<T>) -> &'w [T] {
        let n_in = self.shape.inputs;
        assert!(
            input.len() % n_in == 0,
            "Mlp::forward: input length {} is not a multiple of {n_in} inputs",
            input.len()
        );
        let batch = input.len() / n_in;
        ws.prepare(&self.shape, batch);
        ws.input[..input.len()].copy_from_slice(input);
        for l in 0..self.layer_count() {
            let layer = self.layer(l);
            let (before, rest) = ws.acts.split_at_mut(l);
            let x: &[T] = if l == 0 {
                &ws.input[..batch * n_in]
            } else {
                &before[l - 1][..batch * layer.inputs]
            };
            let y = &mut rest[0][..batch * layer.outputs];
            let dims = LayerDims {
                batch,
                inputs: layer.inputs,
                outputs: layer.outputs,
            };
            T::dense_forward(x, layer.weight, layer.bias, dims, y, &mut ws.scratch);
            activate(layer.activation, y);
        }
        ws.batch = batch;
        &ws.acts[self.layer_count() - 1][..batch * self.outputs()]
    }

    /// Batched backward pass through the last [`Mlp::forward`] on `ws`.
    ///
    /// `d_output` is `∂L/∂y`, row-major `[batch × outputs]` (any upstream
    /// gradient, e.g. of a loss summed or averaged over the batch as the
    /// caller chooses). Adds `∂L/∂θ` to `grads` (flat layout of
    /// [`Mlp::params`], accumulated, not overwritten). If `d_input` is
    /// given, writes `∂L/∂x` there, row-major `[batch × inputs]`
    /// (overwritten).
    ///
    /// # Panics
    /// If no forward pass was made on `ws` with this shape, or a slice has
    /// the wrong length.
    pub fn backward(
        &self,
        ws: &mut Workspace<T>,
        d_output: &[T],
        grads: &mut [T],
        d_input: Option<&mut [T]>,
    ) {
        let batch = ws.batch;
        assert!(
            batch > 0 && ws.widths_match(&self.shape),
            "Mlp::backward: no forward pass on this workspace"
        );
        let n_layers = self.layer_count();
        assert_eq!(
            d_output.len(),
            batch * self.outputs(),
            "Mlp::backward: d_output length"
        );
        assert_eq!(
            grads.len(),
            self.params.len(),
            "Mlp::backward: grads length"
        );
        let Workspace {
            input,
            acts,
            delta_a,
            delta_b,
            scratch,
            ..
        } = ws;
        let (mut cur, mut next) = (delta_a, delta_b);
        let out = self.outputs();
        cur[..batch * out].copy_from_slice(d_output);
        let top = self.shape.layers[n_layers - 1].activation;
        scale_by_derivative(
            top,
            &acts[n_layers - 1][..batch * out],
            &mut cur[..batch * out],
        );
        let mut d_input = d_input;
        for l in (0..n_layers).rev() {
            let layer = self.layer(l);
            let (n_i, n_o) = (layer.inputs, layer.outputs);
            // `cur` holds ∂L/∂z of layer l, z = W x + b (pre-activation).
            let dz = &cur[..batch * n_o];
            let x: &[T] = if l == 0 {
                &input[..batch * n_i]
            } else {
                &acts[l - 1][..batch * n_i]
            };
            let (g_w, g_b) = grads[self.offsets[l]..self.offsets[l + 1]].split_at_mut(n_o * n_i);
            // ∂L/∂W[o×i] += dZᵀ[o×b] · X[b×i]
            let dims = LayerDims {
                batch,
                inputs: n_i,
                outputs: n_o,
            };
            T::dense_weight_grad(dz, x, dims, g_w, scratch);
            for row in dz.chunks_exact(n_o) {
                for (g, d) in g_b.iter_mut().zip(row) {
                    *g += *d;
                }
            }
            // ∂L/∂X[b×i] = dZ[b×o] · W[o×i]
            let target: &mut [T] = if l > 0 {
                &mut next[..batch * n_i]
            } else if let Some(di) = d_input.as_deref_mut() {
                assert_eq!(di.len(), batch * n_i, "Mlp::backward: d_input length");
                di
            } else {
                break;
            };
            T::dense_input_grad(dz, layer.weight, dims, target, scratch);
            if l > 0 {
                let act = self.shape.layers[l - 1].activation;
                scale_by_derivative(act, &acts[l - 1][..batch * n_i], &mut next[..batch * n_i]);
                std::mem::swap(&mut cur, &mut next);
            }
        }
    }
}

/// `y ← f(y)` element-wise.
pub(crate) fn activate<T: Scalar>(act: Activation, y: &mut [T]) {
    match act {
        Activation::Identity => {}
        Activation::Tanh => T::tanh_in_place(y),
        Activation::LeakyRelu { alpha } => {
            // A select, not a branch: signs are random, and it vectorises.
            let a = T::from_f64(alpha);
            for v in y.iter_mut() {
                let x = *v;
                *v = if x < T::ZERO { x * a } else { x };
            }
        }
    }
}

/// `d ← d ⊙ f'(x)` with `f'` expressed through the outputs `y = f(x)`.
fn scale_by_derivative<T: Scalar>(act: Activation, y: &[T], d: &mut [T]) {
    match act {
        Activation::Identity => {}
        Activation::Tanh => {
            for (d, &y) in d.iter_mut().zip(y) {
                *d *= T::ONE - y * y;
            }
        }
        Activation::LeakyRelu { alpha } => {
            // Slope > 0 keeps the sign, so `y < 0` ⇔ `x < 0`.
            let a = T::from_f64(alpha);
            for (d, &y) in d.iter_mut().zip(y) {
                let g = *d;
                *d = if y < T::ZERO { g * a } else { g };
            }
        }
    }
}

/// Buffers of the forward and backward passes of one net shape: the batch
/// input, each layer's outputs and two gradient buffers, all sized for the
/// largest batch seen so far. One per thread; reuse it across calls so the
/// passes do not allocate.
#[derive(Clone, Debug)]
pub struct Workspace<T> {
    /// Layer widths: inputs, then each layer's outputs.
    widths: Vec<usize>,
    /// Rows the buffers hold.
    capacity: usize,
    /// Rows of the last forward pass (0: none yet).
    batch: usize,
    input: Vec<T>,
    acts: Vec<Vec<T>>,
    delta_a: Vec<T>,
    delta_b: Vec<T>,
    /// Free space of the layer products (weight panels, padded inputs).
    scratch: Vec<T>,
}

impl<T: Scalar> Workspace<T> {
    /// Buffers for nets of `shape`, sized for batches up to `max_batch` rows
    /// (they grow on demand beyond).
    pub fn new(shape: &MlpShape, max_batch: usize) -> Self {
        let mut ws = Workspace {
            widths: std::iter::once(shape.inputs)
                .chain(shape.layers.iter().map(|l| l.outputs))
                .collect(),
            capacity: 0,
            batch: 0,
            input: Vec::new(),
            acts: vec![Vec::new(); shape.layers.len()],
            delta_a: Vec::new(),
            delta_b: Vec::new(),
            scratch: Vec::new(),
        };
        ws.grow(max_batch);
        ws
    }

    /// Rows the buffers currently hold without growing.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Rows of the last forward pass (0 before the first).
    pub fn batch(&self) -> usize {
        self.batch
    }

    fn widths_match(&self, shape: &MlpShape) -> bool {
        self.widths.len() == shape.layers.len() + 1
            && self.widths[0] == shape.inputs
            && self.widths[1..]
                .iter()
                .zip(&shape.layers)
                .all(|(w, l)| *w == l.outputs)
    }

    fn prepare(&mut self, shape: &MlpShape, batch: usize) {
        assert!(
            self.widths_match(shape),
            "workspace made for widths {:?}, used with shape {shape}",
            self.widths
        );
        self.batch = 0;
        if batch > self.capacity {
            self.grow(batch);
        }
    }

    fn grow(&mut self, rows: usize) {
        let max_w = self.widths.iter().copied().max().unwrap_or(0);
        self.input.resize(rows * self.widths[0], T::ZERO);
        for (a, w) in self.acts.iter_mut().zip(&self.widths[1..]) {
            a.resize(rows * w, T::ZERO);
        }
        self.delta_a.resize(rows * max_w, T::ZERO);
        self.delta_b.resize(rows * max_w, T::ZERO);
        self.capacity = rows;
    }
}
