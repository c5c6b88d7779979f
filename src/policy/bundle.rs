//! The model bundle the daemon flies (DESIGN.md §8): a directory with
//! `controller.onnx`, the allocation net and its metadata, and `bundle.toml`
//! ([`BundleMeta`]: format version, airframe name and SHA-256, observation
//! layout, PCA box, allocation kind, guard residual bound, SHA-256 of both
//! ONNX files, training provenance).
//!
//! [`Bundle::load`] checks all of it against the airframe and the files and
//! says which check failed.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::allocation_net::{parse_versioned_toml, read_versioned_toml, write_toml};
use super::observation::{
    CONTROLLER_INPUT, CONTROLLER_OUTPUT, HEADING_OBSERVATION_LAYOUT, OBSERVATION_LAYOUT,
    OBSERVATION_WIDTH, ObservationFrame,
};
use super::{
    AllocationKind, AllocationMeta, BundleError, NetAllocator, NetSpec, OnnxNet, sha256_file,
    sha256_hex,
};
use crate::airframe::Airframe;
use crate::allocation::WrenchBox;

/// Version of the `bundle.toml` layout.
pub const BUNDLE_FORMAT_VERSION: u32 = 2;

/// Why a version-1 bundle is refused.
pub const BUNDLE_OUTDATED: &str = "it was made with the old PCA box (principal axes ordered by \
variance, not matched to the body axes: its controller's commands mean other wrenches) and \
trained over ±60° of yaw only; retrain it with `wrenchpilot-sitl train` on a regenerated \
allocation net";

/// Name of the bundle metadata file in a bundle directory.
pub const BUNDLE_FILE: &str = "bundle.toml";

/// Name of the controller net in a bundle directory.
pub const CONTROLLER_FILE: &str = "controller.onnx";

/// How the controller was trained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerTraining {
    /// `ppo`.
    pub method: String,
    /// `low` or `high`.
    pub fidelity: String,
    /// `paper` or `position-only`.
    pub reward: String,
    /// The kernels of that setting as trained (`params/reward.toml`'s
    /// table, or `--reward-file`'s); absent in bundles from before it was
    /// recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward_weights: Option<toml::Table>,
    /// Environment interactions used.
    pub env_steps: u64,
    /// Seed.
    pub seed: u64,
    /// Wall time of training, s.
    pub wall_s: f64,
    /// Success rate of the exported iterate's training iteration (0–1):
    /// its stochastic episodes, the net alone.
    pub success_rate: f64,
    /// Success rate (0–1) of the exported iterate in the training's
    /// validation: its mean action flown as the daemon flies it on a
    /// set-point (with the default integral action) on fixed seeded
    /// episodes. Absent when the last iterate was exported without
    /// validation, and in bundles from before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_success_rate: Option<f64>,
    /// Training iteration the controller is from (absent in bundles from
    /// before the best iterate was exported: the last one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exported_iteration: Option<u64>,
    /// Checkpoint the run was initialized from, if any.
    pub init_from: Option<String>,
    /// How that checkpoint was picked from a policy library (`train
    /// --library`), if it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<LibrarySelection>,
    /// Program that made it.
    pub created_by: String,
}

/// A jump-start's choice from a policy library (paper Algorithm 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LibrarySelection {
    /// The library directory.
    pub library: String,
    /// The measure (`r`, `wd` or `c`).
    pub measure: String,
    /// The entry chosen.
    pub entry: String,
    /// Its score.
    pub score: f64,
    /// Environment interactions spent scoring the library; counted in
    /// `env_steps` and where the learning curve starts.
    pub interactions: u64,
    /// Wall time of scoring, s.
    pub wall_s: f64,
    /// The rotor count the scored entries were restricted to (absent:
    /// every rotor count, or not recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotors: Option<usize>,
    /// `m_r`: the environments each finalist was flown in (absent: not
    /// recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub m_r_envs: Option<usize>,
    /// `m_r`: the environments of the screening flight of every entry
    /// (absent: not screened, or not recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub screen_envs: Option<usize>,
}

/// `bundle.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BundleMeta {
    /// [`BUNDLE_FORMAT_VERSION`].
    pub format_version: u32,
    /// Airframe name.
    pub airframe: String,
    /// SHA-256 (hex) of the airframe file.
    pub airframe_sha256: String,
    /// Names of the controller's inputs, in order: the layout of its
    /// observation frame ([`OBSERVATION_LAYOUT`] for `world`,
    /// [`HEADING_OBSERVATION_LAYOUT`] for `heading`).
    pub observation: Vec<String>,
    /// Controller file, relative to the bundle directory.
    pub controller_onnx: String,
    /// SHA-256 (hex) of the controller file.
    pub controller_sha256: String,
    /// Allocation kind.
    pub allocation_kind: AllocationKind,
    /// Allocation metadata file, relative to the bundle directory (it names
    /// the allocation ONNX file and its SHA-256).
    pub allocation_meta: String,
    /// SHA-256 (hex) of the allocation ONNX file.
    pub allocation_sha256: String,
    /// The PCA box the controller's commands are coordinates of.
    #[serde(rename = "box")]
    pub wrench_box: WrenchBox,
    /// Largest `‖F u_net − w‖₂` (N and N·m mixed) the guard accepts from the
    /// allocation net for an admissible wrench; above it the QP takes over.
    pub guard_residual_bound: f64,
    /// Provenance.
    pub training: ControllerTraining,
}

