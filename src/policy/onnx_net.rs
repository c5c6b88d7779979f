//! Neural policies on the companion computer (DESIGN.md §7–§8): ONNX nets
//! loaded with tract, checked against the shapes the bundle expects, and run
//! one control tick at a time.
//!
//! [`OnnxNet::load`] reads a file once, checks its single input and its
//! output against a [`NetSpec`] (names and widths; the error says which file,
//! which input or output, and what was expected and found), pins the batch
//! dimension, optimizes the graph once and keeps one reusable tract state.
//! [`OnnxNet::run`] then maps one `&[f32]` to one `&mut [f32]`: wrong
//! lengths, non-finite inputs and non-finite outputs are typed
//! [`PolicyError`]s, so the guard can act on them.
//!
//! Bad models never crash the caller: a file that is not ONNX, a graph tract
//! cannot type, or even a panic inside tract while loading or running is
//! returned as an error (a net whose run panicked is poisoned and refuses
//! further runs).
//!
//! Allocation per call: none for dense chains. tract 0.23 allocates a fresh
//! output tensor for each operator it evaluates, so when the graph is a chain
//! of dense layers (every net we export, and PyTorch's exports of an MLP) the
//! weights are read out of the file into a [`DenseChain`] that runs into
//! preallocated scratch; it is used only after it reproduced tract on seeded
//! probes at load ([`Engine::Dense`]). Other graphs run through tract
//! ([`Engine::Tract`]) and allocate a few small buffers per operator.
//! `sitl/tests/onnx_alloc.rs` checks that exported nets allocate nothing.

use super::dense::{DenseChain, DenseLayerWeights, PARITY_TOLERANCE, first_bad_weight};
use std::collections::HashSet;
use std::fmt;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use anyhow::{Context, ensure};
use tract_onnx::pb;
use tract_onnx::pb::tensor_shape_proto::dimension;
use tract_onnx::prelude::*;

/// What the caller expects of a net: the widths of its input and output and,
/// when given, their names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NetSpec {
    /// Required name of the graph input (any name when `None`).
    pub input_name: Option<String>,
    /// Required name of the graph output (when `None` the graph must have
    /// exactly one output).
    pub output_name: Option<String>,
    /// Input width (features per sample).
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
}

impl NetSpec {
    /// A spec with required input and output names.
    pub fn named(
        input_name: impl Into<String>,
        output_name: impl Into<String>,
        inputs: usize,
        outputs: usize,
    ) -> NetSpec {
        NetSpec {
            input_name: Some(input_name.into()),
            output_name: Some(output_name.into()),
            inputs,
            outputs,
        }
    }

    /// A spec that only checks the widths.
    pub fn widths(inputs: usize, outputs: usize) -> NetSpec {
        NetSpec {
            input_name: None,
            output_name: None,
            inputs,
            outputs,
        }
    }
}

