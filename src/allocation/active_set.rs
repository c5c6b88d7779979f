//! The fast path of the bounded QP expert: one exact box-QP solve per wrench.
//!
//! The lexicographic problem (least slack, then least effort) is the limit
//! `M → ∞` of `min M·½‖A x − b‖² + ½‖u/σ‖²` over the box, in the scaled
//! units of [`AllocationProblem`] where every row of `A` has absolute sum
//! `2√q_k`. For a fixed active set the penalised minimiser differs from the
//! limit by O(1/(M σ²)) with σ the smallest singular value of `A`, which is
//! small for nearly degenerate designs (a hex tilted by 10° has σ ≈ 1e-2).
//! So the penalised solve only finds the active set; the free thrusts are then
//! *polished* to the exact lexicographic solution for that active set
//! (least-squares, then least effort, in closed form) and kept when they stay
//! in the box. Tested against clarabel's two-stage solution and an
//! independent projected-gradient solver in `tests/qp_expert.rs`.
//! The Hessian is fixed per airframe; only the linear term changes, and the
//! active set of the previous solve seeds the next one.

use nalgebra::{DMatrix, Matrix6, Vector6};

use super::box_qp::{BoxQp, BoxQpError, MAX_VARS};
use super::{AllocationError, AllocationProblem, Allocator, Method};
use crate::wrench::Wrench;

/// Weight of the slack relative to the effort in scaled units.
pub const PENALTY: f64 = 1e8;

/// Bounded QP expert on the exact active-set solver.
#[derive(Clone, Debug)]
pub struct ActiveSetExpert {
    problem: AllocationProblem,
    qp: BoxQp,
    /// `M Aᵀ` (n×6), row-major.
    pen_at: [[f64; 6]; MAX_VARS],
    effort_lin: [f64; MAX_VARS],
    /// Diagonal of the effort Hessian E.
    effort_diag: [f64; MAX_VARS],
    /// Columns of the scaled effectiveness A.
    columns: [Vector6<f64>; MAX_VARS],
    g: [f64; MAX_VARS],
    x: [f64; MAX_VARS],
}

impl ActiveSetExpert {
    /// Sets up the solver for a problem of at most [`MAX_VARS`] rotors.
    pub fn new(problem: AllocationProblem) -> Result<Self, AllocationError> {
        let n = problem.rotor_count();
        if n > MAX_VARS {
            return Err(AllocationError::InvalidProblem(format!(
                "the active-set expert takes at most {MAX_VARS} rotors, this airframe has {n}"
            )));
        }
        let a = DMatrix::from_iterator(6, n, problem.scaled().iter().copied());
        let (e_diag, e_lin) = problem.effort_terms();
        let h = (a.transpose() * &a) * PENALTY + DMatrix::from_diagonal(&e_diag);
        let h_rows: Vec<f64> = (0..n * n).map(|k| h[(k / n, k % n)]).collect();
        let qp = BoxQp::new(&h_rows, &vec![0.0; n], &vec![1.0; n])
            .map_err(|e| AllocationError::InvalidProblem(e.to_string()))?;
        let mut pen_at = [[0.0; 6]; MAX_VARS];
        let mut effort_lin = [0.0; MAX_VARS];
        let mut effort_diag = [0.0; MAX_VARS];
        let mut columns = [Vector6::zeros(); MAX_VARS];
        for i in 0..n {
            for k in 0..6 {
                pen_at[i][k] = PENALTY * a[(k, i)];
            }
            effort_lin[i] = e_lin[i];
            effort_diag[i] = e_diag[i];
            columns[i] = a.fixed_view::<6, 1>(0, i).into_owned();
        }
        Ok(ActiveSetExpert {
            problem,
            qp,
            pen_at,
            effort_lin,
            effort_diag,
            columns,
            g: [0.0; MAX_VARS],
            x: [0.0; MAX_VARS],
        })
    }

    /// Solves and returns the number of active-set changes it took.
    pub fn solve_counting(
        &mut self,
        wrench: &Wrench,
        thrusts: &mut [f64],
    ) -> Result<usize, AllocationError> {
        self.problem.check_request(wrench, thrusts)?;
        let n = self.problem.rotor_count();
        let b = self.problem.scaled_target(wrench);
        for i in 0..n {
            let row = &self.pen_at[i];
            self.g[i] = self.effort_lin[i] - (0..6).map(|k| row[k] * b[k]).sum::<f64>();
        }
        let changes = self
            .qp
            .solve(&self.g[..n], &mut self.x[..n])
            .map_err(|e| match e {
                BoxQpError::NoConvergence(_) => AllocationError::SolverFailed {
                    stage: "active set",
                    status: e.to_string(),
                },
                other => AllocationError::InvalidProblem(other.to_string()),
            })?;
        self.polish(&b);
        self.problem.unscale_into(&self.x[..n], thrusts);
        Ok(changes)
    }

    /// Replaces the free variables by the exact lexicographic solution for
    /// the active set found: with bound variables fixed, the least-`E`-norm
    /// least-squares solution of `A_F x_F = b − A_B x_B` (shifted by the
    /// linear effort term), `x_F = E⁻¹A_Fᵀ G⁺ r − E⁻¹e`, `G = A_F E⁻¹ A_Fᵀ`.
    /// Kept only if it stays in the box. Stack-only (6×6 eigen solve).
    fn polish(&mut self, b: &Vector6<f64>) {
        let n = self.problem.rotor_count();
        let mut g = Matrix6::zeros();
        let mut r = *b;
        let mut any_free = false;
        for i in 0..n {
            let a = &self.columns[i];
            if self.x[i] == 0.0 || self.x[i] == 1.0 {
                r -= a * self.x[i];
            } else {
                any_free = true;
                g += a * a.transpose() / self.effort_diag[i];
                r += a * (self.effort_lin[i] / self.effort_diag[i]);
            }
        }
        if !any_free {
            return;
        }
        let eig = g.symmetric_eigen();
        let top = eig.eigenvalues.amax();
        let mut y = Vector6::zeros();
        for k in 0..6 {
            let lambda = eig.eigenvalues[k];
            if lambda > 1e-12 * top {
                let v = eig.eigenvectors.column(k);
                y += v * (v.dot(&r) / lambda);
            }
        }
        let mut polished = self.x;
        for i in 0..n {
            if self.x[i] != 0.0 && self.x[i] != 1.0 {
                let xi = (self.columns[i].dot(&y) - self.effort_lin[i]) / self.effort_diag[i];
                if !(-1e-12..=1.0 + 1e-12).contains(&xi) {
                    return;
                }
                polished[i] = xi.clamp(0.0, 1.0);
            }
        }
        self.x = polished;
    }
}

impl Allocator for ActiveSetExpert {
    fn method(&self) -> Method {
        Method::QpActiveSet
    }

    fn problem(&self) -> &AllocationProblem {
        &self.problem
    }

    fn allocate_into(
        &mut self,
        wrench: &Wrench,
        thrusts: &mut [f64],
    ) -> Result<(), AllocationError> {
        self.solve_counting(wrench, thrusts).map(|_| ())
    }
}
