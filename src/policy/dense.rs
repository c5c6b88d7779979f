//! The allocation-free inference path for dense nets.
//!
//! tract 0.23 allocates a fresh tensor for every operator it evaluates, which
//! the control tick must not do. Every net this project ships or accepts from
//! PyTorch is a chain of dense layers, so [`DenseChain::from_graph`] reads
//! such a chain out of the ONNX graph (its weights straight from the
//! initializers and `Constant` nodes) and [`DenseChain::run`] evaluates it
//! into two scratch buffers sized once at load: no allocation per call.
//!
//! Recognised, on the single dynamic value flowing from the input to the
//! output: `Gemm` (`transA = 0`, any `transB`, `alpha`, `beta`, a constant
//! `B` and optional constant `C`), `MatMul` by a constant followed by `Add`
//! of a constant bias, `Tanh`, `Relu`, `LeakyRelu`, `Sigmoid`, and the
//! exporter glue that does not touch the numbers (`Identity`, `Unsqueeze`,
//! `Squeeze`, `Reshape`, `Flatten`, `Dropout`). Anything else, or weights
//! that are not plain float32 constants, yields `None` and the caller keeps
//! running the net through tract.
//!
//! The chain is not trusted on its own reading: [`super::OnnxNet`] runs it
//! next to tract on seeded probe inputs at load and only uses it when both
//! agree (see [`PARITY_TOLERANCE`]), so a graph read wrongly falls back to
//! tract rather than flying different numbers.

use std::collections::HashMap;

use tract_onnx::pb;
use tract_onnx::pb::tensor_proto::DataType;

/// Largest difference allowed between the dense chain and tract on a probe
/// output `y`, as `PARITY_TOLERANCE · max(1, |y|)`. Both accumulate in
/// float32 in different orders (≈1e-6 on a 3×100 net); a misread graph is
/// off by O(1).
pub const PARITY_TOLERANCE: f32 = 1e-4;

/// Element-wise function after a dense layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DenseActivation {
    /// `y = x`.
    Identity,
    /// `y = tanh x`.
    Tanh,
    /// `y = max(x, 0)`.
    Relu,
    /// `y = x` for `x ≥ 0`, `alpha·x` otherwise.
    LeakyRelu {
        /// Slope for negative inputs.
        alpha: f32,
    },
    /// `y = 1 / (1 + e^−x)`.
    Sigmoid,
}

impl DenseActivation {
    #[inline]
    fn apply(self, x: f32) -> f32 {
        match self {
            DenseActivation::Identity => x,
            DenseActivation::Tanh => x.tanh(),
            DenseActivation::Relu => x.max(0.0),
            DenseActivation::LeakyRelu { alpha } => {
                if x >= 0.0 {
                    x
                } else {
                    alpha * x
                }
            }
            DenseActivation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
        }
    }

    /// `f(x)` in f64 (the slope of LeakyReLU as stored, f32): the reference
    /// the engine's f32 [`apply`](Self::apply) and exported files are
    /// checked against. Kept beside it so the two cannot drift apart.
    pub fn apply_f64(self, x: f64) -> f64 {
        match self {
            DenseActivation::Identity => x,
            DenseActivation::Tanh => x.tanh(),
            DenseActivation::Relu => x.max(0.0),
            DenseActivation::LeakyRelu { alpha } => {
                if x >= 0.0 {
                    x
                } else {
                    f64::from(alpha) * x
                }
            }
            DenseActivation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
        }
    }
}

/// One layer `y = f(W x + b)`.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseLayerWeights {
    /// Width of `x`.
    pub inputs: usize,
    /// Width of `y`.
    pub outputs: usize,
    /// `W`, row-major `[outputs × inputs]`.
    pub weight: Vec<f32>,
    /// `b`, `[outputs]`.
    pub bias: Vec<f32>,
    /// `f`.
    pub activation: DenseActivation,
}

/// A chain of dense layers with its scratch buffers.
#[derive(Clone, Debug)]
pub struct DenseChain {
    layers: Vec<DenseLayerWeights>,
    batch: usize,
    front: Vec<f32>,
    back: Vec<f32>,
    /// Whether the CPU has AVX2 (checked once).
    avx2: bool,
}

