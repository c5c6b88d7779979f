//! The allocation problem of one airframe: effectiveness, thrust bounds and
//! the scaled form every solver works in.

use nalgebra::{DMatrix, DVector, Matrix6xX, Vector6};

use super::AllocationError;
use crate::airframe::{Airframe, Effectiveness};
use crate::wrench::{Axis, Wrench};

/// Singular values below this fraction of the largest count as zero when a
/// rank is taken.
pub const RANK_TOLERANCE: f64 = 1e-9;

/// Relative residual below which an allocation meets its wrench exactly
/// ([`AllocationProblem::meets`]).
pub const EXACT_TOLERANCE: f64 = 1e-6;

/// How many times the slack weights of Fz, τx, τy exceed the others' once a
/// rotor has failed ([`AllocationProblem::without_rotor`]).
pub const FAILED_ROTOR_PRIORITY: f64 = 100.0;

/// Effectiveness matrix, thrust bounds, and the metric in which a wrench that
/// cannot be met is missed.
///
/// Solvers work in scaled units: thrusts `x_i = (u_i − u_min,i)/Δu_i ∈ [0, 1]`
/// and wrench axis `k` divided by its half-range `s_k = ½ Σ_i |F_ki| Δu_i`
/// (N or N·m) times `√q_k`. The slack is therefore measured relative to the
/// authority of each axis; `slack_weights` `q_k` (default 1) trade axes.
#[derive(Clone, Debug)]
pub struct AllocationProblem {
    effectiveness: Effectiveness,
    thrust_min: DVector<f64>,
    thrust_max: DVector<f64>,
    slack_weights: Vector6<f64>,
    /// `√q_k / s_k` per axis (1/N or 1/(N·m)).
    row_scale: Vector6<f64>,
    /// Largest thrust range, N: the unit of the effort term.
    effort_scale: f64,
    /// `A = S F D`, the scaled effectiveness.
    scaled: Matrix6xX<f64>,
    /// `F u_min`, the wrench of all rotors at their lower bound.
    min_wrench: Vector6<f64>,
}

impl AllocationProblem {
    /// Builds the problem from F (6×n) and the thrust bounds (N).
    pub fn new(
        effectiveness: Effectiveness,
        thrust_min: DVector<f64>,
        thrust_max: DVector<f64>,
    ) -> Result<Self, AllocationError> {
        Self::with_slack_weights(effectiveness, thrust_min, thrust_max, Vector6::repeat(1.0))
    }

    /// As [`new`](Self::new) with per-axis slack weights `q_k > 0`.
    pub fn with_slack_weights(
        effectiveness: Effectiveness,
        thrust_min: DVector<f64>,
        thrust_max: DVector<f64>,
        slack_weights: Vector6<f64>,
    ) -> Result<Self, AllocationError> {
        let n = effectiveness.ncols();
        for (what, v) in [("thrust_min", &thrust_min), ("thrust_max", &thrust_max)] {
            if v.len() != n {
                return Err(AllocationError::Dimension {
                    what,
                    expected: n,
                    found: v.len(),
                });
            }
        }
        if n == 0 {
            return Err(AllocationError::InvalidProblem("no rotors".into()));
        }
        if !effectiveness.iter().all(|v| v.is_finite()) {
            return Err(AllocationError::InvalidProblem(
                "effectiveness matrix is not finite".into(),
            ));
        }
        for i in 0..n {
            if !(thrust_min[i].is_finite()
                && thrust_max[i].is_finite()
                && thrust_min[i] < thrust_max[i])
            {
                return Err(AllocationError::InvalidProblem(format!(
                    "rotor {i}: thrust bounds [{}, {}] are not an interval",
                    thrust_min[i], thrust_max[i]
                )));
            }
        }
        if !slack_weights.iter().all(|q| q.is_finite() && *q > 0.0) {
            return Err(AllocationError::InvalidProblem(format!(
                "slack weights must be finite and > 0, got {:?}",
                slack_weights.as_slice()
            )));
        }
        let range = &thrust_max - &thrust_min;
        let mut row_scale = Vector6::zeros();
        for axis in Axis::ALL {
            let k = axis.index();
            let half: f64 = 0.5
                * (0..n)
                    .map(|i| effectiveness[(k, i)].abs() * range[i])
                    .sum::<f64>();
            let s = if half > 0.0 { half } else { 1.0 };
            row_scale[k] = slack_weights[k].sqrt() / s;
        }
        let effort_scale = range.max();
        let scaled = Matrix6xX::from_fn(n, |k, i| row_scale[k] * effectiveness[(k, i)] * range[i]);
        let min_wrench = &effectiveness * &thrust_min;
        Ok(AllocationProblem {
            effectiveness,
            thrust_min,
            thrust_max,
            slack_weights,
            row_scale,
            effort_scale,
            scaled,
            min_wrench,
        })
    }

