//! The PCA box of the admissible set (paper §III-B-1, DESIGN.md §5): the
//! axis-aligned bounding box of the hull vertices in the frame P of their
//! principal components. A normalized command `c ∈ [−1, 1]⁶` maps to
//! `w = mean + R_PSᵀ (center + half_width ⊙ c)`.

use nalgebra::{DMatrix, Matrix6, Vector6};
use serde::{Deserialize, Serialize};

use super::wrench_set::{WrenchSet, mean, zonotope_volume};
use super::{AllocationError, AllocationProblem};
use crate::wrench::Wrench;

/// A box axis whose half-width is below this fraction of the widest carries
/// no command (a quadrotor's set is 4-dimensional).
pub const DEGENERATE_AXIS_TOLERANCE: f64 = 1e-9;

/// The PCA box. Serialised as-is into model bundles.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WrenchBox {
    /// Mean of the hull vertices, body wrench (N, N·m).
    pub mean: [f64; 6],
    /// Principal axes as rows (R_PS: wrench frame S → PCA frame P), by
    /// decreasing variance.
    pub axes: [[f64; 6]; 6],
    /// Box centre in P.
    pub center: [f64; 6],
    /// Box half-widths in P; exactly 0 on degenerate axes.
    pub half_width: [f64; 6],
}

impl WrenchBox {
    /// The box of an admissible set.
    pub fn of(problem: &AllocationProblem) -> Result<Self, AllocationError> {
        Ok(Self::from_vertices(&WrenchSet::of(problem)?.vertices))
    }

    /// PCA of the given hull vertices, then their bounding box in that frame.
    pub fn from_vertices(vertices: &[Wrench]) -> Self {
        let m = mean(vertices);
        let cov = vertices.iter().fold(Matrix6::zeros(), |acc, w| {
            let d = w.0 - m;
            acc + d * d.transpose()
        }) / vertices.len().max(1) as f64;
        let eig = cov.symmetric_eigen();
        let mut order: Vec<usize> = (0..6).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let mut axes = [[0.0; 6]; 6];
        for (row, &k) in order.iter().enumerate() {
            let mut v: Vector6<f64> = eig.eigenvectors.column(k).into_owned();
            // Deterministic sign: the largest component positive.
            let imax = v.iamax();
            if v[imax] < 0.0 {
                v = -v;
            }
            axes[row] = v.into();
        }
        let r = Matrix6::from_fn(|i, j| axes[i][j]);
        let mut lo = Vector6::repeat(f64::INFINITY);
        let mut hi = Vector6::repeat(f64::NEG_INFINITY);
        for w in vertices {
            let y = r * (w.0 - m);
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
        WrenchBox {
            mean: m.into(),
            axes,
            center: center.into(),
            half_width: half.into(),
        }
    }

    /// R_PS as a matrix.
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

    /// Normalized command → body wrench. Components on degenerate axes are
    /// ignored.
    pub fn to_wrench(&self, command: &[f64; 6]) -> Wrench {
        let mut y = Vector6::zeros();
        for k in 0..6 {
            y[k] = self.center[k] + self.half_width[k] * command[k];
        }
        Wrench(Vector6::from(self.mean) + self.rotation().transpose() * y)
    }

    /// Body wrench → box coordinates of it: `c_k ∈ [−1, 1]` inside the box,
    /// 0 on degenerate axes (the part of `w` off the set's subspace is lost).
    pub fn to_command(&self, wrench: &Wrench) -> [f64; 6] {
        let y = self.rotation() * (wrench.0 - Vector6::from(self.mean));
        let mut c = [0.0; 6];
        for k in 0..6 {
            if self.is_active(k) {
                c[k] = (y[k] - self.center[k]) / self.half_width[k];
            }
        }
        c
    }

    /// Distance of `w` from the box's affine subspace, in the wrench units.
    pub fn off_subspace(&self, wrench: &Wrench) -> f64 {
        let y = self.rotation() * (wrench.0 - Vector6::from(self.mean));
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

    /// Volume of the box in its active dimensions (units: product of N and
    /// N·m over the active axes).
    pub fn volume(&self) -> f64 {
        self.half_width
            .iter()
            .filter(|h| **h > 0.0)
            .map(|h| 2.0 * h)
            .product()
    }

    /// Volume of the admissible set measured in the box's active subspace
    /// (same units as [`volume`](Self::volume)).
    pub fn hull_volume(&self, problem: &AllocationProblem) -> f64 {
        let n = problem.rotor_count();
        let active: Vec<usize> = (0..6).filter(|&k| self.is_active(k)).collect();
        let r = self.rotation();
        let f = problem.effectiveness();
        let g = DMatrix::from_fn(active.len(), n, |a, i| {
            let axis = r.row(active[a]);
            problem.thrust_range(i) * (0..6).map(|k| axis[k] * f[(k, i)]).sum::<f64>()
        });
        zonotope_volume(&g)
    }
}