impl BundleMeta {
    /// Reads `bundle.toml`.
    pub fn load(path: &Path) -> Result<Self, BundleError> {
        read_versioned_toml(path, BUNDLE_FORMAT_VERSION, BUNDLE_OUTDATED)
    }

    /// Parses the text of a `bundle.toml` (`path` names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self, BundleError> {
        parse_versioned_toml(path, text, BUNDLE_FORMAT_VERSION, BUNDLE_OUTDATED)
    }

    /// Writes it.
    pub fn save(&self, path: &Path) -> Result<(), BundleError> {
        write_toml(path, self)
    }
}

/// A loaded, checked bundle: both nets ready to run.
pub struct Bundle {
    /// The bundle directory.
    pub dir: PathBuf,
    /// `bundle.toml`.
    pub meta: BundleMeta,
    /// The frame of the controller's observation (from its recorded layout).
    pub frame: ObservationFrame,
    /// The controller, observation → box command (single sample).
    pub controller: OnnxNet,
    /// The allocation net behind the [`crate::allocation::Allocator`] interface.
    pub allocation: NetAllocator,
}

impl Bundle {
    /// Loads the bundle in `dir` for `airframe`, checking the format
    /// version, the airframe (name, SHA-256 of its file, rotor count), the
    /// observation layout, both ONNX files' SHA-256 and shapes, and that the
    /// allocation metadata agrees with the bundle.
    pub fn load(dir: &Path, airframe: &Airframe) -> Result<Bundle, BundleError> {
        let meta_path = dir.join(BUNDLE_FILE);
        let meta = BundleMeta::load(&meta_path)?;
        let invalid = |message: String| BundleError::Invalid {
            path: meta_path.clone(),
            message,
        };
        if meta.format_version != BUNDLE_FORMAT_VERSION {
            return Err(invalid(format!(
                "format_version {} is not {BUNDLE_FORMAT_VERSION}",
                meta.format_version
            )));
        }
        if meta.airframe != airframe.name {
            return Err(invalid(format!(
                "made for airframe `{}`, not `{}`",
                meta.airframe, airframe.name
            )));
        }
        if let Some(src) = &airframe.source {
            let sha = sha256_file(src)?;
            if sha != meta.airframe_sha256 {
                return Err(invalid(format!(
                    "airframe file {} has SHA-256 {sha}, the bundle was made for {}",
                    src.display(),
                    meta.airframe_sha256
                )));
            }
        }
        let Some(frame) = ObservationFrame::from_layout(&meta.observation) else {
            return Err(invalid(format!(
                "observation layout {:?} is neither the world layout {:?} nor the heading \
                 layout {:?}",
                meta.observation, OBSERVATION_LAYOUT, HEADING_OBSERVATION_LAYOUT
            )));
        };
        if !(meta.guard_residual_bound.is_finite() && meta.guard_residual_bound > 0.0) {
            return Err(invalid(format!(
                "guard_residual_bound = {} must be positive",
                meta.guard_residual_bound
            )));
        }
        let controller_path = dir.join(&meta.controller_onnx);
        let bytes = super::onnx_net::read_net_file(&controller_path)?;
        let sha = sha256_hex(&bytes);
        if sha != meta.controller_sha256 {
            return Err(invalid(format!(
                "{} has SHA-256 {sha}, expected {}",
                meta.controller_onnx, meta.controller_sha256
            )));
        }
        let spec = NetSpec::named(CONTROLLER_INPUT, CONTROLLER_OUTPUT, OBSERVATION_WIDTH, 6);
        let controller = OnnxNet::from_bytes(&controller_path, &bytes, &spec, 1)?;
        let allocation = NetAllocator::load_meta(
            &dir.join(&meta.allocation_meta),
            meta.allocation_kind,
            airframe,
        )?;
        let alloc_meta: &AllocationMeta = allocation.meta();
        if alloc_meta.onnx_sha256 != meta.allocation_sha256 {
            return Err(invalid(format!(
                "allocation net {} has SHA-256 {}, the bundle records {}",
                alloc_meta.onnx, alloc_meta.onnx_sha256, meta.allocation_sha256
            )));
        }
        if alloc_meta.wrench_box != meta.wrench_box {
            return Err(invalid(
                "the allocation net's box differs from the bundle's box".into(),
            ));
        }
        Ok(Bundle {
            dir: dir.to_path_buf(),
            frame,
            meta,
            controller,
            allocation,
        })
    }
}
