//! Allocation nets as shipped in `models/<airframe>/`: the ONNX file, its
//! metadata (`allocation.toml` / `allocation_constrained.toml`), and the
//! [`NetAllocator`] that runs it behind the common [`Allocator`] interface.
//!
//! The net maps box coordinates `c ∈ [−1, 1]⁶` of a wrench (DESIGN.md §5) to
//! thrusts normalized to the thrust range (DESIGN.md §7). Loading checks the
//! airframe's SHA-256 and name, the ONNX file's SHA-256, names and widths.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::{NetSpec, OnnxNet, PolicyError};
use crate::airframe::Airframe;
use crate::allocation::{
    AllocationError, AllocationProblem, Allocator, BOX_VERSION, Method, WrenchBox,
};
use crate::wrench::Wrench;

/// Version of the metadata layout.
pub const ALLOCATION_META_VERSION: u32 = 2;

/// Why a version-1 allocation metadata file is refused.
pub const ALLOCATION_OUTDATED: &str = "it was made with the old PCA box (principal axes ordered by \
variance, not matched to the body axes), whose box coordinates mean other wrenches; \
regenerate it with `wrenchpilot-sitl train-alloc` (or `alloc-table`)";
/// Name of the allocation nets' ONNX input.
pub const ALLOCATION_INPUT: &str = "box_command";
/// Name of the allocation nets' ONNX output.
pub const ALLOCATION_OUTPUT: &str = "thrust_normalized";

/// Which expert a net imitates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AllocationKind {
    /// The unbounded expert (a linear map).
    Unconstrained,
    /// The bounded expert.
    Constrained,
}

impl AllocationKind {
    /// File stem in a model directory: `allocation` or `allocation_constrained`.
    pub fn stem(self) -> &'static str {
        match self {
            AllocationKind::Unconstrained => "allocation",
            AllocationKind::Constrained => "allocation_constrained",
        }
    }

    /// `unconstrained` or `constrained`.
    pub fn name(self) -> &'static str {
        match self {
            AllocationKind::Unconstrained => "unconstrained",
            AllocationKind::Constrained => "constrained",
        }
    }
}

impl fmt::Display for AllocationKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Accuracy against the QP expert (normalized thrust units, paper Table II).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeasuredAccuracy {
    /// Largest absolute error.
    pub max_abs: f64,
    /// Mean absolute error.
    pub mean_abs: f64,
    /// Fresh samples it was measured on.
    pub samples: usize,
}

/// How the net was made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AllocationTraining {
    /// `least-squares` (exact fit of the linear net) or `adam`.
    pub method: String,
    /// Labelled training samples.
    pub samples: usize,
    /// Epochs (0 for least squares).
    pub epochs: usize,
    /// Seed of sampling and training.
    pub seed: u64,
    /// Wall time of labelling and training, s.
    pub wall_s: f64,
    /// Program that made it.
    pub created_by: String,
}

/// The metadata file next to an allocation net.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AllocationMeta {
    /// [`ALLOCATION_META_VERSION`].
    pub format_version: u32,
    /// Which expert.
    pub kind: AllocationKind,
    /// Airframe name.
    pub airframe: String,
    /// SHA-256 (hex) of the airframe file the net was trained for.
    pub airframe_sha256: String,
    /// ONNX file name, relative to the metadata file.
    pub onnx: String,
    /// SHA-256 (hex) of the ONNX file.
    pub onnx_sha256: String,
    /// Number of rotors (output width).
    pub rotors: usize,
    /// How the box was built ([`BOX_VERSION`]; files without the field
    /// predate it and are version 2).
    #[serde(default = "box_version_2")]
    pub box_version: u32,
    /// The box the inputs are coordinates of.
    #[serde(rename = "box")]
    pub wrench_box: WrenchBox,
    /// Accuracy measured against the expert after training.
    pub accuracy: MeasuredAccuracy,
    /// Provenance.
    pub training: AllocationTraining,
}

