//! Neural policies on the companion computer (DESIGN.md §7–§8).
//!
//! - [`onnx_net`]: ONNX nets loaded with tract, checked against the shapes
//!   the caller expects, and run one control tick at a time ([`OnnxNet`],
//!   [`NetSpec`], [`PolicyError`]);
//! - [`dense`]: the allocation-free dense engine a chain of dense layers runs
//!   on once it reproduced tract;
//! - [`observation`]: the controller's observation in its two frames;
//! - [`allocation_net`]: an allocation net with its metadata, behind the
//!   allocator interface ([`NetAllocator`]);
//! - [`bundle`]: the model bundle the daemon flies;
//! - [`onnx_export`]: the ONNX writer of dense chains, beside the loader.

mod allocation_net;
mod bundle;
mod dense;
mod observation;
pub mod onnx_export;
mod onnx_net;

pub use bundle::{
    BUNDLE_FILE, BUNDLE_FORMAT_VERSION, Bundle, BundleMeta, CONTROLLER_FILE, ControllerTraining,
    LibrarySelection,
};
pub use observation::{
    CONTROLLER_INPUT, CONTROLLER_OUTPUT, HEADING_OBSERVATION_LAYOUT, OBSERVATION_LAYOUT,
    OBSERVATION_WIDTH, ObservationFrame, heading, heading_of_wxyz,
};
pub use onnx_net::{Engine, MAX_ABS_WEIGHT, NetSpec, OnnxNet, PolicyError, Role};

pub use dense::{DenseActivation, DenseChain, DenseLayerWeights, PARITY_TOLERANCE};

pub use allocation_net::{
    ALLOCATION_INPUT, ALLOCATION_META_VERSION, ALLOCATION_OUTPUT, AllocationKind, AllocationMeta,
    AllocationTraining, BundleError, MeasuredAccuracy, NetAllocator, sha256_file, sha256_hex,
};
