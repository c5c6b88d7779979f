//! The admissible wrench set: the zonotope `{F u : u_min ≤ u ≤ u_max}`.
//!
//! Its vertices are images of thrust-box corners. Corner `s ∈ {−,+}ⁿ` maps to
//! a vertex exactly when some direction `d` has `sign(F_iᵀ d) = s_i` for every
//! rotor (the corner then uniquely maximises `dᵀF u`); each corner is tested
//! with one small feasibility LP on clarabel.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::{DMatrix, Vector6};

use super::{AllocationError, AllocationProblem};
use crate::wrench::Wrench;

/// Most rotors whose 2ⁿ corners are enumerated.
pub const MAX_HULL_ROTORS: usize = 16;

/// Vertices of the admissible wrench set.
#[derive(Clone, Debug)]
pub struct WrenchSet {
    /// Hull vertices, body wrench (N, N·m).
    pub vertices: Vec<Wrench>,
    /// The thrust-box corner of each vertex (bit i set: rotor i at u_max).
    pub corners: Vec<u32>,
    /// Images of all 2ⁿ corners, vertices or not.
    pub corner_images: Vec<Wrench>,
}

impl WrenchSet {
    /// Enumerates the corners and keeps those that are vertices.
    pub fn of(problem: &AllocationProblem) -> Result<Self, AllocationError> {
        let n = problem.rotor_count();
        if n > MAX_HULL_ROTORS {
            return Err(AllocationError::InvalidProblem(format!(
                "hull enumeration takes at most {MAX_HULL_ROTORS} rotors, this airframe has {n}"
            )));
        }
        let a = problem.scaled();
        let mut vertices = Vec::new();
        let mut corners = Vec::new();
        let mut corner_images = Vec::with_capacity(1 << n);
        let mut u = vec![0.0; n];
        for corner in 0..(1u32 << n) {
            for (i, ui) in u.iter_mut().enumerate() {
                *ui = if corner >> i & 1 == 1 {
                    problem.thrust_max()[i]
                } else {
                    problem.thrust_min()[i]
                };
            }
            let image = problem.achieved(&u);
            corner_images.push(image);
            if is_vertex(a, corner)? {
                vertices.push(image);
                corners.push(corner);
            }
        }
        Ok(WrenchSet {
            vertices,
            corners,
            corner_images,
        })
    }
}

/// Feasibility LP: is there `d` with `s_i (A_iᵀ d) ≥ 1` for every column i?
/// (Row and column scaling of F by positive factors does not change the
/// answer, so the well-scaled A is used.)
fn is_vertex(a: &nalgebra::Matrix6xX<f64>, corner: u32) -> Result<bool, AllocationError> {
    let n = a.ncols();
    // Constraint rows: −s_i A_iᵀ d + slack = −1, slack ≥ 0.
    let m = DMatrix::from_fn(n, 6, |i, k| {
        let s = if corner >> i & 1 == 1 { 1.0 } else { -1.0 };
        -s * a[(k, i)]
    });
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for k in 0..6 {
        for i in 0..n {
            if m[(i, k)] != 0.0 {
                rowval.push(i);
                nzval.push(m[(i, k)]);
            }
        }
        colptr.push(rowval.len());
    }
    let a_csc = CscMatrix::new(n, 6, colptr, rowval, nzval);
    let p = CscMatrix::zeros((6, 6));
    let settings = DefaultSettings {
        verbose: false,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(
        &p,
        &[0.0; 6],
        &a_csc,
        &vec![-1.0; n],
        &[SupportedConeT::NonnegativeConeT(n)],
        settings,
    )
    .map_err(|e| AllocationError::SolverFailed {
        stage: "vertex test",
        status: e.to_string(),
    })?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(true),
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => Ok(false),
        other => Err(AllocationError::SolverFailed {
            stage: "vertex test",
            status: format!("{other:?}"),
        }),
    }
}

/// Volume of the zonotope `{Σ g_i t_i : t ∈ [0,1]ⁿ}` with generators the
/// columns of `g` (r×n, r ≤ n): the sum of `|det|` over all r-column subsets.
pub fn zonotope_volume(g: &DMatrix<f64>) -> f64 {
    let (r, n) = g.shape();
    if r == 0 {
        return 1.0;
    }
    if r > n {
        return 0.0;
    }
    let mut idx: Vec<usize> = (0..r).collect();
    let mut total = 0.0;
    loop {
        let sub = DMatrix::from_fn(r, r, |i, j| g[(i, idx[j])]);
        total += sub.determinant().abs();
        // Next r-combination of 0..n in lexicographic order.
        let mut k = r;
        loop {
            if k == 0 {
                return total;
            }
            k -= 1;
            if idx[k] < n - r + k {
                idx[k] += 1;
                for j in k + 1..r {
                    idx[j] = idx[j - 1] + 1;
                }
                break;
            }
        }
    }
}

/// Mean of a set of wrenches.
pub(crate) fn mean(points: &[Wrench]) -> Vector6<f64> {
    points.iter().fold(Vector6::zeros(), |acc, w| acc + w.0) / points.len().max(1) as f64
}
