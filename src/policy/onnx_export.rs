//! ONNX export of small dense networks (DESIGN.md §7), written directly
//! against the protobuf messages of `tract_onnx::pb`: no Python in the
//! export path.
//!
//! The input is a plain description of the network, [`ExportSpec`], made of
//! [`DenseLayerWeights`]s (`y = f(W x + b)`, `W` row-major `[outputs × inputs]` as
//! in PyTorch's `nn.Linear`). It is independent of the MLP library, which
//! converts itself into one.
//!
//! The graph written by [`to_model_proto`] is, for each layer `i`:
//!
//! - `Gemm(x, layer{i}.weight, layer{i}.bias)` with `transB = 1`, the weight
//!   stored `[outputs, inputs]` and the bias `[outputs]` as initializers;
//! - then `Tanh` or `LeakyRelu(alpha)`, or nothing for an identity layer.
//!
//! The single input and the single output are named by the spec and have
//! shape `[batch, width]`, `batch` a named (`dim_param`) dimension. Opset
//! [`OPSET`] of the default domain, IR version [`IR_VERSION`], producer
//! `wrenchpilot`; the spec's key-values become `metadata_props`.
//!
//! [`forward_reference`] evaluates a spec in plain Rust (f64 accumulation),
//! the forward pass that the exported file must reproduce.

use std::collections::HashSet;
use std::fmt;
use std::path::{Path, PathBuf};

use prost::Message;
use tract_onnx::pb::attribute_proto::AttributeType;
use tract_onnx::pb::tensor_proto::DataType;
use tract_onnx::pb::tensor_shape_proto::{Dimension, dimension};
use tract_onnx::pb::type_proto;
use tract_onnx::pb::{
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, StringStringEntryProto,
    TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};

/// Operator set of the default ONNX domain the exported models import.
pub const OPSET: i64 = 17;

/// IR version matching [`OPSET`] (ONNX 1.12: IR 8, opset 17).
pub const IR_VERSION: i64 = 8;

/// Name of the dynamic batch dimension of the input and the output.
pub const BATCH_DIM: &str = "batch";

/// `producer_name` of the exported models.
pub const PRODUCER: &str = "wrenchpilot";

/// One dense layer, `y = f(W x + b)`, `W` row-major `[outputs × inputs]`
/// (PyTorch's `nn.Linear.weight`): the loader's own type, so what is
/// written here is what [`OnnxNet`](super::OnnxNet) reads back.
pub use super::dense::{DenseActivation, DenseLayerWeights};

/// A network to export: layers in order, the names of its input and output,
/// and documentation carried into the file.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportSpec {
    /// Name of the graph input (e.g. `wrench_command`).
    pub input_name: String,
    /// Name of the graph output (e.g. `thrust`).
    pub output_name: String,
    /// The layers, input side first.
    pub layers: Vec<DenseLayerWeights>,
    /// Free text stored as the model's `doc_string`.
    pub doc: String,
    /// Key-values stored as `metadata_props` (observation layout, kind, ...);
    /// keys must be unique and non-empty.
    pub metadata: Vec<(String, String)>,
}

impl ExportSpec {
    /// A spec with no documentation or metadata.
    pub fn new(
        input_name: impl Into<String>,
        output_name: impl Into<String>,
        layers: Vec<DenseLayerWeights>,
    ) -> ExportSpec {
        ExportSpec {
            input_name: input_name.into(),
            output_name: output_name.into(),
            layers,
            doc: String::new(),
            metadata: Vec::new(),
        }
    }

    /// Adds one metadata key-value.
    pub fn with_metadata(mut self, key: impl Into<String>, value: impl Into<String>) -> Self {
        self.metadata.push((key.into(), value.into()));
        self
    }

    /// Sets the documentation string.
    pub fn with_doc(mut self, doc: impl Into<String>) -> Self {
        self.doc = doc.into();
        self
    }

    /// Width of the network's input (that of the first layer; 0 without layers).
    pub fn input_width(&self) -> usize {
        self.layers.first().map_or(0, |l| l.inputs)
    }

    /// Width of the network's output (that of the last layer; 0 without layers).
    pub fn output_width(&self) -> usize {
        self.layers.last().map_or(0, |l| l.outputs)
    }