/// A value of the graph while it is read.
enum Value {
    /// A float32 constant with its dims.
    Const(Vec<usize>, Vec<f32>),
    /// A constant of another type (shape and axes operands of the glue) or
    /// an intermediate value already consumed.
    Other,
    /// The value flowing from the input to the output.
    Dynamic,
}

/// The value an initializer or a `Constant` holds.
fn constant(t: &pb::TensorProto) -> Option<Value> {
    if t.data_type == DataType::Float as i32 {
        tensor_f32(t).map(|(d, v)| Value::Const(d, v))
    } else {
        Some(Value::Other)
    }
}

/// Reads a float32 tensor from an initializer or a `Constant`'s attribute.
fn tensor_f32(t: &pb::TensorProto) -> Option<(Vec<usize>, Vec<f32>)> {
    if t.data_type != DataType::Float as i32 || !t.external_data.is_empty() {
        return None;
    }
    let dims: Vec<usize> = t
        .dims
        .iter()
        .map(|&d| usize::try_from(d).ok())
        .collect::<Option<_>>()?;
    let count: usize = dims.iter().product();
    let data: Vec<f32> = if !t.raw_data.is_empty() {
        if t.raw_data.len() != 4 * count {
            return None;
        }
        t.raw_data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    } else {
        t.float_data.clone()
    };
    (data.len() == count).then_some((dims, data))
}

/// The first float32 constant of `graph` (initializers, then `Constant`
/// nodes) that is non-finite or larger in magnitude than `max_abs`: its
/// tensor's name, the flat index and the value.
pub(super) fn first_bad_weight(
    graph: &pb::GraphProto,
    max_abs: f32,
) -> Option<(String, usize, f32)> {
    let bad = |name: &str, t: &pb::TensorProto| {
        let (_, values) = tensor_f32(t)?;
        let k = values
            .iter()
            .position(|v| !(v.is_finite() && v.abs() <= max_abs))?;
        Some((name.to_string(), k, values[k]))
    };
    graph
        .initializer
        .iter()
        .find_map(|t| bad(&t.name, t))
        .or_else(|| {
            graph
                .node
                .iter()
                .filter(|n| n.op_type == "Constant")
                .find_map(|n| {
                    let t = attr(n, "value")?.t.as_ref()?;
                    bad(n.output.first().map_or("", |s| s.as_str()), t)
                })
        })
}

fn attr<'a>(node: &'a pb::NodeProto, name: &str) -> Option<&'a pb::AttributeProto> {
    node.attribute.iter().find(|a| a.name == name)
}

fn attr_f(node: &pb::NodeProto, name: &str, default: f32) -> f32 {
    attr(node, name).map_or(default, |a| a.f)
}

fn attr_i(node: &pb::NodeProto, name: &str, default: i64) -> i64 {
    attr(node, name).map_or(default, |a| a.i)
}

/// The bias of width `outputs` a constant broadcasts to (`[outputs]`,
/// `[1, outputs]` or a scalar).
fn broadcast_bias(dims: &[usize], data: &[f32], outputs: usize) -> Option<Vec<f32>> {
    let count: usize = dims.iter().product();
    if count == 1 {
        return Some(vec![data[0]; outputs]);
    }
    let leading_ones = dims[..dims.len().saturating_sub(1)].iter().all(|&d| d == 1);
    (leading_ones && dims.last() == Some(&outputs)).then(|| data.to_vec())
}

/// A weight matrix `[inputs × outputs]` (MatMul, Gemm without transB)
/// rewritten row-major `[outputs × inputs]`.
fn transposed(dims: &[usize], data: &[f32]) -> Option<(usize, usize, Vec<f32>)> {
    let [inputs, outputs] = *dims else {
        return None;
    };
    let mut w = vec![0.0; inputs * outputs];
    for i in 0..inputs {
        for o in 0..outputs {
            w[o * inputs + i] = data[i * outputs + o];
        }
    }
    Some((inputs, outputs, w))
}

fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `a · b` with eight independent partial sums, so the compiler vectorises
/// it (a single running sum would be a serial chain of float adds).
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    const LANES: usize = 8;
    let mut acc = [0.0f32; LANES];
    let (a8, a_rest) = a.split_at(a.len() / LANES * LANES);
    let (b8, b_rest) = b.split_at(a8.len());
    for (ca, cb) in a8.chunks_exact(LANES).zip(b8.chunks_exact(LANES)) {
        for k in 0..LANES {
            acc[k] += ca[k] * cb[k];
        }
    }
    let tail: f32 = a_rest.iter().zip(b_rest).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

