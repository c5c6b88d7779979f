//! Control allocation: the admissible wrench set and its PCA box, the QP
//! expert (clarabel, lexicographic) with its exact active-set fast path, the
//! linear allocators, batch labelling, and the flyability verdict.
//!
//! Every method sits behind [`Allocator`]; the unallocated wrench is part of
//! every [`Allocation`].

mod active_set;
mod allocator;
pub mod box_qp;
mod error;
mod flyability;
mod labeler;
mod pca_box;
mod pinv;
mod problem;
mod qp;
mod wrench_set;

pub use active_set::{ActiveSetExpert, PENALTY};
pub use allocator::{Allocation, Allocator, Method, allocator};
pub use error::AllocationError;
pub use flyability::{Flyability, HOVER_MARGIN, HOVER_RESIDUAL_TOLERANCE};
pub use labeler::{LABEL_CHUNK, LabelKind, LabelReport, Labeler};
pub use pca_box::{
    BOX_VERSION, CHART_PREFERENCE, CHART_TOLERANCE, DEGENERATE_AXIS_TOLERANCE,
    NULL_VARIANCE_TOLERANCE, WrenchBox, canonical_axes,
};
pub use pinv::{MinNormAllocator, PinvAllocator};
pub use problem::{AllocationProblem, EXACT_TOLERANCE, RANK_TOLERANCE, rank};
pub use qp::QpExpert;
pub use wrench_set::{MAX_HULL_ROTORS, WrenchSet, zonotope_volume};