    /// Checks everything [`to_model_proto`] relies on: at least one layer,
    /// non-zero widths that chain, weight and bias lengths, finite values,
    /// a finite LeakyReLU slope, distinct non-empty names and metadata keys.
    pub fn validate(&self) -> Result<(), ExportError> {
        for (which, name) in [("input", &self.input_name), ("output", &self.output_name)] {
            if name.is_empty() {
                return Err(ExportError::EmptyName { which });
            }
        }
        if self.input_name == self.output_name {
            return Err(ExportError::SameName {
                name: self.input_name.clone(),
            });
        }
        if self.layers.is_empty() {
            return Err(ExportError::NoLayers);
        }
        for (i, layer) in self.layers.iter().enumerate() {
            if layer.inputs == 0 || layer.outputs == 0 {
                return Err(ExportError::ZeroWidth {
                    layer: i,
                    inputs: layer.inputs,
                    outputs: layer.outputs,
                });
            }
            if i > 0 && self.layers[i - 1].outputs != layer.inputs {
                return Err(ExportError::Chain {
                    layer: i,
                    inputs: layer.inputs,
                    previous_outputs: self.layers[i - 1].outputs,
                });
            }
            let expected =
                layer
                    .inputs
                    .checked_mul(layer.outputs)
                    .ok_or(ExportError::ZeroWidth {
                        layer: i,
                        inputs: layer.inputs,
                        outputs: layer.outputs,
                    })?;
            if layer.weight.len() != expected {
                return Err(ExportError::Length {
                    layer: i,
                    what: Param::Weight,
                    expected,
                    found: layer.weight.len(),
                });
            }
            if layer.bias.len() != layer.outputs {
                return Err(ExportError::Length {
                    layer: i,
                    what: Param::Bias,
                    expected: layer.outputs,
                    found: layer.bias.len(),
                });
            }
            for (what, values) in [(Param::Weight, &layer.weight), (Param::Bias, &layer.bias)] {
                if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                    return Err(ExportError::NonFinite {
                        layer: i,
                        what,
                        index,
                        value: values[index],
                    });
                }
            }
            if let DenseActivation::LeakyRelu { alpha } = layer.activation
                && !alpha.is_finite()
            {
                return Err(ExportError::BadSlope {
                    layer: i,
                    alpha: f64::from(alpha),
                });
            }
        }
        let mut keys = HashSet::new();
        for (key, _) in &self.metadata {
            if key.is_empty() {
                return Err(ExportError::EmptyMetadataKey);
            }
            if !keys.insert(key.as_str()) {
                return Err(ExportError::DuplicateMetadataKey { key: key.clone() });
            }
        }
        Ok(())
    }
}

/// Which parameter of a layer an [`ExportError`] is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Param {
    /// The weight matrix.
    Weight,
    /// The bias vector.
    Bias,
}

impl fmt::Display for Param {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Param::Weight => "weight",
            Param::Bias => "bias",
        })
    }
}

/// Why a spec could not be exported (or evaluated).
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The spec has no layer.
    #[error("the network has no layer")]
    NoLayers,
    /// The input or output name is empty.
    #[error("the {which} name is empty")]
    EmptyName {
        /// `input` or `output`.
        which: &'static str,
    },
    /// Input and output have the same name.
    #[error("input and output are both named `{name}`")]
    SameName {
        /// The shared name.
        name: String,
    },
    /// A layer has a zero width (or one whose weight size overflows).
    #[error("layer {layer} is {inputs} → {outputs}: widths must be positive")]
    ZeroWidth {
        /// Index of the layer.
        layer: usize,
        /// Its input width.
        inputs: usize,
        /// Its output width.
        outputs: usize,
    },
    /// A layer's input width is not the previous layer's output width.
    #[error("layer {layer} takes {inputs} inputs but layer {} gives {previous_outputs}", layer - 1)]
    Chain {
        /// Index of the layer.
        layer: usize,
        /// Its input width.
        inputs: usize,
        /// The previous layer's output width.
        previous_outputs: usize,
    },
    /// A weight or bias has the wrong number of values.
    #[error("layer {layer}: {what} has {found} values, expected {expected}")]
    Length {
        /// Index of the layer.
        layer: usize,
        /// Weight or bias.
        what: Param,
        /// Values it should have.
        expected: usize,
        /// Values it has.
        found: usize,
    },
    /// A weight or bias value is NaN or infinite.
    #[error("layer {layer}: {what}[{index}] is {value}")]
    NonFinite {
        /// Index of the layer.
        layer: usize,
        /// Weight or bias.
        what: Param,
        /// Flat index of the value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A LeakyReLU slope is not finite as an `f32`.
    #[error("layer {layer}: LeakyReLU slope {alpha} is not a finite f32")]
    BadSlope {
        /// Index of the layer.
        layer: usize,
        /// The slope.
        alpha: f64,
    },
    /// A metadata key is empty.
    #[error("a metadata key is empty")]
    EmptyMetadataKey,
    /// A metadata key appears twice.
    #[error("metadata key `{key}` appears twice")]
    DuplicateMetadataKey {
        /// The key.
        key: String,
    },
    /// [`forward_reference`] got an input whose length is not a multiple of
    /// the input width.
    #[error("input has {found} values, not a multiple of the input width {width}")]
    InputLength {
        /// The network's input width.
        width: usize,
        /// Values given.
        found: usize,
    },
    /// Writing the file failed.
    #[error("writing {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

fn attribute_int(name: &str, value: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Int as i32,
        i: value,
        ..Default::default()
    }
}

