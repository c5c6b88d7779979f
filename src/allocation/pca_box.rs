//! The PCA box of the admissible set (paper §III-B-1, DESIGN.md §5): the
//! axis-aligned bounding box of the hull vertices in a frame P of their
//! principal components, made canonical so that box coordinate `k` means the
//! same wrench direction on every airframe.
//!
//! A normalized command `c ∈ [−1, 1]⁶` maps to
//! `w = mean + S R_PSᵀ (center + half_width ⊙ c)`, with `S = diag(scale)`
//! the half-range of the set along each body axis (N or N·m): the principal
//! components are those of the vertices in these scaled (dimensionless)
//! units, so forces and torques are compared by their share of the
//! authority, not by the choice of metre and newton.
//!
//! The canonical frame ([`canonical_axes`]):
//! 1. the covariance's eigenvalues are grouped into eigenspaces (equal
//!    variances within [`EIGEN_CLUSTER_TOLERANCE`] of the largest: the
//!    symmetric airframes' roll and pitch, the quadrotor's two empty
//!    horizontal-force axes);
//! 2. the body wrench axes (Fx, Fy, Fz, τx, τy, τz) are assigned one to one
//!    to the eigenspaces' dimensions by the assignment that maximizes the
//!    summed length of each body axis' projection onto its eigenspace (for
//!    a one-dimensional eigenspace, |cos| to the principal axis); the
//!    search is exhaustive over the 720 assignments, and a later one wins
//!    only by more than [`ASSIGNMENT_TIE_TOLERANCE`], so ties go to the
//!    first in lexicographic order;
//! 3. inside each eigenspace, the axes are the orthonormal basis closest to
//!    the projections of its assigned body axes (the polar factor: Löwdin's
//!    symmetric orthogonalization, independent of order);
//! 4. row `k` of R_PS is the axis assigned to body axis `k`, oriented so
//!    that its component along that body axis is positive.

use nalgebra::{DMatrix, Matrix6, Vector6};
use serde::{Deserialize, Serialize};

use super::wrench_set::{WrenchSet, mean, zonotope_volume};
use super::{AllocationError, AllocationProblem};
use crate::wrench::Wrench;

/// A box axis whose half-width is below this fraction of the widest carries
/// no command (a quadrotor's set is 4-dimensional).
pub const DEGENERATE_AXIS_TOLERANCE: f64 = 1e-9;

/// Eigenvalues of the scaled covariance within this fraction of the largest
/// are one eigenspace (their eigenvectors are then not unique).
pub const EIGEN_CLUSTER_TOLERANCE: f64 = 1e-8;

/// An assignment of body axes replaces the best so far only if its score
/// (a sum of projection lengths, at most 6) is higher by more than this.
pub const ASSIGNMENT_TIE_TOLERANCE: f64 = 1e-9;

/// Version of the box's construction, recorded in bundles and allocation
/// metadata: 1 ordered the principal axes by variance with the largest
/// component positive (not canonical); 2 is the canonical frame in scaled
/// units described in this module.
pub const BOX_VERSION: u32 = 2;

/// The PCA box. Serialised as-is into model bundles.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WrenchBox {
    /// Mean of the hull vertices, body wrench (N, N·m).
    pub mean: [f64; 6],
    /// Half-range of the set along each body axis (N for Fx Fy Fz, N·m for
    /// τx τy τz; 1 where the set has no extent): the unit of the scaled
    /// wrench space in which the axes are orthonormal.
    pub scale: [f64; 6],
    /// Principal axes as rows (R_PS: scaled wrench frame S → PCA frame P);
    /// row `k` is the axis matched to body axis `k` (Fx, Fy, Fz, τx, τy,
    /// τz), positive along it.
    pub axes: [[f64; 6]; 6],
    /// Box centre in P (scaled units).
    pub center: [f64; 6],
    /// Box half-widths in P (scaled units); exactly 0 on degenerate axes.
    pub half_width: [f64; 6],
}

/// Half-range of `vertices` around `m` along each body axis (1 where zero).
fn axis_scales(vertices: &[Wrench], m: &Vector6<f64>) -> Vector6<f64> {
    let mut s = Vector6::zeros();
    for w in vertices {
        s = s.sup(&(w.0 - m).abs());
    }
    let widest = s.max();
    s.map(|x| {
        if x > DEGENERATE_AXIS_TOLERANCE * widest {
            x
        } else {
            1.0
        }
    })
}

