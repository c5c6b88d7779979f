//! ONNX export of the training library's nets (DESIGN.md §7). The writer
//! itself lives beside the loader in the runtime crate
//! ([`wrenchpilot::policy::onnx_export`], re-exported here); this module
//! adds the one conversion from the training library's [`Mlp`](crate::nn::Mlp).

pub use wrenchpilot::policy::onnx_export::*;

/// The layers of an [`Mlp`](crate::nn::Mlp) as export layers (the one
/// conversion from the training library to the export description).
pub fn layers_of(mlp: &crate::nn::Mlp<f32>) -> Vec<DenseLayerWeights> {
    (0..mlp.layer_count())
        .map(|i| {
            let l = mlp.layer(i);
            DenseLayerWeights {
                inputs: l.inputs,
                outputs: l.outputs,
                weight: l.weight.to_vec(),
                bias: l.bias.to_vec(),
                activation: l.activation.into(),
            }
        })
        .collect()
}
