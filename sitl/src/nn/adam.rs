//! Adam (Kingma & Ba 2015, PyTorch's formulation) with its moments and step
//! count as plain, saveable data, and gradient clipping by global norm.

use serde::{Deserialize, Serialize};

use super::{Mlp, MlpShape, NnError, Scalar};

/// Hyper-parameters of [`Adam`] (PyTorch defaults by [`Default`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Learning rate `α` (parameter units per unit of normalised gradient).
    pub lr: f64,
    /// Decay of the first moment `β₁`.
    pub beta1: f64,
    /// Decay of the second moment `β₂`.
    pub beta2: f64,
    /// `ε` added to `√v̂` in the denominator.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

impl AdamConfig {
    /// The defaults with learning rate `lr`.
    pub fn with_lr(lr: f64) -> Self {
        AdamConfig {
            lr,
            ..AdamConfig::default()
        }
    }
}

/// Everything Adam carries between steps, as plain data: hand it to another
/// net of the same shape ([`Adam::from_state_for`]) or save it in a
/// checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamState<T> {
    /// Hyper-parameters.
    pub config: AdamConfig,
    /// Steps taken so far (`t` of the bias corrections).
    pub step: u64,
    /// First moment, flat parameter layout.
    pub m: Vec<T>,
    /// Second moment, flat parameter layout.
    pub v: Vec<T>,
    /// Shape of the net the moments belong to, when known.
    pub shape: Option<MlpShape>,
}

/// The Adam optimizer over one flat parameter vector:
///
/// ```text
/// t ← t + 1
/// m ← β₁ m + (1 − β₁) g
/// v ← β₂ v + (1 − β₂) g²
/// θ ← θ − (α / (1 − β₁ᵗ)) · m / (√v / √(1 − β₂ᵗ) + ε)
/// ```
///
/// (PyTorch `torch.optim.Adam`, no weight decay, no amsgrad). The bias
/// corrections are computed in `f64`, the element updates in `T`.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam<T> {
    state: AdamState<T>,
}

impl<T: Scalar> Adam<T> {
    /// Fresh state (zero moments, step 0) for `len` parameters.
    pub fn new(config: AdamConfig, len: usize) -> Self {
        Adam {
            state: AdamState {
                config,
                step: 0,
                m: vec![T::ZERO; len],
                v: vec![T::ZERO; len],
                shape: None,
            },
        }
    }

    /// Fresh state for the parameters of `mlp`, remembering its shape.
    pub fn for_mlp(config: AdamConfig, mlp: &Mlp<T>) -> Self {
        let mut adam = Adam::new(config, mlp.param_count());
        adam.state.shape = Some(mlp.shape().clone());
        adam
    }

    /// Adam continuing from `state` (no checks; see [`Adam::from_state_for`]).
    ///
    /// # Panics
    /// If `state.m` and `state.v` differ in length.
    pub fn from_state(state: AdamState<T>) -> Self {
        assert_eq!(
            state.m.len(),
            state.v.len(),
            "Adam state: m and v lengths differ"
        );
        Adam { state }
    }

    /// Adam continuing from `state` for the net `mlp` (e.g. a library
    /// entry's optimizer handed to a new training run): the moments must
    /// have `mlp.param_count()` elements and, if `state` records a shape, it
    /// must equal `mlp`'s. The result records `mlp`'s shape.
    pub fn from_state_for(state: AdamState<T>, mlp: &Mlp<T>) -> Result<Self, NnError> {
        let n = mlp.param_count();
        if state.m.len() != n || state.v.len() != n {
            return Err(NnError::AdamLength {
                expected: n,
                found: state.m.len().min(state.v.len()),
                m: state.m.len(),
                v: state.v.len(),
            });
        }
        if let Some(shape) = &state.shape {
            if let Some(detail) = shape.mismatch(mlp.shape()) {
                return Err(NnError::AdamShape {
                    found: shape.to_string(),
                    expected: mlp.shape().to_string(),
                    detail,
                });
            }
        }
        let mut state = state;
        state.shape = Some(mlp.shape().clone());
        Ok(Adam { state })
    }

    /// A copy of the state.
    pub fn state(&self) -> AdamState<T> {
        self.state.clone()
    }

    /// The state, by value.
    pub fn into_state(self) -> AdamState<T> {
        self.state
    }

    /// Hyper-parameters.
    pub fn config(&self) -> AdamConfig {
        self.state.config
    }

    /// Changes the learning rate (e.g. for annealing), keeping the moments.
    pub fn set_lr(&mut self, lr: f64) {
        self.state.config.lr = lr;
    }

    /// Steps taken.
    pub fn step_count(&self) -> u64 {
        self.state.step
    }

    /// First moment (flat parameter layout).
    pub fn m(&self) -> &[T] {
        &self.state.m
    }

    /// Second moment (flat parameter layout).
    pub fn v(&self) -> &[T] {
        &self.state.v
    }

    /// Number of parameters this state is for.
    pub fn len(&self) -> usize {
        self.state.m.len()
    }

    /// Whether the state is for zero parameters.
    pub fn is_empty(&self) -> bool {
        self.state.m.is_empty()
    }

    /// One update of `params` from `grads` (both flat, `len()` elements).
    /// Allocates nothing.
    ///
    /// # Panics
    /// If a length differs from `len()`.
    pub fn step(&mut self, params: &mut [T], grads: &[T]) {
        let s = &mut self.state;
        assert_eq!(params.len(), s.m.len(), "Adam::step: params length");
        assert_eq!(grads.len(), s.m.len(), "Adam::step: grads length");
        s.step += 1;
        let c = s.config;
        let t = s.step as f64;
        let bc1 = 1.0 - c.beta1.powf(t);
        let bc2 = 1.0 - c.beta2.powf(t);
        let step_size = T::from_f64(c.lr / bc1);
        let bc2_sqrt = T::from_f64(bc2.sqrt());
        let (b1, b2) = (T::from_f64(c.beta1), T::from_f64(c.beta2));
        let (one_b1, one_b2) = (T::from_f64(1.0 - c.beta1), T::from_f64(1.0 - c.beta2));
        let eps = T::from_f64(c.eps);
        for i in 0..params.len() {
            let g = grads[i];
            let m = b1 * s.m[i] + one_b1 * g;
            let v = b2 * s.v[i] + one_b2 * g * g;
            s.m[i] = m;
            s.v[i] = v;
            let denom = v.sqrt() / bc2_sqrt + eps;
            params[i] -= step_size * (m / denom);
        }
    }
}

/// Euclidean norm of `grads`, accumulated in `f64` in index order.
pub fn global_norm<T: Scalar>(grads: &[T]) -> f64 {
    grads
        .iter()
        .map(|g| {
            let g = g.to_f64();
            g * g
        })
        .sum::<f64>()
        .sqrt()
}

/// Scales `grads` so that their global norm is at most `max_norm`
/// (PyTorch `clip_grad_norm_`: factor `max_norm / (norm + 1e-6)` when that
/// is below 1). Returns the norm before clipping. Allocates nothing.
pub fn clip_global_norm<T: Scalar>(grads: &mut [T], max_norm: f64) -> f64 {
    let norm = global_norm(grads);
    let coef = max_norm / (norm + 1e-6);
    if coef < 1.0 {
        let k = T::from_f64(coef);
        grads.iter_mut().for_each(|g| *g *= k);
    }
    norm
}
