//! The QP expert (DESIGN.md §6), solved with clarabel: the reference
//! allocation and the runtime fallback.
//!
//! `min ‖u‖² + ‖s‖²_Q  s.t.  u_min ≤ u ≤ u_max,  F u − w = s`, solved
//! lexicographically: first the least slack (the closest achievable wrench
//! `a* = F u₁`, unique), then the least thrust effort that achieves exactly
//! `a*`. A feasible wrench is therefore met exactly, and an infeasible one as
//! closely as the bounds allow, whatever the scale of the axes. The unbounded
//! variant drops the bounds; its first stage is then the projection of `w` on
//! the range of F and the result the minimum-norm pseudo-inverse solution.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::{DMatrix, DVector};

use super::problem::range_basis;
use super::{AllocationError, AllocationProblem, Allocator, Method};
use crate::wrench::Wrench;

/// Lexicographic QP allocator on clarabel; keeps both solver workspaces and
/// only updates the right-hand sides between solves.
pub struct QpExpert {
    problem: AllocationProblem,
    bounded: bool,
    /// Least-slack stage (bounded variant only).
    slack_stage: Option<DefaultSolver<f64>>,
    /// Least-effort stage: equality on the range coordinates of the wrench.
    effort_stage: DefaultSolver<f64>,
    /// Orthonormal rows spanning the range of the scaled F (r×6).
    basis: DMatrix<f64>,
    q_buf: Vec<f64>,
    b_buf: Vec<f64>,
    x_buf: Vec<f64>,
}

fn settings() -> DefaultSettings<f64> {
    DefaultSettings {
        verbose: false,
        presolve_enable: false,
        input_sparse_dropzeros: false,
        tol_gap_abs: 1e-11,
        tol_gap_rel: 1e-11,
        tol_feas: 1e-11,
        max_iter: 400,
        ..DefaultSettings::default()
    }
}