    /// The same problem with rotor `i` failed (it produces nothing): its
    /// column of F is zeroed, so every method here plans without it, and a
    /// caller commands it at its lower bound. Yaw is what a vehicle missing
    /// a rotor gives up first (as PX4's allocator does when saturated): the
    /// slack weights of Fz, τx and τy are raised [`FAILED_ROTOR_PRIORITY`]
    /// times over the others.
    pub fn without_rotor(&self, i: usize) -> Result<Self, AllocationError> {
        let n = self.rotor_count();
        if i >= n {
            return Err(AllocationError::Dimension {
                what: "failed rotor index",
                expected: n,
                found: i,
            });
        }
        let mut f = self.effectiveness.clone();
        f.column_mut(i).fill(0.0);
        let mut q = self.slack_weights;
        for axis in [Axis::Fz, Axis::Tx, Axis::Ty] {
            q[axis.index()] *= FAILED_ROTOR_PRIORITY;
        }
        Self::with_slack_weights(f, self.thrust_min.clone(), self.thrust_max.clone(), q)
    }

    /// The problem of an airframe with unit slack weights.
    pub fn from_airframe(airframe: &Airframe) -> Self {
        // A validated airframe always gives a well-formed problem.
        Self::new(
            airframe.effectiveness(),
            airframe.thrust_min(),
            airframe.thrust_max(),
        )
        .expect("a validated airframe has finite F and proper thrust bounds")
    }

    /// Number of rotors n.
    pub fn rotor_count(&self) -> usize {
        self.effectiveness.ncols()
    }

    /// The effectiveness matrix F (6×n).
    pub fn effectiveness(&self) -> &Effectiveness {
        &self.effectiveness
    }

    /// Lower thrust bounds, N.
    pub fn thrust_min(&self) -> &DVector<f64> {
        &self.thrust_min
    }

    /// Upper thrust bounds, N.
    pub fn thrust_max(&self) -> &DVector<f64> {
        &self.thrust_max
    }

    /// Per-axis slack weights `q_k`.
    pub fn slack_weights(&self) -> &Vector6<f64> {
        &self.slack_weights
    }

    /// Thrust range of rotor `i`, N.
    pub fn thrust_range(&self, i: usize) -> f64 {
        self.thrust_max[i] - self.thrust_min[i]
    }

    /// The wrench that thrusts `u` (N) produce: `F u`.
    pub fn achieved(&self, thrusts: &[f64]) -> Wrench {
        let mut w = Vector6::zeros();
        for (i, u) in thrusts.iter().enumerate() {
            w += self.effectiveness.column(i) * *u;
        }
        Wrench(w)
    }

    /// `‖F u − w‖₂` (N and N·m mixed): how far thrusts `u` miss `wrench`.
    /// Allocates nothing.
    pub fn residual(&self, thrusts: &[f64], wrench: &Wrench) -> f64 {
        (self.achieved(thrusts).0 - wrench.0).norm()
    }

