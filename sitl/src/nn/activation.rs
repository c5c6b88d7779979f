//! Activation functions of dense layers, shared by the MLP, its checkpoints
//! and the ONNX export.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Element-wise activation after a dense layer.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Activation {
    /// `y = x` (a linear layer).
    Identity,
    /// `y = tanh x`.
    Tanh,
    /// `y = x` for `x ≥ 0`, `alpha·x` otherwise (ONNX `LeakyRelu`; PyTorch's
    /// default slope is 0.01).
    LeakyRelu {
        /// Slope for negative inputs.
        alpha: f64,
    },
}

impl Activation {
    /// LeakyReLU with PyTorch's default slope 0.01.
    pub const LEAKY_RELU: Activation = Activation::LeakyRelu { alpha: 0.01 };

    /// `f(x)`.
    #[inline]
    pub fn apply(self, x: f64) -> f64 {
        match self {
            Activation::Identity => x,
            Activation::Tanh => x.tanh(),
            Activation::LeakyRelu { alpha } => {
                if x >= 0.0 {
                    x
                } else {
                    alpha * x
                }
            }
        }
    }

    /// `f'(x)` expressed through the output `y = f(x)` (what backprop keeps).
    #[inline]
    pub fn derivative_from_output(self, y: f64) -> f64 {
        match self {
            Activation::Identity => 1.0,
            Activation::Tanh => 1.0 - y * y,
            Activation::LeakyRelu { alpha } => {
                if y >= 0.0 {
                    1.0
                } else {
                    alpha
                }
            }
        }
    }

    /// Short name (`identity`, `tanh`, `leaky_relu`).
    pub fn name(self) -> &'static str {
        match self {
            Activation::Identity => "identity",
            Activation::Tanh => "tanh",
            Activation::LeakyRelu { .. } => "leaky_relu",
        }
    }
}

impl fmt::Display for Activation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Activation::LeakyRelu { alpha } => write!(f, "leaky_relu({alpha})"),
            other => f.write_str(other.name()),
        }
    }
}

impl FromStr for Activation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "identity" | "linear" => Ok(Activation::Identity),
            "tanh" => Ok(Activation::Tanh),
            "leaky_relu" => Ok(Activation::LEAKY_RELU),
            other => Err(format!(
                "unknown activation `{other}` (expected identity, tanh, leaky_relu)"
            )),
        }
    }
}

/// The export and runtime description of the same activation (the one
/// dense-layer type, `wrenchpilot::policy::DenseLayerWeights`, carries it).
impl From<Activation> for wrenchpilot::policy::DenseActivation {
    fn from(a: Activation) -> Self {
        use wrenchpilot::policy::DenseActivation as D;
        match a {
            Activation::Identity => D::Identity,
            Activation::Tanh => D::Tanh,
            Activation::LeakyRelu { alpha } => D::LeakyRelu {
                alpha: alpha as f32,
            },
        }
    }
}

/// The training library's activation for a runtime one: ReLU is LeakyReLU
/// with slope 0; a sigmoid has no counterpart here.
impl TryFrom<wrenchpilot::policy::DenseActivation> for Activation {
    type Error = String;
    fn try_from(a: wrenchpilot::policy::DenseActivation) -> Result<Self, String> {
        use wrenchpilot::policy::DenseActivation as D;
        Ok(match a {
            D::Identity => Activation::Identity,
            D::Tanh => Activation::Tanh,
            D::LeakyRelu { alpha } => Activation::LeakyRelu {
                alpha: f64::from(alpha),
            },
            D::Relu => Activation::LeakyRelu { alpha: 0.0 },
            D::Sigmoid => return Err("sigmoid layers are not supported".into()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_match_central_differences() {
        for act in [
            Activation::Identity,
            Activation::Tanh,
            Activation::LeakyRelu { alpha: 0.1 },
        ] {
            for x in [-2.0, -0.3, 0.2, 1.7] {
                let h = 1e-6;
                let fd = (act.apply(x + h) - act.apply(x - h)) / (2.0 * h);
                let d = act.derivative_from_output(act.apply(x));
                assert!((fd - d).abs() < 1e-8, "{act} at {x}: {d} vs {fd}");
            }
        }
    }
}
