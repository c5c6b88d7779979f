//! Checkpoints of one network (and optionally its Adam state): tensors in
//! `DIR/NAME.safetensors`, metadata in `DIR/NAME.toml`. Several nets
//! (`actor`, `critic`, …) share a directory under different names.
//!
//! Tensors (dtype `F32` or `F64`, the net's element type):
//! `layers.{i}.weight` `[outputs, inputs]`, `layers.{i}.bias` `[outputs]`
//! (PyTorch `nn.Linear` names and layout, `i` counting dense layers from 0),
//! and with Adam `adam.m.layers.{i}.weight`, `adam.m.layers.{i}.bias`,
//! `adam.v.…` in the same layout.
//!
//! Metadata (TOML): `format_version`, `dtype`, `created_by`, `seed`,
//! `step` (the caller's training step), the `[shape]` with its
//! `[[shape.layers]]` (outputs and activation), `[adam]` (hyper-parameters
//! and step count, present when Adam state is saved) and a free-form
//! `[provenance]` table.

use std::collections::HashMap;
use std::fmt::Display;
use std::path::{Path, PathBuf};

use safetensors::SafeTensors;
use safetensors::tensor::TensorView;
use serde::{Deserialize, Serialize};

use super::{Adam, AdamConfig, AdamState, Mlp, MlpShape, Scalar};

/// Version of the checkpoint layout written by [`save`].
pub const FORMAT_VERSION: u32 = 1;

/// What [`load`] returns: the net, its Adam state if saved, the metadata.
pub type Loaded<T> = (Mlp<T>, Option<Adam<T>>, CheckpointMeta);

/// Caller-supplied metadata of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Program and version that wrote the checkpoint.
    pub created_by: String,
    /// Seed of the run (must be < 2⁶³ to fit a TOML integer).
    pub seed: u64,
    /// Training progress in the caller's units (e.g. PPO iterations;
    /// must be < 2⁶³).
    pub step: u64,
    /// Free-form provenance: airframe, parent library entry, git revision…
    #[serde(default)]
    pub provenance: toml::Table,
}

impl CheckpointMeta {
    /// Metadata with `created_by = "wrenchpilot-sitl VERSION"`, step 0 and
    /// empty provenance.
    pub fn new(seed: u64) -> Self {
        CheckpointMeta {
            created_by: concat!("wrenchpilot-sitl ", env!("CARGO_PKG_VERSION")).to_string(),
            seed,
            step: 0,
            provenance: toml::Table::new(),
        }
    }
}

/// The `[adam]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct AdamHeader {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    step: u64,
}

/// The whole TOML file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct MetaFile {
    format_version: u32,
    dtype: String,
    created_by: String,
    seed: u64,
    step: u64,
    shape: MlpShape,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    adam: Option<AdamHeader>,
    #[serde(default)]
    provenance: toml::Table,
}