/// Why a net could not be loaded or run. Load errors start with the file.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The file could not be read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The bytes are not an ONNX model (truncated, garbage, another format).
    #[error("{}: not an ONNX model: {message}", path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
    /// The model has no graph.
    #[error("{}: the ONNX model has no graph", path.display())]
    NoGraph {
        /// The file.
        path: PathBuf,
    },
    /// The spec itself is unusable (a zero width or batch).
    #[error("{}: invalid expectation: {message}", path.display())]
    InvalidSpec {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The graph does not have exactly one (non-initializer) input.
    #[error("{}: expected exactly one input, found {} ({})", path.display(), found.len(), Names(found))]
    InputCount {
        /// The file.
        path: PathBuf,
        /// The inputs it has.
        found: Vec<String>,
    },
    /// The graph's input does not have the required name.
    #[error("{}: has no input named `{name}` (inputs: {})", path.display(), Names(found))]
    NoSuchInput {
        /// The file.
        path: PathBuf,
        /// The required name.
        name: String,
        /// The inputs it has.
        found: Vec<String>,
    },
    /// The graph has no output of the required name, or several outputs and
    /// no name to choose one.
    #[error("{}: has no output named `{name}` (outputs: {})", path.display(), Names(found))]
    NoSuchOutput {
        /// The file.
        path: PathBuf,
        /// The required name (`<the only output>` when none was given).
        name: String,
        /// The outputs it has.
        found: Vec<String>,
    },
    /// An input or output is declared with a type other than float32.
    #[error("{}: {role} `{name}` has element type {elem_type}, expected float32", path.display())]
    ElementType {
        /// The file.
        path: PathBuf,
        /// `input` or `output`.
        role: Role,
        /// Its name.
        name: String,
        /// The ONNX element type found.
        elem_type: String,
    },
    /// An input or output is declared with a rank other than 2 (`[batch, width]`).
    #[error("{}: {role} `{name}` has rank {rank}, expected 2 ([batch, width])", path.display())]
    Rank {
        /// The file.
        path: PathBuf,
        /// `input` or `output`.
        role: Role,
        /// Its name.
        name: String,
        /// Its declared rank.
        rank: usize,
    },
    /// An input or output has the wrong width.
    #[error("{}: {role} `{name}` has width {found}, expected {expected}", path.display())]
    Width {
        /// The file.
        path: PathBuf,
        /// `input` or `output`.
        role: Role,
        /// Its name.
        name: String,
        /// The width the spec asks for.
        expected: usize,
        /// The width the file has.
        found: usize,
    },
    /// The input's batch dimension is fixed to a value other than the one
    /// asked for.
    #[error("{}: input `{name}` has a fixed batch of {found}, cannot run a batch of {expected}", path.display())]
    FixedBatch {
        /// The file.
        path: PathBuf,
        /// The input's name.
        name: String,
        /// The batch asked for.
        expected: usize,
        /// The batch the file fixes.
        found: usize,
    },
    /// After optimization, the output's shape is not `[batch, outputs]`.
    #[error("{}: output `{name}` has shape {found}, expected [{batch}, {outputs}]", path.display())]
    OutputShape {
        /// The file.
        path: PathBuf,
        /// The output's name.
        name: String,
        /// The batch.
        batch: usize,
        /// The expected width.
        outputs: usize,
        /// The shape tract inferred.
        found: String,
    },
    /// A weight is NaN, infinite or absurdly large ([`MAX_ABS_WEIGHT`]).
    #[error("{}: weight `{tensor}`[{index}] is {value}: not a trained net (|w| ≤ {} expected)", path.display(), MAX_ABS_WEIGHT)]
    BadWeight {
        /// The file.
        path: PathBuf,
        /// The initializer or constant.
        tensor: String,
        /// Flat index in it.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The dense reading of the graph and tract compute different outputs:
    /// one of them is wrong about the file, so neither is trusted.
    #[error("{}: the dense engine and tract disagree on probe input {probe} (output {index}: {dense} against {tract})", path.display())]
    EngineDisagreement {
        /// The file.
        path: PathBuf,
        /// Which probe input (0: all zeros).
        probe: usize,
        /// Output index.
        index: usize,
        /// The dense engine's value.
        dense: f32,
        /// tract's value.
        tract: f32,
    },
    /// tract could not parse, type, optimize or plan the graph.
    #[error("{}: tract cannot {stage} the model: {message}", path.display())]
    Tract {
        /// The file.
        path: PathBuf,
        /// `parse`, `type`, `optimize` or `plan`.
        stage: &'static str,
        /// tract's message chain.
        message: String,
    },
    /// `run` got an input slice of the wrong length.
    #[error("input has {found} values, expected {expected}")]
    InputLength {
        /// batch × input width.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// `run` got an output slice of the wrong length.
    #[error("output buffer has {found} values, expected {expected}")]
    OutputLength {
        /// batch × output width.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// An input value is NaN or infinite (nothing was run).
    #[error("input[{index}] is {value}")]
    NonFiniteInput {
        /// Flat index of the value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The net produced a NaN or infinite value (the output buffer holds the
    /// raw result).
    #[error("{}: output[{index}] is {value}", path.display())]
    NonFiniteOutput {
        /// The file.
        path: PathBuf,
        /// Flat index of the value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// tract failed while running the net.
    #[error("{}: run failed: {message}", path.display())]
    Run {
        /// The file.
        path: PathBuf,
        /// tract's message chain.
        message: String,
    },
    /// A previous run panicked inside tract; the net refuses to run again.
    #[error("{}: a previous run panicked; the net is poisoned", path.display())]
    Poisoned {
        /// The file.
        path: PathBuf,
    },
}

/// Input or output, in [`PolicyError`]s.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// The graph input.
    Input,
    /// The graph output.
    Output,
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Role::Input => "input",
            Role::Output => "output",
        })
    }
}

/// Formats a list of names as `` `a`, `b` `` (or `none`).
struct Names<'a>(&'a [String]);

impl fmt::Display for Names<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_empty() {
            return f.write_str("none");
        }
        for (i, name) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "`{name}`")?;
        }
        Ok(())
    }
}