/// Upper triangle of a dense symmetric matrix, every entry stored (so the
/// sparsity pattern never changes between updates).
fn upper_triangle(m: &DMatrix<f64>) -> CscMatrix<f64> {
    let n = m.ncols();
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for j in 0..n {
        for i in 0..=j {
            rowval.push(i);
            nzval.push(m[(i, j)]);
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(n, n, colptr, rowval, nzval)
}

/// Dense matrix as CSC with every entry stored.
fn dense_csc(m: &DMatrix<f64>) -> CscMatrix<f64> {
    let (rows, cols) = m.shape();
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for j in 0..cols {
        for i in 0..rows {
            rowval.push(i);
            nzval.push(m[(i, j)]);
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

/// `[I; −I]` rows and `[1; 0]` right-hand side: `0 ≤ x ≤ 1`.
fn unit_box(n: usize) -> (DMatrix<f64>, Vec<f64>) {
    let mut a = DMatrix::zeros(2 * n, n);
    let mut b = vec![0.0; 2 * n];
    for i in 0..n {
        a[(i, i)] = 1.0;
        b[i] = 1.0;
        a[(n + i, i)] = -1.0;
    }
    (a, b)
}

fn check_status(stage: &'static str, status: SolverStatus) -> Result<(), AllocationError> {
    match status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(()),
        other => Err(AllocationError::SolverFailed {
            stage,
            status: format!("{other:?}"),
        }),
    }
}

impl QpExpert {
    /// The bounded (constrained) expert.
    pub fn bounded(problem: AllocationProblem) -> Result<Self, AllocationError> {
        Self::build(problem, true)
    }

    /// The unbounded expert (no thrust limits).
    pub fn unbounded(problem: AllocationProblem) -> Result<Self, AllocationError> {
        Self::build(problem, false)
    }

    fn build(problem: AllocationProblem, bounded: bool) -> Result<Self, AllocationError> {
        let n = problem.rotor_count();
        let a = DMatrix::from_iterator(6, n, problem.scaled().iter().copied());
        let basis = range_basis(problem.scaled());
        let r = basis.nrows();
        let new_solver = |stage,
                          p: &DMatrix<f64>,
                          q: &[f64],
                          ac: &DMatrix<f64>,
                          bc: &[f64],
                          cones: &[SupportedConeT<f64>]| {
            DefaultSolver::new(&upper_triangle(p), q, &dense_csc(ac), bc, cones, settings())
                .map_err(|e| AllocationError::SolverFailed {
                    stage,
                    status: e.to_string(),
                })
        };
        let (box_a, box_b) = unit_box(n);
        let slack_stage = if bounded {
            let p = a.transpose() * &a;
            Some(new_solver(
                "least slack",
                &p,
                &vec![0.0; n],
                &box_a,
                &box_b,
                &[SupportedConeT::NonnegativeConeT(2 * n)],
            )?)
        } else {
            None
        };
        let (e_diag, e_lin) = problem.effort_terms();
        let p2 = DMatrix::from_diagonal(&e_diag);
        let ar = &basis * &a;
        let (ac, bc, cones) = if bounded {
            let mut ac = DMatrix::zeros(r + 2 * n, n);
            ac.rows_mut(0, r).copy_from(&ar);
            ac.rows_mut(r, 2 * n).copy_from(&box_a);
            let mut bc = vec![0.0; r];
            bc.extend_from_slice(&box_b);
            (
                ac,
                bc,
                vec![
                    SupportedConeT::ZeroConeT(r),
                    SupportedConeT::NonnegativeConeT(2 * n),
                ],
            )
        } else {
            (ar, vec![0.0; r], vec![SupportedConeT::ZeroConeT(r)])
        };
        let effort_stage = new_solver("least effort", &p2, e_lin.as_slice(), &ac, &bc, &cones)?;
        Ok(QpExpert {
            problem,
            bounded,
            slack_stage,
            effort_stage,
            basis,
            q_buf: vec![0.0; n],
            b_buf: bc,
            x_buf: vec![0.0; n],
        })
    }

    /// Scaled thrusts `x ∈ [0,1]ⁿ` (bounded) of the lexicographic solution.
    fn solve_scaled(&mut self, w: &Wrench) -> Result<(), AllocationError> {
        let n = self.problem.rotor_count();
        let b = self.problem.scaled_target(w);
        let a = self.problem.scaled();
        // Range coordinates of the wrench to achieve exactly.
        let target = match self.slack_stage.as_mut() {
            Some(solver) => {
                for i in 0..n {
                    self.q_buf[i] = -a.column(i).dot(&b);
                }
                solver
                    .update_q(&self.q_buf)
                    .map_err(|e| AllocationError::SolverFailed {
                        stage: "least slack",
                        status: e.to_string(),
                    })?;
                solver.solve();
                check_status("least slack", solver.solution.status)?;
                // Clamp the interior-point iterate onto the box so the achieved
                // wrench is exactly reachable in the second stage.
                let x1 =
                    DVector::from_iterator(n, solver.solution.x.iter().map(|v| v.clamp(0.0, 1.0)));
                &self.basis * (a * x1)
            }
            None => &self.basis * b,
        };
        let r = self.basis.nrows();
        self.b_buf[..r].copy_from_slice(target.as_slice());
        self.effort_stage
            .update_b(&self.b_buf)
            .map_err(|e| AllocationError::SolverFailed {
                stage: "least effort",
                status: e.to_string(),
            })?;
        self.effort_stage.solve();
        check_status("least effort", self.effort_stage.solution.status)?;
        let x = &self.effort_stage.solution.x;
        for i in 0..n {
            self.x_buf[i] = if self.bounded {
                x[i].clamp(0.0, 1.0)
            } else {
                x[i]
            };
        }
        Ok(())
    }
}

impl Allocator for QpExpert {
    fn method(&self) -> Method {
        if self.bounded {
            Method::Qp
        } else {
            Method::QpUnbounded
        }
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
        self.solve_scaled(wrench)?;
        self.problem.unscale_into(&self.x_buf, thrusts);
        Ok(())
    }
}