/// Why a model directory's allocation net was refused.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    /// The metadata is malformed or does not match the airframe or the files.
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The metadata file.
        path: PathBuf,
        /// What does not match.
        message: String,
    },
    /// The ONNX file was refused by the runtime.
    #[error(transparent)]
    Net(#[from] PolicyError),
}

/// SHA-256 of bytes, lower-case hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// SHA-256 of a file, lower-case hex.
pub fn sha256_file(path: &Path) -> Result<String, BundleError> {
    let bytes = super::onnx_net::read_net_file(path)?;
    Ok(sha256_hex(&bytes))
}

/// Reads a metadata TOML file (allocation or bundle metadata); a parse error
/// names the file and gives the parser's first line.
fn parse_toml<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T, BundleError> {
    toml::from_str(text).map_err(|e| BundleError::Invalid {
        path: path.into(),
        message: e.to_string().lines().next().unwrap_or_default().to_string(),
    })
}

/// Reads a versioned metadata file: its `format_version` is checked first,
/// from the raw table, so that a file of an older layout is refused with
/// `outdated` (what changed and how to regenerate it) rather than with the
/// first field the new layout misses.
pub(crate) fn read_versioned_toml<T: serde::de::DeserializeOwned>(
    path: &Path,
    expected: u32,
    outdated: &str,
) -> Result<T, BundleError> {
    let text = crate::files::read_bounded_string(path, crate::files::TEXT_FILE_LIMIT).map_err(
        |source| PolicyError::Io {
            path: path.into(),
            source,
        },
    )?;
    parse_versioned_toml(path, &text, expected, outdated)
}

/// [`read_versioned_toml`] on text already read (`path` names it in errors).
pub(crate) fn parse_versioned_toml<T: serde::de::DeserializeOwned>(
    path: &Path,
    text: &str,
    expected: u32,
    outdated: &str,
) -> Result<T, BundleError> {
    let table: toml::Table = parse_toml(path, text)?;
    let invalid = |message: String| BundleError::Invalid {
        path: path.into(),
        message,
    };
    match table.get("format_version").and_then(|v| v.as_integer()) {
        None => return Err(invalid("no integer `format_version`".into())),
        Some(v) if v < i64::from(expected) => {
            return Err(invalid(format!(
                "format_version {v} is older than {expected}: {outdated}"
            )));
        }
        Some(v) if v != i64::from(expected) => {
            return Err(invalid(format!(
                "format_version {v} is newer than this program's {expected}"
            )));
        }
        Some(_) => {}
    }
    parse_toml(path, text)
}

/// Writes `value` as a TOML file.
pub(crate) fn write_toml<T: Serialize>(path: &Path, value: &T) -> Result<(), BundleError> {
    let text = toml::to_string(value).map_err(|e| BundleError::Invalid {
        path: path.into(),
        message: e.to_string(),
    })?;
    std::fs::write(path, text).map_err(|source| {
        BundleError::Net(PolicyError::Io {
            path: path.into(),
            source,
        })
    })
}

fn box_version_2() -> u32 {
    2
}

impl AllocationMeta {
    /// Path of the metadata file of `kind` in a model directory.
    pub fn path(dir: &Path, kind: AllocationKind) -> PathBuf {
        dir.join(format!("{}.toml", kind.stem()))
    }

    /// Reads a metadata file.
    pub fn load(path: &Path) -> Result<Self, BundleError> {
        let meta: Self = read_versioned_toml(path, ALLOCATION_META_VERSION, ALLOCATION_OUTDATED)?;
        if !(2..=BOX_VERSION).contains(&meta.box_version) {
            return Err(BundleError::Invalid {
                path: path.into(),
                message: format!(
                    "box_version {} is not one this program reads (2 to {BOX_VERSION})",
                    meta.box_version
                ),
            });
        }
        Ok(meta)
    }

    /// Writes it as TOML.
    pub fn save(&self, path: &Path) -> Result<(), BundleError> {
        write_toml(path, self)
    }
}

/// An allocation net loaded and checked against its airframe.
pub struct NetAllocator {
    problem: AllocationProblem,
    meta: AllocationMeta,
    net: OnnxNet,
    input: [f32; 6],
    output: Vec<f32>,
}