fn attribute_float(name: &str, value: f32) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Float as i32,
        f: value,
        ..Default::default()
    }
}

fn float_tensor(name: String, dims: Vec<i64>, values: &[f32]) -> TensorProto {
    TensorProto {
        name,
        dims,
        data_type: DataType::Float as i32,
        float_data: values.to_vec(),
        ..Default::default()
    }
}

/// A `[batch, width]` float tensor value, `batch` named.
fn batch_value_info(name: &str, width: usize) -> ValueInfoProto {
    let dim = |value| Dimension {
        value: Some(value),
        ..Default::default()
    };
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: DataType::Float as i32,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        dim(dimension::Value::DimParam(BATCH_DIM.into())),
                        dim(dimension::Value::DimValue(width as i64)),
                    ],
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn node(op_type: &str, name: String, inputs: Vec<String>, output: String) -> NodeProto {
    NodeProto {
        op_type: op_type.into(),
        name,
        input: inputs,
        output: vec![output],
        ..Default::default()
    }
}

/// Builds the ONNX model of a validated spec (see the module docs for the
/// graph's layout).
pub fn to_model_proto(spec: &ExportSpec) -> Result<ModelProto, ExportError> {
    spec.validate()?;
    let last = spec.layers.len() - 1;
    let mut nodes = Vec::new();
    let mut initializers = Vec::new();
    let mut current = spec.input_name.clone();
    for (i, layer) in spec.layers.iter().enumerate() {
        let weight = format!("layer{i}.weight");
        let bias = format!("layer{i}.bias");
        initializers.push(float_tensor(
            weight.clone(),
            vec![layer.outputs as i64, layer.inputs as i64],
            &layer.weight,
        ));
        initializers.push(float_tensor(
            bias.clone(),
            vec![layer.outputs as i64],
            &layer.bias,
        ));
        let is_last = i == last;
        let linear_out = if is_last && layer.activation == DenseActivation::Identity {
            spec.output_name.clone()
        } else {
            format!("layer{i}.linear")
        };
        let mut gemm = node(
            "Gemm",
            format!("layer{i}.gemm"),
            vec![current, weight, bias],
            linear_out.clone(),
        );
        gemm.attribute = vec![
            attribute_float("alpha", 1.0),
            attribute_float("beta", 1.0),
            attribute_int("transA", 0),
            attribute_int("transB", 1),
        ];
        nodes.push(gemm);
        current = linear_out;
        let activated = |op: &str| {
            if is_last {
                spec.output_name.clone()
            } else {
                format!("layer{i}.{op}")
            }
        };
        let mut plain = |op: &str, name: &str| {
            let out = activated(name);
            nodes.push(node(
                op,
                format!("layer{i}.{name}_op"),
                vec![current.clone()],
                out.clone(),
            ));
            out
        };
        match layer.activation {
            DenseActivation::Identity => {}
            DenseActivation::Tanh => current = plain("Tanh", "tanh"),
            DenseActivation::Relu => current = plain("Relu", "relu"),
            DenseActivation::Sigmoid => current = plain("Sigmoid", "sigmoid"),
            DenseActivation::LeakyRelu { alpha } => {
                let out = activated("leaky_relu");
                let mut n = node(
                    "LeakyRelu",
                    format!("layer{i}.leaky_relu_op"),
                    vec![current],
                    out.clone(),
                );
                n.attribute = vec![attribute_float("alpha", alpha)];
                nodes.push(n);
                current = out;
            }
        }
    }
    debug_assert_eq!(current, spec.output_name);
    let graph = GraphProto {
        name: "wrenchpilot_mlp".into(),
        node: nodes,
        initializer: initializers,
        input: vec![batch_value_info(&spec.input_name, spec.input_width())],
        output: vec![batch_value_info(&spec.output_name, spec.output_width())],
        ..Default::default()
    };
    Ok(ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: PRODUCER.into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: spec.doc.clone(),
        graph: Some(graph),
        metadata_props: spec
            .metadata
            .iter()
            .map(|(key, value)| StringStringEntryProto {
                key: key.clone(),
                value: value.clone(),
            })
            .collect(),
        ..Default::default()
    })
}

