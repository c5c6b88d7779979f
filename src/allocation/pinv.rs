//! Linear allocators: the Moore–Penrose pseudo-inverse with clipping (for
//! comparison, PX4's simplest method) and the closed form of the unbounded
//! QP expert (the labels of unconstrained allocation nets).

use nalgebra::{DMatrix, DVector};

use super::problem::{RANK_TOLERANCE, range_basis};
use super::{AllocationError, AllocationProblem, Allocator, Method};
use crate::wrench::Wrench;

/// `u = clip(F⁺ w)`.
#[derive(Clone, Debug)]
pub struct PinvAllocator {
    problem: AllocationProblem,
    /// F⁺ (n×6).
    pinv: DMatrix<f64>,
}

impl PinvAllocator {
    /// Precomputes F⁺.
    pub fn new(problem: AllocationProblem) -> Self {
        let f = DMatrix::from_iterator(
            6,
            problem.rotor_count(),
            problem.effectiveness().iter().copied(),
        );
        let max = f.clone().svd(false, false).singular_values.max();
        let pinv = f
            .pseudo_inverse(RANK_TOLERANCE * max)
            .expect("SVD of a finite matrix");
        PinvAllocator { problem, pinv }
    }
}

impl Allocator for PinvAllocator {
    fn method(&self) -> Method {
        Method::Pinv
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
        for (i, t) in thrusts.iter_mut().enumerate() {
            let u: f64 = (0..6).map(|k| self.pinv[(i, k)] * wrench.0[k]).sum();
            *t = u.clamp(self.problem.thrust_min()[i], self.problem.thrust_max()[i]);
        }
        Ok(())
    }
}

/// The unbounded QP expert in closed form: an affine map `u = K w + k₀`
/// (least slack in the problem's metric, then least `‖u‖`).
#[derive(Clone, Debug)]
pub struct MinNormAllocator {
    problem: AllocationProblem,
    gain: DMatrix<f64>,
    offset: DVector<f64>,
}

impl MinNormAllocator {
    /// Precomputes the affine map.
    pub fn new(problem: AllocationProblem) -> Self {
        let n = problem.rotor_count();
        let a = DMatrix::from_iterator(6, n, problem.scaled().iter().copied());
        let basis = range_basis(problem.scaled());
        let ar = &basis * &a;
        // min ½xᵀE x + eᵀx  s.t.  A_r x = c,  with c = basis·b(w):
        // x = E⁻¹A_rᵀ G⁻¹ c + E⁻¹(A_rᵀ G⁻¹ A_r E⁻¹ e − e),  G = A_r E⁻¹ A_rᵀ.
        let (e_diag, e_lin) = problem.effort_terms();
        let e_inv = DMatrix::from_diagonal(&e_diag.map(|v| 1.0 / v));
        let g = &ar * &e_inv * ar.transpose();
        let g_inv = g
            .try_inverse()
            .expect("A_r has full row rank by construction");
        let x_c = &e_inv * ar.transpose() * &g_inv; // n×r
        let x0 = &e_inv * (ar.transpose() * &g_inv * &ar * &e_inv * &e_lin - &e_lin);
        // b(w) = S (w − F u_min): compose with the row scaling and unscale to N.
        let s = DMatrix::from_diagonal(&DVector::from_iterator(
            6,
            problem.row_scale().iter().copied(),
        ));
        let b0 = problem.scaled_target(&Wrench::zeros());
        let range = DVector::from_fn(n, |i, _| problem.thrust_range(i));
        let d = DMatrix::from_diagonal(&range);
        let gain = &d * &x_c * &basis * &s;
        let offset = problem.thrust_min()
            + &d * (&x_c * (&basis * DVector::from_iterator(6, b0.iter().copied())) + x0);
        MinNormAllocator {
            problem,
            gain,
            offset,
        }
    }
}

impl Allocator for MinNormAllocator {
    fn method(&self) -> Method {
        Method::QpUnbounded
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
        for (i, t) in thrusts.iter_mut().enumerate() {
            *t = self.offset[i] + (0..6).map(|k| self.gain[(i, k)] * wrench.0[k]).sum::<f64>();
        }
        Ok(())
    }
}