impl NetAllocator {
    /// Loads the net of `kind` from `dir` for `airframe` (whose file must be
    /// the one the net was trained for: same name and SHA-256).
    pub fn load(
        dir: &Path,
        kind: AllocationKind,
        airframe: &Airframe,
    ) -> Result<Self, BundleError> {
        NetAllocator::load_meta(&AllocationMeta::path(dir, kind), kind, airframe)
    }

    /// Loads the net described by the metadata file `meta_path` (its ONNX
    /// file relative to it), which must be of `kind` and for `airframe`.
    pub fn load_meta(
        meta_path: &Path,
        kind: AllocationKind,
        airframe: &Airframe,
    ) -> Result<Self, BundleError> {
        let meta_path = meta_path.to_path_buf();
        let dir = meta_path.parent().unwrap_or(Path::new("."));
        let meta = AllocationMeta::load(&meta_path)?;
        let mismatch = |message: String| BundleError::Invalid {
            path: meta_path.clone(),
            message,
        };
        if meta.format_version != ALLOCATION_META_VERSION {
            return Err(mismatch(format!(
                "format_version {} is not {ALLOCATION_META_VERSION}",
                meta.format_version
            )));
        }
        if meta.kind != kind {
            return Err(mismatch(format!("kind is {}, expected {kind}", meta.kind)));
        }
        if meta.airframe != airframe.name {
            return Err(mismatch(format!(
                "trained for airframe `{}`, not `{}`",
                meta.airframe, airframe.name
            )));
        }
        if let Some(src) = &airframe.source {
            let sha = sha256_file(src)?;
            if sha != meta.airframe_sha256 {
                return Err(mismatch(format!(
                    "airframe file {} has SHA-256 {sha}, the net was trained for {}",
                    src.display(),
                    meta.airframe_sha256
                )));
            }
        }
        if meta.rotors != airframe.rotor_count() {
            return Err(mismatch(format!(
                "has {} rotors, the airframe {}",
                meta.rotors,
                airframe.rotor_count()
            )));
        }
        let onnx_path = dir.join(&meta.onnx);
        let bytes = super::onnx_net::read_net_file(&onnx_path)?;
        let sha = sha256_hex(&bytes);
        if sha != meta.onnx_sha256 {
            return Err(mismatch(format!(
                "{} has SHA-256 {sha}, expected {}",
                meta.onnx, meta.onnx_sha256
            )));
        }
        let spec = NetSpec::named(ALLOCATION_INPUT, ALLOCATION_OUTPUT, 6, meta.rotors);
        let net = OnnxNet::from_bytes(&onnx_path, &bytes, &spec, 1)?;
        let n = meta.rotors;
        Ok(NetAllocator {
            problem: AllocationProblem::from_airframe(airframe),
            meta,
            net,
            input: [0.0; 6],
            output: vec![0.0; n],
        })
    }

    /// The metadata.
    pub fn meta(&self) -> &AllocationMeta {
        &self.meta
    }

    /// The loaded net.
    pub fn net(&self) -> &OnnxNet {
        &self.net
    }
}

impl Allocator for NetAllocator {
    fn method(&self) -> Method {
        Method::Net
    }

    fn problem(&self) -> &AllocationProblem {
        &self.problem
    }

    fn allocate_into(
        &mut self,
        wrench: &Wrench,
        thrusts: &mut [f64],
    ) -> Result<(), AllocationError> {
        self.problem.check_request(wrench, thrusts)?;
        let c = self.meta.wrench_box.to_command(wrench);
        for k in 0..6 {
            self.input[k] = c[k] as f32;
        }
        self.net
            .run(&self.input, &mut self.output)
            .map_err(|e| AllocationError::SolverFailed {
                stage: "allocation net",
                status: e.to_string(),
            })?;
        for (i, t) in thrusts.iter_mut().enumerate() {
            *t =
                self.problem.thrust_min()[i] + self.problem.thrust_range(i) * self.output[i] as f64;
        }
        Ok(())
    }
}