/// The serialized ONNX file of a spec.
pub fn to_bytes(spec: &ExportSpec) -> Result<Vec<u8>, ExportError> {
    Ok(to_model_proto(spec)?.encode_to_vec())
}

/// Writes the ONNX file of a spec to `path`. The bytes go to a sibling
/// temporary file first, renamed over `path` once complete, so a reader never
/// sees a half-written model.
pub fn write(spec: &ExportSpec, path: impl AsRef<Path>) -> Result<(), ExportError> {
    let path = path.as_ref();
    let bytes = to_bytes(spec)?;
    let io = |source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, &bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
}

/// Evaluates the spec on a batch laid out row-major `[batch × input width]`
/// and returns `[batch × output width]`. Accumulates in f64, with the f32
/// slope of LeakyReLU as stored in the file.
pub fn forward_reference(spec: &ExportSpec, input: &[f32]) -> Result<Vec<f32>, ExportError> {
    spec.validate()?;
    let width = spec.input_width();
    if input.len() % width != 0 {
        return Err(ExportError::InputLength {
            width,
            found: input.len(),
        });
    }
    let batch = input.len() / width;
    let mut out = Vec::with_capacity(batch * spec.output_width());
    let mut x: Vec<f64> = Vec::new();
    let mut y: Vec<f64> = Vec::new();
    for row in input.chunks_exact(width) {
        x.clear();
        x.extend(row.iter().map(|&v| f64::from(v)));
        for layer in &spec.layers {
            y.clear();
            for o in 0..layer.outputs {
                let w = &layer.weight[o * layer.inputs..(o + 1) * layer.inputs];
                let s: f64 = f64::from(layer.bias[o])
                    + w.iter()
                        .zip(&x)
                        .map(|(&w, &x)| f64::from(w) * x)
                        .sum::<f64>();
                y.push(layer.activation.apply_f64(s));
            }
            std::mem::swap(&mut x, &mut y);
        }
        out.extend(x.iter().map(|&v| v as f32));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layer(inputs: usize, outputs: usize, activation: DenseActivation) -> DenseLayerWeights {
        DenseLayerWeights {
            inputs,
            outputs,
            weight: (0..inputs * outputs)
                .map(|k| (k as f32 * 0.37).sin())
                .collect(),
            bias: (0..outputs).map(|k| (k as f32 * 0.11).cos()).collect(),
            activation,
        }
    }

    #[test]
    fn graph_layout_follows_the_spec() {
        let spec = ExportSpec::new(
            "obs",
            "act",
            vec![
                layer(3, 5, DenseActivation::LeakyRelu { alpha: 0.01 }),
                layer(5, 2, DenseActivation::Identity),
            ],
        )
        .with_metadata("kind", "test");
        let model = to_model_proto(&spec).unwrap();
        assert_eq!(model.ir_version, IR_VERSION);
        assert_eq!(model.opset_import[0].version, OPSET);
        assert_eq!(model.producer_name, PRODUCER);
        assert_eq!(model.metadata_props[0].key, "kind");
        let graph = model.graph.unwrap();
        let ops: Vec<&str> = graph.node.iter().map(|n| n.op_type.as_str()).collect();
        assert_eq!(ops, ["Gemm", "LeakyRelu", "Gemm"]);
        assert_eq!(graph.node[0].input, ["obs", "layer0.weight", "layer0.bias"]);
        assert_eq!(graph.node[2].output, ["act"]);
        assert_eq!(graph.initializer[0].dims, [5, 3]);
        assert_eq!(graph.input[0].name, "obs");
        assert_eq!(graph.output[0].name, "act");
    }

    #[test]
    fn invalid_specs_are_named() {
        let mut spec = ExportSpec::new(
            "x",
            "y",
            vec![
                layer(3, 5, DenseActivation::Tanh),
                layer(4, 2, DenseActivation::Tanh),
            ],
        );
        assert!(matches!(
            spec.validate(),
            Err(ExportError::Chain {
                layer: 1,
                inputs: 4,
                previous_outputs: 5
            })
        ));
        spec.layers[1] = layer(5, 2, DenseActivation::Tanh);
        spec.layers[1].bias.pop();
        assert!(matches!(
            spec.validate(),
            Err(ExportError::Length {
                layer: 1,
                what: Param::Bias,
                expected: 2,
                found: 1
            })
        ));
        spec.layers[1] = layer(5, 2, DenseActivation::Tanh);
        spec.layers[0].weight[7] = f32::NAN;
        let err = spec.validate().unwrap_err();
        assert!(matches!(
            err,
            ExportError::NonFinite {
                layer: 0,
                what: Param::Weight,
                index: 7,
                ..
            }
        ));
        assert_eq!(err.to_string(), "layer 0: weight[7] is NaN");
        spec.layers[0] = layer(3, 5, DenseActivation::Tanh);
        spec.output_name = "x".into();
        assert!(matches!(spec.validate(), Err(ExportError::SameName { .. })));
        spec.output_name = "y".into();
        spec.metadata = vec![("k".into(), "a".into()), ("k".into(), "b".into())];
        assert!(matches!(
            spec.validate(),
            Err(ExportError::DuplicateMetadataKey { .. })
        ));
        spec.metadata.clear();
        assert!(spec.validate().is_ok());
        assert!(matches!(
            forward_reference(&spec, &[0.0; 4]),
            Err(ExportError::InputLength { width: 3, found: 4 })
        ));
        assert!(matches!(
            to_model_proto(&ExportSpec::new("x", "y", vec![])),
            Err(ExportError::NoLayers)
        ));
    }

    #[test]
    fn reference_forward_matches_a_hand_computation() {
        let spec = ExportSpec::new(
            "x",
            "y",
            vec![DenseLayerWeights {
                inputs: 2,
                outputs: 2,
                weight: vec![1.0, 2.0, -3.0, 0.5],
                bias: vec![0.5, -1.0],
                activation: DenseActivation::LeakyRelu { alpha: 0.1 },
            }],
        );
        // Row 1: [1·1 + 2·1 + 0.5, -3·1 + 0.5·1 - 1] = [3.5, -3.5] → [3.5, -0.35].
        let y = forward_reference(&spec, &[1.0, 1.0, 0.0, 0.0]).unwrap();
        let expected = [3.5, -0.35, 0.5, -0.1];
        for (a, b) in y.iter().zip(expected) {
            assert!((a - b).abs() < 1e-6, "{y:?}");
        }
    }

    #[test]
    fn every_activation_round_trips_writer_to_loader_as_the_same_layers() {
        // The one layer type: a net written with every activation the
        // loader knows comes back as equal layers, on the dense engine, and
        // reproduces the reference forward pass.
        use crate::policy::{Engine, NetSpec, OnnxNet};
        let acts = [
            DenseActivation::Relu,
            DenseActivation::LeakyRelu { alpha: 0.2 },
            DenseActivation::Tanh,
            DenseActivation::Sigmoid,
            DenseActivation::Identity,
        ];
        let widths = [5, 16, 12, 8, 6, 3];
        let layers: Vec<DenseLayerWeights> = widths
            .windows(2)
            .zip(acts)
            .map(|(w, activation)| layer(w[0], w[1], activation))
            .collect();
        let spec = ExportSpec::new("x", "y", layers.clone());
        let dir = std::env::temp_dir().join(format!("wp-onnx-rt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("all.onnx");
        write(&spec, &path).unwrap();
        let mut net = OnnxNet::load(&path, &NetSpec::named("x", "y", 5, 3)).unwrap();
        assert_eq!(net.engine(), Engine::Dense);
        assert_eq!(net.dense_layers().unwrap(), layers.as_slice());
        let mut out = [0.0f32; 3];
        for k in 0..50 {
            let x: Vec<f32> = (0..5)
                .map(|i| ((k * 5 + i) as f32 * 0.71).sin() * 2.0)
                .collect();
            net.run(&x, &mut out).unwrap();
            let reference = forward_reference(&spec, &x).unwrap();
            for (a, b) in out.iter().zip(&reference) {
                assert!((a - b).abs() <= 1e-6, "{a} vs {b}");
            }
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