/// The dot products of four consecutive rows of `w` (`4 × x.len()`) with `x`.
#[inline(always)]
fn dot4(w: &[f32], x: &[f32]) -> [f32; 4] {
    const LANES: usize = 8;
    let n = x.len();
    let (r0, rest) = w.split_at(n);
    let (r1, rest) = rest.split_at(n);
    let (r2, r3) = rest.split_at(n);
    let mut acc = [[0.0f32; LANES]; 4];
    let full = n / LANES * LANES;
    for c in (0..full).step_by(LANES) {
        let xc = &x[c..c + LANES];
        for (a, r) in acc.iter_mut().zip([r0, r1, r2, r3]) {
            let rc = &r[c..c + LANES];
            for k in 0..LANES {
                a[k] += rc[k] * xc[k];
            }
        }
    }
    let mut out = [0.0f32; 4];
    for ((o, a), r) in out.iter_mut().zip(&acc).zip([r0, r1, r2, r3]) {
        let tail: f32 = r[full..].iter().zip(&x[full..]).map(|(p, q)| p * q).sum();
        *o = a.iter().sum::<f32>() + tail;
    }
    out
}

impl DenseChain {
    /// Reads the dense chain from `input` to `output` out of `graph`, with
    /// scratch for `batch` samples; `None` when the graph is anything else.
    pub fn from_graph(
        graph: &pb::GraphProto,
        input: &str,
        output: &str,
        batch: usize,
    ) -> Option<DenseChain> {
        let mut values: HashMap<&str, Value> = HashMap::new();
        for t in &graph.initializer {
            values.insert(t.name.as_str(), constant(t)?);
        }
        values.insert(input, Value::Dynamic);
        let mut layers: Vec<DenseLayerWeights> = Vec::new();
        // Whether the last layer may still take a bias (`MatMul` then `Add`)
        // or an activation.
        let mut open_bias = false;
        let mut open_activation = false;
        let konst = |values: &HashMap<&str, Value>, name: &str| match values.get(name) {
            Some(Value::Const(d, v)) => Some((d.clone(), v.clone())),
            _ => None,
        };
        let is_dynamic = |values: &HashMap<&str, Value>, name: &str| {
            matches!(values.get(name), Some(Value::Dynamic))
        };
        for node in &graph.node {
            let out = node.output.first()?.as_str();
            if node.op_type == "Constant" {
                let value = constant(attr(node, "value")?.t.as_ref()?)?;
                values.insert(out, value);
                continue;
            }
            // Exactly one operand is the dynamic value; the others are
            // constants.
            let mut dynamic = node
                .input
                .iter()
                .enumerate()
                .filter(|(_, n)| is_dynamic(&values, n));
            let (position, first) = dynamic.next()?;
            if dynamic.next().is_some() {
                return None;
            }
            let first = first.as_str();
            if position != 0 && node.op_type != "Add" {
                return None;
            }
            match node.op_type.as_str() {
                "Identity" | "Unsqueeze" | "Squeeze" | "Reshape" | "Flatten" | "Dropout" => {}
                "Gemm" => {
                    if attr_i(node, "transA", 0) != 0 {
                        return None;
                    }
                    let (dims, data) = konst(&values, node.input.get(1)?)?;
                    let alpha = attr_f(node, "alpha", 1.0);
                    let beta = attr_f(node, "beta", 1.0);
                    let (inputs, outputs, mut weight) = if attr_i(node, "transB", 0) != 0 {
                        let [outputs, inputs] = dims[..] else {
                            return None;
                        };
                        (inputs, outputs, data)
                    } else {
                        transposed(&dims, &data)?
                    };
                    weight.iter_mut().for_each(|w| *w *= alpha);
                    let bias = match node.input.get(2).filter(|n| !n.is_empty()) {
                        Some(name) => {
                            let (d, v) = konst(&values, name)?;
                            let mut b = broadcast_bias(&d, &v, outputs)?;
                            b.iter_mut().for_each(|x| *x *= beta);
                            b
                        }
                        None => vec![0.0; outputs],
                    };
                    layers.push(DenseLayerWeights {
                        inputs,
                        outputs,
                        weight,
                        bias,
                        activation: DenseActivation::Identity,
                    });
                    open_bias = false;
                    open_activation = true;
                }
                "MatMul" => {
                    let (dims, data) = konst(&values, node.input.get(1)?)?;
                    let (inputs, outputs, weight) = transposed(&dims, &data)?;
                    layers.push(DenseLayerWeights {
                        inputs,
                        outputs,
                        weight,
                        bias: vec![0.0; outputs],
                        activation: DenseActivation::Identity,
                    });
                    open_bias = true;
                    open_activation = true;
                }
                "Add" => {
                    let layer = layers.last_mut().filter(|_| open_bias)?;
                    let (_, bias) = node
                        .input
                        .iter()
                        .enumerate()
                        .find(|(i, _)| *i != position)?;
                    let (d, v) = konst(&values, bias)?;
                    let b = broadcast_bias(&d, &v, layer.outputs)?;
                    layer.bias.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                    open_bias = false;
                }
                op @ ("Tanh" | "Relu" | "LeakyRelu" | "Sigmoid") => {
                    let layer = layers.last_mut().filter(|_| open_activation)?;
                    layer.activation = match op {
                        "Tanh" => DenseActivation::Tanh,
                        "Relu" => DenseActivation::Relu,
                        "Sigmoid" => DenseActivation::Sigmoid,
                        _ => DenseActivation::LeakyRelu {
                            alpha: attr_f(node, "alpha", 0.01),
                        },
                    };
                    open_bias = false;
                    open_activation = false;
                }
                _ => return None,
            }
            // A second consumer of an intermediate value would make this a
            // graph, not a chain: the old name stops being dynamic.
            values.insert(first, Value::Other);
            values.insert(out, Value::Dynamic);
        }
        if !is_dynamic(&values, output) || layers.is_empty() {
            return None;
        }
        if layers.windows(2).any(|w| w[0].outputs != w[1].inputs) {
            return None;
        }
        let widest = layers.iter().map(|l| l.outputs.max(l.inputs)).max()?;
        Some(DenseChain {
            layers,
            batch,
            front: vec![0.0; batch * widest],
            back: vec![0.0; batch * widest],
            avx2: avx2_available(),
        })
    }