    /// Whether `u` meets `wrench` exactly, to [`EXACT_TOLERANCE`] relative
    /// (how a QP solution tells that the wrench was admissible).
    pub fn meets(&self, thrusts: &[f64], wrench: &Wrench) -> bool {
        self.residual(thrusts, wrench) <= EXACT_TOLERANCE * (1.0 + wrench.0.norm())
    }

    /// Rank of F.
    pub fn rank(&self) -> usize {
        rank(&DMatrix::from_iterator(
            6,
            self.rotor_count(),
            self.scaled.iter().copied(),
        ))
    }

    /// The scaled effectiveness `A = S F D` (6×n, dimensionless).
    pub(crate) fn scaled(&self) -> &Matrix6xX<f64> {
        &self.scaled
    }

    /// `√q_k / s_k` per axis: the diagonal of S.
    pub(crate) fn row_scale(&self) -> &Vector6<f64> {
        &self.row_scale
    }

    /// Scaled right-hand side `b = S (w − F u_min)` of a wrench request.
    pub(crate) fn scaled_target(&self, w: &Wrench) -> Vector6<f64> {
        (w.0 - self.min_wrench).component_mul(&self.row_scale)
    }

    /// Effort term in scaled thrusts: `½‖u/σ‖² = ½ xᵀE x + eᵀx + const`, with
    /// `E` diagonal. Returns the diagonal of `E` and `e`.
    pub(crate) fn effort_terms(&self) -> (DVector<f64>, DVector<f64>) {
        let n = self.rotor_count();
        let s2 = self.effort_scale * self.effort_scale;
        let diag = DVector::from_fn(n, |i, _| self.thrust_range(i).powi(2) / s2);
        let lin = DVector::from_fn(n, |i, _| self.thrust_range(i) * self.thrust_min[i] / s2);
        (diag, lin)
    }

    /// Thrusts in N of scaled thrusts `x`.
    pub(crate) fn unscale_into(&self, x: &[f64], thrusts: &mut [f64]) {
        for i in 0..x.len() {
            thrusts[i] = self.thrust_min[i] + self.thrust_range(i) * x[i];
        }
    }

    /// Checks a request and an output buffer before a solve.
    pub(crate) fn check_request(&self, w: &Wrench, thrusts: &[f64]) -> Result<(), AllocationError> {
        if thrusts.len() != self.rotor_count() {
            return Err(AllocationError::Dimension {
                what: "thrust output",
                expected: self.rotor_count(),
                found: thrusts.len(),
            });
        }
        for axis in Axis::ALL {
            if !w[axis].is_finite() {
                return Err(AllocationError::NonFiniteWrench {
                    axis: axis.name(),
                    value: w[axis],
                });
            }
        }
        Ok(())
    }
}

/// Numerical rank of a matrix (singular values above [`RANK_TOLERANCE`] of
/// the largest).
pub fn rank(m: &DMatrix<f64>) -> usize {
    let sv = m.clone().svd(false, false).singular_values;
    let max = sv.max();
    if max <= 0.0 {
        return 0;
    }
    sv.iter().filter(|s| **s > RANK_TOLERANCE * max).count()
}

/// Orthonormal basis (as rows, r×6) of the range of the scaled effectiveness:
/// lets equality constraints `A x = a` be stated without redundant rows.
pub(crate) fn range_basis(a: &Matrix6xX<f64>) -> DMatrix<f64> {
    let m = DMatrix::from_iterator(6, a.ncols(), a.iter().copied());
    let svd = m.svd(true, false);
    let u = svd.u.expect("requested U");
    let max = svd.singular_values.max();
    let keep: Vec<usize> = (0..svd.singular_values.len())
        .filter(|&k| max > 0.0 && svd.singular_values[k] > RANK_TOLERANCE * max)
        .collect();
    DMatrix::from_fn(keep.len(), 6, |r, c| u[(c, keep[r])])
}