/// The message of a panic payload.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        format!("tract panicked: {s}")
    } else if let Some(s) = payload.downcast_ref::<String>() {
        format!("tract panicked: {s}")
    } else {
        "tract panicked".into()
    }
}

/// What evaluates a loaded net on each run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Engine {
    /// The dense chain read from the file, checked against tract at load;
    /// allocation-free.
    Dense,
    /// tract's optimized plan.
    Tract,
}

impl fmt::Display for Engine {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Engine::Dense => "dense",
            Engine::Tract => "tract",
        })
    }
}

/// Number of seeded probe batches the dense chain must reproduce tract on.
const PARITY_PROBES: usize = 4;

/// Largest weight magnitude a loaded net may have. The shipped nets' are
/// below 10; a value past this is a corrupted or hand-made file.
pub const MAX_ABS_WEIGHT: f32 = 1e4;

/// The symbolic batch dimension of a declared `[batch, width]` input.
fn batch_symbol(value: &pb::ValueInfoProto) -> Option<String> {
    match tensor_type(value)?
        .shape
        .as_ref()?
        .dim
        .first()?
        .value
        .as_ref()?
    {
        dimension::Value::DimParam(name) if !name.is_empty() => Some(name.clone()),
        _ => None,
    }
}

/// Replaces the dimension `symbol` by `value` in every declared type of the
/// graph (inputs, outputs, intermediate value infos).
fn pin_symbol(graph: &mut pb::GraphProto, symbol: &str, value: usize) {
    let infos = graph
        .input
        .iter_mut()
        .chain(graph.output.iter_mut())
        .chain(graph.value_info.iter_mut());
    for info in infos {
        let Some(pb::type_proto::Value::TensorType(t)) =
            info.r#type.as_mut().and_then(|t| t.value.as_mut())
        else {
            continue;
        };
        for dim in t.shape.iter_mut().flat_map(|s| s.dim.iter_mut()) {
            if matches!(&dim.value, Some(dimension::Value::DimParam(p)) if p == symbol) {
                dim.value = Some(dimension::Value::DimValue(value as i64));
            }
        }
    }
}

/// A loaded, optimized ONNX net with a fixed batch, ready to run.
#[derive(Debug)]
pub struct OnnxNet {
    path: PathBuf,
    input_name: String,
    output_name: String,
    inputs: usize,
    outputs: usize,
    batch: usize,
    metadata: Vec<(String, String)>,
    producer: String,
    state: TypedSimpleState,
    /// The input tensor, rewritten in place each run (the state drops its
    /// reference at the end of a run, so it is unique again).
    input: Arc<Tensor>,
    /// The allocation-free path, when the graph is a dense chain that
    /// matched tract at load.
    dense: Option<DenseChain>,
    poisoned: bool,
}

/// Declared element type, rank and dims of a value, when it has a tensor type.
fn tensor_type(value: &pb::ValueInfoProto) -> Option<&pb::type_proto::Tensor> {
    match value.r#type.as_ref()?.value.as_ref()? {
        pb::type_proto::Value::TensorType(t) => Some(t),
    }
}

fn elem_type_name(elem_type: i32) -> String {
    pb::tensor_proto::DataType::try_from(elem_type)
        .map(|t| t.as_str_name().to_string())
        .unwrap_or_else(|_| format!("#{elem_type}"))
}

/// Checks a declared `[batch, width]` value against the expected width (and
/// batch, for the input). Undeclared types and symbolic dims pass here; tract
/// checks them once the input is pinned.
fn check_declared(
    path: &Path,
    role: Role,
    value: &pb::ValueInfoProto,
    width: usize,
    batch: usize,
) -> Result<(), PolicyError> {
    let Some(t) = tensor_type(value) else {
        return Ok(());
    };
    if t.elem_type != pb::tensor_proto::DataType::Float as i32 {
        return Err(PolicyError::ElementType {
            path: path.into(),
            role,
            name: value.name.clone(),
            elem_type: elem_type_name(t.elem_type),
        });
    }
    let Some(shape) = t.shape.as_ref() else {
        return Ok(());
    };
    if shape.dim.len() != 2 {
        return Err(PolicyError::Rank {
            path: path.into(),
            role,
            name: value.name.clone(),
            rank: shape.dim.len(),
        });
    }
    if let Some(dimension::Value::DimValue(found)) = shape.dim[1].value
        && found != width as i64
    {
        return Err(PolicyError::Width {
            path: path.into(),
            role,
            name: value.name.clone(),
            expected: width,
            found: usize::try_from(found).unwrap_or(0),
        });
    }
    if role == Role::Input
        && let Some(dimension::Value::DimValue(found)) = shape.dim[0].value
        && found > 0
        && found != batch as i64
    {
        return Err(PolicyError::FixedBatch {
            path: path.into(),
            name: value.name.clone(),
            expected: batch,
            found: found as usize,
        });
    }
    Ok(())
}