/// A checkpoint that cannot be written or read, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading or writing a file failed.
    #[error("checkpoint {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The metadata file is not valid TOML of the expected layout.
    #[error("checkpoint {path}: malformed metadata: {message}")]
    Toml {
        /// The file.
        path: PathBuf,
        /// Parser message.
        message: String,
    },
    /// Metadata that cannot be written (e.g. a seed ≥ 2⁶³).
    #[error("checkpoint {path}: cannot write metadata: {message}")]
    Unwritable {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A layout version this code does not read.
    #[error("checkpoint {path}: format version {found}, this build reads {supported}")]
    FormatVersion {
        /// The file.
        path: PathBuf,
        /// Version in the file.
        found: u32,
        /// [`FORMAT_VERSION`].
        supported: u32,
    },
    /// The shape in the metadata cannot describe a net.
    #[error("checkpoint {path}: {message}")]
    InvalidShape {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The net in the checkpoint is not the one the caller expects.
    #[error("checkpoint {path}: {detail} (checkpoint shape {found}, expected {expected})")]
    ShapeMismatch {
        /// The metadata file.
        path: PathBuf,
        /// First difference, e.g. `layer 2 has 24 outputs, expected 32`.
        detail: String,
        /// Shape in the checkpoint.
        found: String,
        /// Shape expected.
        expected: String,
    },
    /// The tensor file is not valid safetensors.
    #[error("checkpoint {path}: invalid safetensors: {message}")]
    SafeTensors {
        /// The file.
        path: PathBuf,
        /// Parser message.
        message: String,
    },
    /// A tensor the metadata calls for is absent.
    #[error("checkpoint {path}: missing tensor `{name}`")]
    MissingTensor {
        /// The tensor file.
        path: PathBuf,
        /// Tensor name.
        name: String,
    },
    /// A tensor of another element type than expected.
    #[error("checkpoint {path}: tensor `{name}` has dtype {found}, expected {expected}")]
    Dtype {
        /// The file.
        path: PathBuf,
        /// Tensor name (or `metadata` for the `dtype` key).
        name: String,
        /// Dtype found.
        found: String,
        /// Dtype expected.
        expected: String,
    },
    /// A tensor whose dimensions differ from the metadata's shape.
    #[error("checkpoint {path}: tensor `{name}` has shape {found:?}, expected {expected:?}")]
    TensorShape {
        /// The tensor file.
        path: PathBuf,
        /// Tensor name.
        name: String,
        /// Dimensions found.
        found: Vec<usize>,
        /// Dimensions expected.
        expected: Vec<usize>,
    },
}

/// `DIR/NAME.safetensors` and `DIR/NAME.toml`.
pub fn paths(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    (
        dir.join(format!("{name}.safetensors")),
        dir.join(format!("{name}.toml")),
    )
}

fn tensor_names(prefix: &str, i: usize) -> (String, String) {
    (
        format!("{prefix}layers.{i}.weight"),
        format!("{prefix}layers.{i}.bias"),
    )
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Writes `mlp` (and `adam`, if given) as checkpoint `name` in `dir`
/// (created if missing), replacing an existing one. Each file is written to
/// a temporary name and renamed into place.
///
/// # Panics
/// If `adam` is not for `mlp.param_count()` parameters.
pub fn save<T: Scalar>(
    dir: &Path,
    name: &str,
    mlp: &Mlp<T>,
    adam: Option<&Adam<T>>,
    meta: &CheckpointMeta,
) -> Result<(), CheckpointError> {
    let (st_path, toml_path) = paths(dir, name);
    std::fs::create_dir_all(dir).map_err(|source| CheckpointError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    if let Some(a) = adam {
        assert_eq!(
            a.len(),
            mlp.param_count(),
            "checkpoint::save: Adam state length"
        );
    }
    for (what, v) in [("seed", meta.seed), ("step", meta.step)]
        .into_iter()
        .chain(adam.map(|a| ("adam step", a.step_count())))
    {
        if i64::try_from(v).is_err() {
            return Err(CheckpointError::Unwritable {
                path: toml_path,
                message: format!("{what} {v} does not fit a TOML integer (< 2^63)"),
            });
        }
    }

    // Tensor bytes: (name, shape, little-endian bytes).
    let mut blobs: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    let mut push = |prefix: &str, flat: &[T]| {
        for i in 0..mlp.layer_count() {
            let l = mlp.layer(i);
            let (wn, bn) = tensor_names(prefix, i);
            let mut w = Vec::new();
            T::extend_le_bytes(&flat[mlp.weight_range(i)], &mut w);
            let mut b = Vec::new();
            T::extend_le_bytes(&flat[mlp.bias_range(i)], &mut b);
            blobs.push((wn, vec![l.outputs, l.inputs], w));
            blobs.push((bn, vec![l.outputs], b));
        }
    };
    push("", mlp.params());
    if let Some(a) = adam {
        push("adam.m.", a.m());
        push("adam.v.", a.v());
    }
    let st_err = |e: &dyn Display| CheckpointError::SafeTensors {
        path: st_path.clone(),
        message: e.to_string(),
    };
    let views = blobs
        .iter()
        .map(|(n, shape, bytes)| {
            TensorView::new(T::DTYPE, shape.clone(), bytes).map(|v| (n.clone(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| st_err(&e))?;
    let mut info = HashMap::new();
    info.insert("format".to_string(), "wrenchpilot-mlp".to_string());
    let bytes = safetensors::serialize(views, Some(info)).map_err(|e| st_err(&e))?;

    let file = MetaFile {
        format_version: FORMAT_VERSION,
        dtype: T::NAME.to_string(),
        created_by: meta.created_by.clone(),
        seed: meta.seed,
        step: meta.step,
        shape: mlp.shape().clone(),
        adam: adam.map(|a| {
            let c = a.config();
            AdamHeader {
                lr: c.lr,
                beta1: c.beta1,
                beta2: c.beta2,
                eps: c.eps,
                step: a.step_count(),
            }
        }),
        provenance: meta.provenance.clone(),
    };
    let text = toml::to_string(&file).map_err(|e| CheckpointError::Unwritable {
        path: toml_path.clone(),
        message: e.to_string(),
    })?;
    write_atomic(&st_path, &bytes)?;
    write_atomic(&toml_path, text.as_bytes())
}

/// Reads checkpoint `name` from `dir`. With `expected`, the checkpoint's
/// shape (widths and activations) must equal it. Returns the net, its Adam
/// state if one was saved (recording the net's shape), and the metadata.
/// Tensors in the file that the metadata does not call for are ignored.
pub fn load<T: Scalar>(
    dir: &Path,
    name: &str,
    expected: Option<&MlpShape>,
) -> Result<Loaded<T>, CheckpointError> {
    let (st_path, toml_path) = paths(dir, name);
    let text =
        wrenchpilot::files::read_bounded_string(&toml_path, wrenchpilot::files::TEXT_FILE_LIMIT)
            .map_err(|source| CheckpointError::Io {
                path: toml_path.clone(),
                source,
            })?;
    let file: MetaFile = toml::from_str(&text).map_err(|e| CheckpointError::Toml {
        path: toml_path.clone(),
        message: e.to_string(),
    })?;
    if file.format_version != FORMAT_VERSION {
        return Err(CheckpointError::FormatVersion {
            path: toml_path,
            found: file.format_version,
            supported: FORMAT_VERSION,
        });
    }
    if file.dtype != T::NAME {
        return Err(CheckpointError::Dtype {
            path: toml_path,
            name: "metadata".into(),
            found: file.dtype,
            expected: T::NAME.into(),
        });
    }
    if let Err(e) = file.shape.validate() {
        return Err(CheckpointError::InvalidShape {
            path: toml_path,
            message: e.to_string(),
        });
    }
    if let Some(exp) = expected {
        if let Some(detail) = file.shape.mismatch(exp) {
            return Err(CheckpointError::ShapeMismatch {
                path: toml_path,
                detail,
                found: file.shape.to_string(),
                expected: exp.to_string(),
            });
        }
    }

    let bytes =
        wrenchpilot::files::read_bounded(&st_path, wrenchpilot::files::CHECKPOINT_FILE_LIMIT)
            .map_err(|source| CheckpointError::Io {
                path: st_path.clone(),
                source,
            })?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| CheckpointError::SafeTensors {
        path: st_path.clone(),
        message: e.to_string(),
    })?;
    let shape = file.shape;
    let n = shape.param_count();
    let mut scratch = Vec::new();
    let mut read_flat = |prefix: &str| -> Result<Vec<T>, CheckpointError> {
        let mut flat = Vec::with_capacity(n);
        for i in 0..shape.layers.len() {
            let (wn, bn) = tensor_names(prefix, i);
            let (o, inp) = (shape.layers[i].outputs, shape.layer_inputs(i));
            for (tn, dims) in [(wn, vec![o, inp]), (bn, vec![o])] {
                let view = st.tensor(&tn).map_err(|_| CheckpointError::MissingTensor {
                    path: st_path.clone(),
                    name: tn.clone(),
                })?;
                if view.dtype() != T::DTYPE {
                    return Err(CheckpointError::Dtype {
                        path: st_path.clone(),
                        name: tn,
                        found: format!("{:?}", view.dtype()),
                        expected: format!("{:?}", T::DTYPE),
                    });
                }
                if view.shape() != dims.as_slice() {
                    return Err(CheckpointError::TensorShape {
                        path: st_path.clone(),
                        name: tn,
                        found: view.shape().to_vec(),
                        expected: dims,
                    });
                }
                T::from_le_bytes_into(view.data(), &mut scratch);
                flat.extend_from_slice(&scratch);
            }
        }
        Ok(flat)
    };
    let params = read_flat("")?;
    let adam = match &file.adam {
        None => None,
        Some(h) => {
            let m = read_flat("adam.m.")?;
            let v = read_flat("adam.v.")?;
            Some(Adam::from_state(AdamState {
                config: AdamConfig {
                    lr: h.lr,
                    beta1: h.beta1,
                    beta2: h.beta2,
                    eps: h.eps,
                },
                step: h.step,
                m,
                v,
                shape: Some(shape.clone()),
            }))
        }
    };
    let mlp = Mlp::from_params(shape, params).map_err(|e| CheckpointError::InvalidShape {
        path: st_path.clone(),
        message: e.to_string(),
    })?;
    let meta = CheckpointMeta {
        created_by: file.created_by,
        seed: file.seed,
        step: file.step,
        provenance: file.provenance,
    };
    Ok((mlp, adam, meta))
}