    /// The layers, input side first.
    pub fn layers(&self) -> &[DenseLayerWeights] {
        &self.layers
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.layers[0].inputs
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        self.layers[self.layers.len() - 1].outputs
    }

    /// Evaluates `batch × inputs` values into `batch × outputs`; the lengths
    /// are the caller's to check. Allocates nothing. Uses AVX2 when the CPU
    /// has it (checked once at load).
    pub fn run(&mut self, input: &[f32], output: &mut [f32]) {
        debug_assert_eq!(input.len(), self.batch * self.inputs());
        debug_assert_eq!(output.len(), self.batch * self.outputs());
        let (layers, batch) = (&self.layers[..], self.batch);
        let (front, back) = (&mut self.front, &mut self.back);
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set only when the CPU reports AVX2.
            unsafe { run_layers_avx2(layers, batch, input, output, front, back) };
            return;
        }
        run_layers(dot4, layers, batch, input, output, front, back);
    }
}

/// The chain's forward pass, ping-ponging between two scratch buffers.
#[inline(always)]
fn run_layers(
    dot4: impl Fn(&[f32], &[f32]) -> [f32; 4],
    layers: &[DenseLayerWeights],
    batch: usize,
    input: &[f32],
    output: &mut [f32],
    front: &mut Vec<f32>,
    back: &mut Vec<f32>,
) {
    let last = layers.len() - 1;
    for (k, layer) in layers.iter().enumerate() {
        let (n_in, n_out) = (layer.inputs, layer.outputs);
        for s in 0..batch {
            let x: &[f32] = if k == 0 {
                &input[s * n_in..(s + 1) * n_in]
            } else {
                &front[s * n_in..(s + 1) * n_in]
            };
            let y: &mut [f32] = if k == last {
                &mut output[s * n_out..(s + 1) * n_out]
            } else {
                &mut back[s * n_out..(s + 1) * n_out]
            };
            // Four rows at a time: four independent accumulator chains
            // keep the vector adders busy (one chain is latency-bound).
            let mut rows = layer.weight.chunks_exact(4 * n_in);
            let mut ys = y.chunks_exact_mut(4);
            let mut o = 0;
            for (w4, y4) in (&mut rows).zip(&mut ys) {
                let d = dot4(w4, x);
                for r in 0..4 {
                    y4[r] = layer.activation.apply(layer.bias[o + r] + d[r]);
                }
                o += 4;
            }
            for (row, y) in rows.remainder().chunks_exact(n_in).zip(ys.into_remainder()) {
                *y = layer.activation.apply(layer.bias[o] + dot(row, x));
                o += 1;
            }
        }
        std::mem::swap(front, back);
    }
}