/// Refuses a zero batch or width before anything is read.
fn check_expectation(path: &Path, expect: &NetSpec, batch: usize) -> Result<(), PolicyError> {
    for (what, value) in [
        ("batch", batch),
        ("input width", expect.inputs),
        ("output width", expect.outputs),
    ] {
        if value == 0 {
            return Err(PolicyError::InvalidSpec {
                path: path.into(),
                message: format!("{what} must be positive"),
            });
        }
    }
    Ok(())
}

/// The bytes of a net file (a regular file within
/// [`crate::files::NET_FILE_LIMIT`]).
pub fn read_net_file(path: &Path) -> Result<Vec<u8>, PolicyError> {
    crate::files::read_bounded(path, crate::files::NET_FILE_LIMIT).map_err(|source| {
        PolicyError::Io {
            path: path.into(),
            source,
        }
    })
}

impl OnnxNet {
    /// Loads `path` for single-sample runs (batch 1).
    pub fn load(path: &Path, expect: &NetSpec) -> Result<OnnxNet, PolicyError> {
        OnnxNet::load_batched(path, expect, 1)
    }

    /// Loads `path` for runs over a fixed batch of `batch` samples.
    pub fn load_batched(
        path: &Path,
        expect: &NetSpec,
        batch: usize,
    ) -> Result<OnnxNet, PolicyError> {
        check_expectation(path, expect, batch)?;
        let bytes = read_net_file(path)?;
        OnnxNet::from_bytes(path, &bytes, expect, batch)
    }

    /// Loads a net from the bytes of an ONNX file (`origin` names it in
    /// errors). Lets a caller hash exactly the bytes it loads.
    pub fn from_bytes(
        origin: &Path,
        bytes: &[u8],
        expect: &NetSpec,
        batch: usize,
    ) -> Result<OnnxNet, PolicyError> {
        let path = origin;
        check_expectation(path, expect, batch)?;
        match catch_unwind(AssertUnwindSafe(|| {
            OnnxNet::build(path, bytes, expect, batch)
        })) {
            Ok(result) => result,
            Err(payload) => Err(PolicyError::Tract {
                path: path.into(),
                stage: "load",
                message: panic_message(&*payload),
            }),
        }
    }