/// Every permutation of `0..6` in lexicographic order.
fn permutations() -> Vec<[usize; 6]> {
    let mut out = Vec::with_capacity(720);
    let mut p = [0, 1, 2, 3, 4, 5];
    loop {
        out.push(p);
        // Next permutation (lexicographic).
        let Some(i) = (0..5).rev().find(|&i| p[i] < p[i + 1]) else {
            return out;
        };
        let j = (i + 1..6)
            .rev()
            .find(|&j| p[j] > p[i])
            .expect("a larger element");
        p.swap(i, j);
        p[i + 1..].reverse();
    }
}

/// The canonical principal axes of a symmetric covariance (module docs):
/// row `k` is matched to body axis `k` and positive along it.
pub fn canonical_axes(cov: &Matrix6<f64>) -> Matrix6<f64> {
    let eig = cov.symmetric_eigen();
    let mut order: Vec<usize> = (0..6).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let largest = eig.eigenvalues.amax().max(f64::MIN_POSITIVE);
    // Eigenspaces: runs of (sorted) eigenvalues within the tolerance.
    let mut spaces: Vec<Vec<usize>> = Vec::new();
    for &k in &order {
        match spaces.last_mut() {
            Some(s)
                if (eig.eigenvalues[s[0]] - eig.eigenvalues[k]).abs()
                    <= EIGEN_CLUSTER_TOLERANCE * largest =>
            {
                s.push(k)
            }
            _ => spaces.push(vec![k]),
        }
    }
    // Slot `j` of the assignment is a dimension of eigenspace `slot[j]`.
    let slot: Vec<usize> = spaces
        .iter()
        .enumerate()
        .flat_map(|(s, v)| std::iter::repeat_n(s, v.len()))
        .collect();
    // Length of body axis `b`'s projection onto eigenspace `s`.
    let proj = |s: usize, b: usize| -> f64 {
        spaces[s]
            .iter()
            .map(|&k| eig.eigenvectors[(b, k)].powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let score: Vec<Vec<f64>> = (0..spaces.len())
        .map(|s| (0..6).map(|b| proj(s, b)).collect())
        .collect();
    // perm[b] = the slot body axis b takes.
    let mut best: Option<([usize; 6], f64)> = None;
    for perm in permutations() {
        let total: f64 = (0..6).map(|b| score[slot[perm[b]]][b]).sum();
        if best.is_none_or(|(_, t)| total > t + ASSIGNMENT_TIE_TOLERANCE) {
            best = Some((perm, total));
        }
    }
    let (perm, _) = best.expect("720 permutations");
    let mut axes = Matrix6::zeros();
    for (s, space) in spaces.iter().enumerate() {
        let bodies: Vec<usize> = (0..6).filter(|&b| slot[perm[b]] == s).collect();
        let m = space.len();
        // Coordinates of the assigned body axes' projections in the
        // eigenbasis of the space (m × m), then its polar factor.
        let coords = DMatrix::from_fn(m, m, |i, j| eig.eigenvectors[(bodies[j], space[i])]);
        let svd = coords.svd(true, true);
        let polar = svd.u.expect("u") * svd.v_t.expect("v_t");
        for (j, &b) in bodies.iter().enumerate() {
            let mut v = Vector6::zeros();
            for (i, &k) in space.iter().enumerate() {
                v += eig.eigenvectors.column(k) * polar[(i, j)];
            }
            let pivot = if v[b].abs() > 1e-12 { b } else { v.iamax() };
            if v[pivot] < 0.0 {
                v = -v;
            }
            axes.set_row(b, &v.transpose());
        }
    }
    axes
}

impl WrenchBox {
    /// The box of an admissible set.
    pub fn of(problem: &AllocationProblem) -> Result<Self, AllocationError> {
        Ok(Self::from_vertices(&WrenchSet::of(problem)?.vertices))
    }

    /// Canonical PCA of the given hull vertices in scaled units, then their
    /// bounding box in that frame.
    pub fn from_vertices(vertices: &[Wrench]) -> Self {
        let m = mean(vertices);
        let scale = axis_scales(vertices, &m);
        let scaled: Vec<Vector6<f64>> = vertices
            .iter()
            .map(|w| (w.0 - m).component_div(&scale))
            .collect();
        let cov = scaled
            .iter()
            .fold(Matrix6::zeros(), |acc, z| acc + z * z.transpose())
            / vertices.len().max(1) as f64;
        let r = canonical_axes(&cov);
        let mut lo = Vector6::repeat(f64::INFINITY);
        let mut hi = Vector6::repeat(f64::NEG_INFINITY);
        for z in &scaled {
            let y = r * z;
            lo = lo.inf(&y);
            hi = hi.sup(&y);
        }
        let mut center = (hi + lo) / 2.0;
        let mut half = (hi - lo) / 2.0;
        let widest = half.max();
        for k in 0..6 {
            if half[k] <= DEGENERATE_AXIS_TOLERANCE * widest {
                half[k] = 0.0;
                center[k] = 0.0;
            }
        }
        let mut axes = [[0.0; 6]; 6];
        for k in 0..6 {
            for j in 0..6 {
                axes[k][j] = r[(k, j)];
            }
        }
        WrenchBox {
            mean: m.into(),
            scale: scale.into(),
            axes,
            center: center.into(),
            half_width: half.into(),
        }
    }

    /// R_PS as a matrix (orthonormal, on scaled wrenches).
    pub fn rotation(&self) -> Matrix6<f64> {
        Matrix6::from_fn(|i, j| self.axes[i][j])
    }

    /// Whether box axis `k` carries a command.
    pub fn is_active(&self, k: usize) -> bool {
        self.half_width[k] > 0.0
    }

    /// Number of active axes (the dimension of the admissible set).
    pub fn dimension(&self) -> usize {
        (0..6).filter(|&k| self.is_active(k)).count()
    }

    /// Box-frame coordinates (scaled) of a wrench.
    fn to_frame(&self, wrench: &Wrench) -> Vector6<f64> {
        self.rotation()
            * (wrench.0 - Vector6::from(self.mean)).component_div(&Vector6::from(self.scale))
    }

    /// Normalized command → body wrench. Components on degenerate axes are
    /// ignored.
    pub fn to_wrench(&self, command: &[f64; 6]) -> Wrench {
        let mut y = Vector6::zeros();
        for k in 0..6 {
            y[k] = self.center[k] + self.half_width[k] * command[k];
        }
        let z = self.rotation().transpose() * y;
        Wrench(Vector6::from(self.mean) + z.component_mul(&Vector6::from(self.scale)))
    }

    /// Body wrench → box coordinates of it: `c_k ∈ [−1, 1]` inside the box,
    /// 0 on degenerate axes (the part of `w` off the set's subspace is lost).
    pub fn to_command(&self, wrench: &Wrench) -> [f64; 6] {
        let y = self.to_frame(wrench);
        let mut c = [0.0; 6];
        for k in 0..6 {
            if self.is_active(k) {
                c[k] = (y[k] - self.center[k]) / self.half_width[k];
            }
        }
        c
    }

    /// Distance of `w` from the box's affine subspace, in scaled units
    /// (fractions of the body axes' half-ranges).
    pub fn off_subspace(&self, wrench: &Wrench) -> f64 {
        let y = self.to_frame(wrench);
        (0..6)
            .filter(|&k| !self.is_active(k))
            .map(|k| y[k] * y[k])
            .sum::<f64>()
            .sqrt()
    }

    /// True if `w` lies in the box (box coordinates within `1 + tol`, and
    /// within `tol` times the widest half-width of its subspace).
    pub fn contains(&self, wrench: &Wrench, tol: f64) -> bool {
        let widest = self.half_width.iter().copied().fold(0.0, f64::max);
        self.to_command(wrench).iter().all(|c| c.abs() <= 1.0 + tol)
            && self.off_subspace(wrench) <= tol * widest
    }

    /// Volume of the box in its active dimensions, in scaled units
    /// (dimensionless; compare it with [`hull_volume`](Self::hull_volume)).
    pub fn volume(&self) -> f64 {
        self.half_width
            .iter()
            .filter(|h| **h > 0.0)
            .map(|h| 2.0 * h)
            .product()
    }

    /// Volume of the admissible set measured in the box's active subspace,
    /// in the same scaled units as [`volume`](Self::volume).
    pub fn hull_volume(&self, problem: &AllocationProblem) -> f64 {
        let n = problem.rotor_count();
        let active: Vec<usize> = (0..6).filter(|&k| self.is_active(k)).collect();
        let r = self.rotation();
        let f = problem.effectiveness();
        let g = DMatrix::from_fn(active.len(), n, |a, i| {
            let axis = r.row(active[a]);
            problem.thrust_range(i)
                * (0..6)
                    .map(|k| axis[k] * f[(k, i)] / self.scale[k])
                    .sum::<f64>()
        });
        zonotope_volume(&g)
    }
}
