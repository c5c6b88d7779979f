//! The architecture of a multilayer perceptron: input width, then per dense
//! layer its output width and activation.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::{Activation, NnError};

/// One dense layer `y = f(W x + b)` of an [`MlpShape`]; its input width is
/// the previous layer's output width (or the net's input width).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayerSpec {
    /// Output width (rows of `W`).
    pub outputs: usize,
    /// Element-wise activation `f` after the affine map.
    pub activation: Activation,
}

/// The architecture of an [`Mlp`](super::Mlp).
///
/// Written in checkpoint metadata as
/// `inputs = 15` and `[[layers]] outputs = 32, activation = { kind = "tanh" }`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MlpShape {
    /// Input width.
    pub inputs: usize,
    /// The dense layers, input to output.
    pub layers: Vec<LayerSpec>,
}

impl MlpShape {
    /// A shape from `(outputs, activation)` pairs.
    pub fn new(inputs: usize, layers: impl IntoIterator<Item = (usize, Activation)>) -> Self {
        MlpShape {
            inputs,
            layers: layers
                .into_iter()
                .map(|(outputs, activation)| LayerSpec {
                    outputs,
                    activation,
                })
                .collect(),
        }
    }

    /// `inputs → hidden[0] → … → outputs`, hidden layers with `hidden_act`,
    /// the last layer with `output_act` (e.g. the controller
    /// `MlpShape::dense(15, &[32, 24], Tanh, 6, Tanh)`).
    pub fn dense(
        inputs: usize,
        hidden: &[usize],
        hidden_act: Activation,
        outputs: usize,
        output_act: Activation,
    ) -> Self {
        MlpShape::new(
            inputs,
            hidden
                .iter()
                .map(|&h| (h, hidden_act))
                .chain(std::iter::once((outputs, output_act))),
        )
    }

    /// Output width of the last layer (the input width without layers).
    pub fn outputs(&self) -> usize {
        self.layers.last().map_or(self.inputs, |l| l.outputs)
    }

    /// Input width of layer `i`.
    pub fn layer_inputs(&self, i: usize) -> usize {
        if i == 0 {
            self.inputs
        } else {
            self.layers[i - 1].outputs
        }
    }

    /// Number of parameters: `Σ (inputs + 1)·outputs` over the layers.
    pub fn param_count(&self) -> usize {
        (0..self.layers.len())
            .map(|i| (self.layer_inputs(i) + 1) * self.layers[i].outputs)
            .sum()
    }

    /// Widest layer input or output.
    pub fn max_width(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.outputs)
            .fold(self.inputs, usize::max)
    }

    /// Checks that the shape describes a usable net: at least one layer,
    /// all widths ≥ 1, LeakyReLU slopes finite and > 0.
    pub fn validate(&self) -> Result<(), NnError> {
        let bad = |msg: String| Err(NnError::InvalidShape(msg));
        if self.inputs == 0 {
            return bad("0 inputs".into());
        }
        if self.layers.is_empty() {
            return bad("no layers".into());
        }
        for (i, l) in self.layers.iter().enumerate() {
            if l.outputs == 0 {
                return bad(format!("layer {i} has 0 outputs"));
            }
            if let Activation::LeakyRelu { alpha } = l.activation {
                if !(alpha.is_finite() && alpha > 0.0) {
                    return bad(format!("layer {i}: leaky_relu slope {alpha} is not > 0"));
                }
            }
        }
        Ok(())
    }

    /// The first difference between `self` (what was found) and `expected`,
    /// worded for an error message (`layer 2 has 24 outputs, expected 32`);
    /// `None` when equal.
    pub fn mismatch(&self, expected: &MlpShape) -> Option<String> {
        if self.inputs != expected.inputs {
            return Some(format!(
                "{} inputs, expected {}",
                self.inputs, expected.inputs
            ));
        }
        if self.layers.len() != expected.layers.len() {
            return Some(format!(
                "{} layers ({self}), expected {} ({expected})",
                self.layers.len(),
                expected.layers.len()
            ));
        }
        for (i, (f, e)) in self.layers.iter().zip(&expected.layers).enumerate() {
            if f.outputs != e.outputs {
                return Some(format!(
                    "layer {i} has {} outputs, expected {}",
                    f.outputs, e.outputs
                ));
            }
            if f.activation != e.activation {
                return Some(format!(
                    "layer {i} has activation {}, expected {}",
                    f.activation, e.activation
                ));
            }
        }
        None
    }
}

impl fmt::Display for MlpShape {
    /// `15 → 32 tanh → 24 tanh → 6 tanh`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.inputs)?;
        for l in &self.layers {
            write!(f, " → {} {}", l.outputs, l.activation)?;
        }
        Ok(())
    }
}