    fn build(
        path: &Path,
        bytes: &[u8],
        expect: &NetSpec,
        batch: usize,
    ) -> Result<OnnxNet, PolicyError> {
        let onnx = tract_onnx::onnx();
        let mut proto =
            onnx.proto_model_for_read(&mut &bytes[..])
                .map_err(|e| PolicyError::Decode {
                    path: path.into(),
                    message: format!("{e:#}"),
                })?;
        let graph = proto
            .graph
            .as_ref()
            .ok_or_else(|| PolicyError::NoGraph { path: path.into() })?;
        if let Some((tensor, index, value)) = first_bad_weight(graph, MAX_ABS_WEIGHT) {
            return Err(PolicyError::BadWeight {
                path: path.into(),
                tensor,
                index,
                value,
            });
        }

        // Inputs: graph inputs that are not initializers (older exporters list
        // the weights as inputs too).
        let initializers: HashSet<&str> =
            graph.initializer.iter().map(|t| t.name.as_str()).collect();
        let real_inputs: Vec<&pb::ValueInfoProto> = graph
            .input
            .iter()
            .filter(|i| !initializers.contains(i.name.as_str()))
            .collect();
        let input_names: Vec<String> = real_inputs.iter().map(|i| i.name.clone()).collect();
        if let Some(name) = &expect.input_name
            && !input_names.iter().any(|n| n == name)
        {
            return Err(PolicyError::NoSuchInput {
                path: path.into(),
                name: name.clone(),
                found: input_names,
            });
        }
        if real_inputs.len() != 1 {
            return Err(PolicyError::InputCount {
                path: path.into(),
                found: input_names,
            });
        }
        let input = real_inputs[0];
        check_declared(path, Role::Input, input, expect.inputs, batch)?;

        let output_names: Vec<String> = graph.output.iter().map(|o| o.name.clone()).collect();
        let output_index = match &expect.output_name {
            Some(name) => output_names.iter().position(|n| n == name).ok_or_else(|| {
                PolicyError::NoSuchOutput {
                    path: path.into(),
                    name: name.clone(),
                    found: output_names.clone(),
                }
            })?,
            None if output_names.len() == 1 => 0,
            None => {
                return Err(PolicyError::NoSuchOutput {
                    path: path.into(),
                    name: "<the only output>".into(),
                    found: output_names,
                });
            }
        };
        let output = &graph.output[output_index];
        check_declared(path, Role::Output, output, expect.outputs, batch)?;

        // Pin the batch symbol everywhere it is declared: exporters that
        // annotate intermediate values with `[batch, …]` (PyTorch's
        // torch.export-based one) would otherwise contradict the pinned input.
        let symbol = batch_symbol(input);
        let input_name = input.name.clone();
        let output_name = output.name.clone();
        let graph = proto.graph.as_mut().expect("checked above");
        if let Some(symbol) = symbol {
            pin_symbol(graph, &symbol, batch);
        }
        let graph = proto.graph.as_ref().expect("checked above");
        let tract_err = |stage: &'static str| {
            move |e: anyhow::Error| PolicyError::Tract {
                path: path.into(),
                stage,
                message: format!("{e:#}"),
            }
        };
        let mut model = onnx
            .model_for_proto_model(&proto)
            .map_err(tract_err("parse"))?;
        let outlet = *model
            .output_outlets()
            .map_err(tract_err("parse"))?
            .get(output_index)
            .ok_or_else(|| PolicyError::NoSuchOutput {
                path: path.into(),
                name: output_name.clone(),
                found: output_names.clone(),
            })?;
        model
            .select_output_outlets(&[outlet])
            .map_err(tract_err("parse"))?;
        let model = model
            .with_input_fact(
                0,
                InferenceFact::dt_shape(f32::datum_type(), [batch, expect.inputs]),
            )
            .map_err(tract_err("type"))?;
        let typed = model.into_optimized().map_err(tract_err("optimize"))?;
        let fact = typed.output_fact(0).map_err(tract_err("optimize"))?;
        if fact.datum_type != f32::datum_type() {
            return Err(PolicyError::ElementType {
                path: path.into(),
                role: Role::Output,
                name: output_name.clone(),
                elem_type: format!("{:?}", fact.datum_type),
            });
        }
        if fact.shape.as_concrete() != Some(&[batch, expect.outputs][..]) {
            return Err(PolicyError::OutputShape {
                path: path.into(),
                name: output_name.clone(),
                batch,
                outputs: expect.outputs,
                found: format!("{:?}", fact.shape),
            });
        }
        let plan = typed.into_runnable().map_err(tract_err("plan"))?;
        let state = plan.spawn().map_err(tract_err("plan"))?;
        let input_tensor =
            Tensor::zero::<f32>(&[batch, expect.inputs]).map_err(tract_err("plan"))?;
        let dense = DenseChain::from_graph(graph, &input_name, &output_name, batch);
        let mut net = OnnxNet {
            path: path.into(),
            input_name,
            output_name,
            inputs: expect.inputs,
            outputs: expect.outputs,
            batch,
            metadata: proto
                .metadata_props
                .iter()
                .map(|e| (e.key.clone(), e.value.clone()))
                .collect(),
            producer: proto.producer_name.clone(),
            state,
            input: Arc::new(input_tensor),
            dense: None,
            poisoned: false,
        };
        if let Some(chain) = dense {
            net.adopt_if_parity(chain)?;
        }
        Ok(net)
    }

    /// Runs `chain` and tract on seeded probes and keeps the chain when they
    /// agree to [`PARITY_TOLERANCE`]; when they disagree the file is
    /// refused (one engine misreads it, and which cannot be told here).
    fn adopt_if_parity(&mut self, mut chain: DenseChain) -> Result<(), PolicyError> {
        if chain.inputs() != self.inputs || chain.outputs() != self.outputs {
            tracing::debug!(path = %self.path.display(), "dense chain widths differ from the spec; running on tract");
            return Ok(());
        }
        let n_in = self.batch * self.inputs;
        let n_out = self.batch * self.outputs;
        let mut x = vec![0.0f32; n_in];
        let (mut reference, mut candidate) = (vec![0.0f32; n_out], vec![0.0f32; n_out]);
        let mut seed: u64 = 0x9E37_79B9_7F4A_7C15;
        for probe in 0..=PARITY_PROBES {
            for v in x.iter_mut() {
                // splitmix64 → uniform in [−2, 2); probe 0 is all zeros.
                seed = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = seed;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                z ^= z >> 31;
                *v = if probe == 0 {
                    0.0
                } else {
                    (z >> 40) as f32 / (1u64 << 24) as f32 * 4.0 - 2.0
                };
            }
            self.run_unchecked(&x, &mut reference)
                .map_err(|e| PolicyError::Tract {
                    path: self.path.clone(),
                    stage: "run",
                    message: format!("{e:#}"),
                })?;
            chain.run(&x, &mut candidate);
            let differs = reference.iter().zip(&candidate).position(|(r, c)| {
                let close = (r - c).abs() <= PARITY_TOLERANCE * r.abs().max(1.0);
                !close
            });
            if let Some(index) = differs {
                return Err(PolicyError::EngineDisagreement {
                    path: self.path.clone(),
                    probe,
                    index,
                    dense: candidate[index],
                    tract: reference[index],
                });
            }
        }
        self.dense = Some(chain);
        Ok(())
    }

    /// What evaluates this net on each run.
    pub fn engine(&self) -> Engine {
        if self.dense.is_some() {
            Engine::Dense
        } else {
            Engine::Tract
        }
    }

    /// The dense layers, when the net runs on [`Engine::Dense`].
    pub fn dense_layers(&self) -> Option<&[DenseLayerWeights]> {
        self.dense.as_ref().map(DenseChain::layers)
    }

    /// Runs the net on `input` (`batch × inputs` values, row-major) into
    /// `output` (`batch × outputs`).
    pub fn run(&mut self, input: &[f32], output: &mut [f32]) -> Result<(), PolicyError> {
        if self.poisoned {
            return Err(PolicyError::Poisoned {
                path: self.path.clone(),
            });
        }
        let expected = self.batch * self.inputs;
        if input.len() != expected {
            return Err(PolicyError::InputLength {
                expected,
                found: input.len(),
            });
        }
        let expected = self.batch * self.outputs;
        if output.len() != expected {
            return Err(PolicyError::OutputLength {
                expected,
                found: output.len(),
            });
        }
        if let Some(index) = input.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::NonFiniteInput {
                index,
                value: input[index],
            });
        }
        if let Some(chain) = self.dense.as_mut() {
            chain.run(input, output);
        } else {
            self.run_tract(input, output)?;
        }
        if let Some(index) = output.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::NonFiniteOutput {
                path: self.path.clone(),
                index,
                value: output[index],
            });
        }
        Ok(())
    }

    /// One run on tract, panics caught (a panic poisons the net).
    fn run_tract(&mut self, input: &[f32], output: &mut [f32]) -> Result<(), PolicyError> {
        match catch_unwind(AssertUnwindSafe(|| self.run_unchecked(input, output))) {
            Ok(result) => result.map_err(|e| PolicyError::Run {
                path: self.path.clone(),
                message: format!("{e:#}"),
            }),
            Err(payload) => {
                self.poisoned = true;
                Err(PolicyError::Run {
                    path: self.path.clone(),
                    message: panic_message(&*payload),
                })
            }
        }
    }

    fn run_unchecked(&mut self, input: &[f32], output: &mut [f32]) -> TractResult<()> {
        // Unique again since the previous run ended; make_mut would copy
        // (allocate) only if the state still held it.
        let tensor = Arc::make_mut(&mut self.input);
        tensor
            .try_as_plain_ram_mut()?
            .as_slice_mut::<f32>()?
            .copy_from_slice(input);
        let outputs = self
            .state
            .run(tvec![TValue::from_const(Arc::clone(&self.input))])?;
        let result = outputs.first().context("the plan returned no output")?;
        let values = result.try_as_plain_ram()?.as_slice::<f32>()?;
        ensure!(
            values.len() == output.len(),
            "output has {} values, expected {}",
            values.len(),
            output.len()
        );
        output.copy_from_slice(values);
        Ok(())
    }

    /// The file the net came from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Name of the graph input.
    pub fn input_name(&self) -> &str {
        &self.input_name
    }

    /// Name of the graph output being computed.
    pub fn output_name(&self) -> &str {
        &self.output_name
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.inputs
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        self.outputs
    }

    /// Samples per run.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The file's `producer_name` (`wrenchpilot`, `pytorch`, ...).
    pub fn producer(&self) -> &str {
        &self.producer
    }

    /// The value of a `metadata_props` key of the file.
    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}