/// [`run_layers`] with the dot products in AVX2 + FMA, 8 wide.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma")]
unsafe fn run_layers_avx2(
    layers: &[DenseLayerWeights],
    batch: usize,
    input: &[f32],
    output: &mut [f32],
    front: &mut Vec<f32>,
    back: &mut Vec<f32>,
) {
    // SAFETY: this function only runs when the CPU has AVX2 and FMA.
    let dot = |w: &[f32], x: &[f32]| unsafe { dot4_avx2(w, x) };
    run_layers(dot, layers, batch, input, output, front, back);
}

/// [`dot4`] with explicit 256-bit loads and fused multiply-adds.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma")]
unsafe fn dot4_avx2(w: &[f32], x: &[f32]) -> [f32; 4] {
    use std::arch::x86_64::*;
    let n = x.len();
    assert!(w.len() >= 4 * n);
    let full = n / 8 * 8;
    let mut acc = [_mm256_setzero_ps(); 4];
    let mut c = 0;
    while c < full {
        // SAFETY: c + 8 <= full <= n, and row r spans w[r n .. (r + 1) n].
        unsafe {
            let xc = _mm256_loadu_ps(x.as_ptr().add(c));
            for (r, a) in acc.iter_mut().enumerate() {
                let wc = _mm256_loadu_ps(w.as_ptr().add(r * n + c));
                *a = _mm256_fmadd_ps(wc, xc, *a);
            }
        }
        c += 8;
    }
    let mut out = [0.0f32; 4];
    for (r, (o, a)) in out.iter_mut().zip(acc).enumerate() {
        let mut lanes = [0.0f32; 8];
        // SAFETY: `lanes` holds 8 floats.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), a) };
        let row = &w[r * n..(r + 1) * n];
        let tail: f32 = row[full..].iter().zip(&x[full..]).map(|(p, q)| p * q).sum();
        *o = lanes.iter().sum::<f32>() + tail;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::{Engine, NetSpec, OnnxNet};
    use pb::attribute_proto::AttributeType;
    use pb::tensor_shape_proto::{Dimension, dimension};
    use prost::Message;

    fn tensor(name: &str, dims: &[usize], data: &[f32]) -> pb::TensorProto {
        pb::TensorProto {
            name: name.into(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: DataType::Float as i32,
            float_data: data.to_vec(),
            ..Default::default()
        }
    }

    fn node(
        op: &str,
        inputs: &[&str],
        output: &str,
        attrs: Vec<pb::AttributeProto>,
    ) -> pb::NodeProto {
        pb::NodeProto {
            op_type: op.into(),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.into()],
            attribute: attrs,
            ..Default::default()
        }
    }

    fn float_attr(name: &str, f: f32) -> pb::AttributeProto {
        pb::AttributeProto {
            name: name.into(),
            r#type: AttributeType::Float as i32,
            f,
            ..Default::default()
        }
    }

    fn int_attr(name: &str, i: i64) -> pb::AttributeProto {
        pb::AttributeProto {
            name: name.into(),
            r#type: AttributeType::Int as i32,
            i,
            ..Default::default()
        }
    }

    fn value(name: &str, width: usize) -> pb::ValueInfoProto {
        let dim = |v| Dimension {
            value: Some(v),
            ..Default::default()
        };
        pb::ValueInfoProto {
            name: name.into(),
            r#type: Some(pb::TypeProto {
                value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                    elem_type: DataType::Float as i32,
                    shape: Some(pb::TensorShapeProto {
                        dim: vec![
                            dim(dimension::Value::DimParam("batch".into())),
                            dim(dimension::Value::DimValue(width as i64)),
                        ],
                    }),
                })),
                denotation: String::new(),
            }),
            ..Default::default()
        }
    }

    fn model(graph: pb::GraphProto) -> Vec<u8> {
        pb::ModelProto {
            ir_version: 8,
            opset_import: vec![pb::OperatorSetIdProto {
                domain: String::new(),
                version: 17,
            }],
            graph: Some(graph),
            ..Default::default()
        }
        .encode_to_vec()
    }

    /// `W1` as `[inputs × outputs]` (Gemm without transB, alpha, beta, bias
    /// `[1, outputs]`), a Sigmoid, then MatMul with `Add(bias, x)` (bias
    /// first, as PyTorch's legacy exporter writes it) and a Relu.
    fn two_layer_graph(extra: Option<pb::NodeProto>) -> pb::GraphProto {
        let w1: Vec<f32> = (0..3 * 4).map(|k| (k as f32 * 0.37).sin()).collect();
        let b1: Vec<f32> = (0..4).map(|k| k as f32 * 0.1 - 0.2).collect();
        let w2: Vec<f32> = (0..4 * 2).map(|k| (k as f32 * 0.71).cos()).collect();
        let b2 = [0.3f32, -0.4];
        let mut nodes = vec![
            node(
                "Gemm",
                &["x", "w1", "b1"],
                "h",
                vec![
                    float_attr("alpha", 0.5),
                    float_attr("beta", 2.0),
                    int_attr("transB", 0),
                ],
            ),
            node("Sigmoid", &["h"], "hs", vec![]),
            node("Identity", &["hs"], "hi", vec![]),
            node("MatMul", &["hi", "w2"], "z", vec![]),
            node("Add", &["b2", "z"], "za", vec![]),
            node("Relu", &["za"], "y", vec![]),
        ];
        if let Some(extra) = extra {
            let last = nodes.len() - 1;
            nodes[last].output = vec!["y0".into()];
            nodes.push(extra);
        }
        pb::GraphProto {
            node: nodes,
            initializer: vec![
                tensor("w1", &[3, 4], &w1),
                tensor("b1", &[1, 4], &b1),
                tensor("w2", &[4, 2], &w2),
                tensor("b2", &[2], &b2),
            ],
            input: vec![value("x", 3)],
            output: vec![value("y", 2)],
            ..Default::default()
        }
    }

    /// The same net evaluated by hand, in f64.
    fn by_hand(x: &[f32; 3]) -> [f64; 2] {
        let w1: Vec<f64> = (0..12).map(|k| (k as f32 * 0.37).sin() as f64).collect();
        let w2: Vec<f64> = (0..8).map(|k| (k as f32 * 0.71).cos() as f64).collect();
        let h: Vec<f64> = (0..4)
            .map(|o| {
                let z = 0.5 * (0..3).map(|i| w1[i * 4 + o] * x[i] as f64).sum::<f64>()
                    + 2.0 * (o as f32 * 0.1 - 0.2) as f64;
                1.0 / (1.0 + (-z).exp())
            })
            .collect();
        let b2 = [0.3f32 as f64, -0.4f32 as f64];
        std::array::from_fn(|o| {
            let z = (0..4).map(|i| w2[i * 2 + o] * h[i]).sum::<f64>() + b2[o];
            z.max(0.0)
        })
    }

    #[test]
    fn gemm_matmul_add_and_glue_read_as_the_hand_computed_net() {
        let graph = two_layer_graph(None);
        let mut chain = DenseChain::from_graph(&graph, "x", "y", 1).expect("a dense chain");
        assert_eq!(chain.layers().len(), 2);
        assert_eq!(chain.layers()[0].activation, DenseActivation::Sigmoid);
        assert_eq!(chain.layers()[1].activation, DenseActivation::Relu);
        let mut y = [0.0f32; 2];
        for k in 0..20 {
            let x = [k as f32 * 0.3 - 3.0, 1.0 - k as f32 * 0.1, (k as f32).cos()];
            chain.run(&x, &mut y);
            let expect = by_hand(&x);
            for (a, b) in y.iter().zip(expect) {
                assert!((*a as f64 - b).abs() <= 1e-6, "{x:?}: {y:?} vs {expect:?}");
            }
        }
        // Through OnnxNet it agrees with tract, so it is the engine.
        let bytes = model(graph);
        let net = OnnxNet::from_bytes(
            "two_layer.onnx".as_ref(),
            &bytes,
            &NetSpec::named("x", "y", 3, 2),
            4,
        )
        .unwrap();
        assert_eq!(net.engine(), Engine::Dense);
    }

    #[test]
    fn a_graph_that_is_not_a_chain_runs_on_tract() {
        // A trailing Mul by a constant is not something the chain reads.
        let graph = two_layer_graph(Some(node("Mul", &["y0", "two"], "y", vec![])));
        let mut graph = graph;
        graph.initializer.push(tensor("two", &[], &[2.0]));
        assert!(DenseChain::from_graph(&graph, "x", "y", 1).is_none());
        let bytes = model(graph);
        let mut net = OnnxNet::from_bytes(
            "mul.onnx".as_ref(),
            &bytes,
            &NetSpec::named("x", "y", 3, 2),
            1,
        )
        .unwrap();
        assert_eq!(net.engine(), Engine::Tract);
        let x = [0.4f32, -1.2, 0.9];
        let mut y = [0.0f32; 2];
        net.run(&x, &mut y).unwrap();
        for (a, b) in y.iter().zip(by_hand(&x)) {
            assert!((*a as f64 - 2.0 * b).abs() <= 1e-5, "{y:?}");
        }
        // A value used twice (a residual) is a graph, not a chain.
        let mut graph = two_layer_graph(Some(node("Add", &["y0", "y0"], "y", vec![])));
        assert!(DenseChain::from_graph(&graph, "x", "y", 1).is_none());
        graph.node.pop();
        assert!(DenseChain::from_graph(&graph, "x", "y0", 1).is_some());
    }

    #[test]
    fn vector_and_portable_paths_agree_with_an_f64_reference() {
        // Widths that exercise full 8-lane chunks, tails and a remainder
        // row group: 13 → 100 → 37 → 6.
        let widths = [13usize, 100, 37, 6];
        let acts = [
            DenseActivation::LeakyRelu { alpha: 0.01 },
            DenseActivation::Tanh,
            DenseActivation::Identity,
        ];
        let mut seed = 7u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        };
        let layers: Vec<DenseLayerWeights> = widths
            .windows(2)
            .zip(acts)
            .map(|(w, activation)| DenseLayerWeights {
                inputs: w[0],
                outputs: w[1],
                weight: (0..w[0] * w[1]).map(|_| next() * 0.3).collect(),
                bias: (0..w[1]).map(|_| next() * 0.1).collect(),
                activation,
            })
            .collect();
        let batch = 3;
        let mut chain = DenseChain {
            layers: layers.clone(),
            batch,
            front: vec![0.0; batch * 100],
            back: vec![0.0; batch * 100],
            avx2: avx2_available(),
        };
        let x: Vec<f32> = (0..batch * 13).map(|_| next() * 2.0).collect();
        let mut fast = vec![0.0f32; batch * 6];
        chain.run(&x, &mut fast);
        chain.avx2 = false;
        let mut portable = vec![0.0f32; batch * 6];
        chain.run(&x, &mut portable);
        for s in 0..batch {
            let mut h: Vec<f64> = x[s * 13..(s + 1) * 13].iter().map(|&v| v as f64).collect();
            for l in &layers {
                h = (0..l.outputs)
                    .map(|o| {
                        let z = l.bias[o] as f64
                            + (0..l.inputs)
                                .map(|i| l.weight[o * l.inputs + i] as f64 * h[i])
                                .sum::<f64>();
                        match l.activation {
                            DenseActivation::LeakyRelu { alpha } if z < 0.0 => alpha as f64 * z,
                            DenseActivation::Tanh => z.tanh(),
                            _ => z,
                        }
                    })
                    .collect();
            }
            for (k, r) in h.iter().enumerate() {
                for (path, y) in [("fast", &fast), ("portable", &portable)] {
                    let v = y[s * 6 + k] as f64;
                    assert!(
                        (v - r).abs() <= 1e-5,
                        "{path} sample {s} out {k}: {v} vs {r}"
                    );
                }
            }
        }
    }
}
