//! Can an airframe hover with margin and control every axis? The verdict of
//! `wrenchpilot check`.

use nalgebra::{DMatrix, Vector3};
use serde::Serialize;

use super::problem::rank;
use super::{AllocationError, AllocationProblem, Allocator, QpExpert};
use crate::airframe::{Airframe, GRAVITY};
use crate::wrench::{Axis, Wrench};

/// Least headroom, as a fraction of its thrust range, that every rotor must
/// keep on both sides of its hover thrust.
pub const HOVER_MARGIN: f64 = 0.1;

/// Largest relative miss of the hover wrench that still counts as met.
pub const HOVER_RESIDUAL_TOLERANCE: f64 = 1e-6;

/// Hover and authority analysis of an airframe.
#[derive(Clone, Debug, Serialize)]
pub struct Flyability {
    /// Rank of F.
    pub rank: usize,
    /// Rank of the torque rows of F (3 = authority about every axis).
    pub torque_rank: usize,
    /// Body-frame direction of the hover thrust: body z when a level hover is
    /// possible, else the zero-torque force direction closest to it.
    pub hover_direction: [f64; 3],
    /// Tilt of the hover attitude from level, rad.
    pub hover_tilt: f64,
    /// Per-rotor hover thrust (QP expert on the hover wrench), N.
    pub hover_thrust: Vec<f64>,
    /// Relative miss of the hover wrench, `‖F u − w_h‖ / (m g)`.
    pub hover_residual: f64,
    /// Least headroom of any rotor at hover, fraction of its range.
    pub hover_margin: f64,
    /// Largest body-z force over weight: `Σ max(a_iz u_max, a_iz u_min) / (m g)`.
    pub thrust_to_weight: f64,
    /// Problems found; empty when the airframe is flyable.
    pub problems: Vec<String>,
}

impl Flyability {
    /// Analyses an airframe.
    pub fn of(airframe: &Airframe) -> Result<Self, AllocationError> {
        let problem = AllocationProblem::from_airframe(airframe);
        let f = problem.effectiveness();
        let n = problem.rotor_count();
        let weight = airframe.mass * GRAVITY;
        let full = DMatrix::from_iterator(6, n, f.iter().copied());
        let torque_rows = DMatrix::from_fn(3, n, |r, c| f[(Axis::Tx.index() + r, c)]);
        let torque_rank = rank(&torque_rows);
        let direction = hover_direction(&torque_rows, &DMatrix::from_fn(3, n, |r, c| f[(Axis::Fx.index() + r, c)]));
        let hover = Wrench::from_parts(direction * weight, Vector3::zeros());
        let alloc = QpExpert::bounded(problem.clone())?.allocate(&hover)?;
        let hover_residual = alloc.unallocated.0.norm() / weight;
        let hover_margin = (0..n)
            .map(|i| {
                let u = alloc.thrusts[i];
                (u - problem.thrust_min()[i]).min(problem.thrust_max()[i] - u) / problem.thrust_range(i)
            })
            .fold(f64::INFINITY, f64::min);
        let thrust_to_weight = (0..n)
            .map(|i| {
                let az = f[(Axis::Fz.index(), i)];
                (az * problem.thrust_max()[i]).max(az * problem.thrust_min()[i])
            })
            .sum::<f64>()
            / weight;
        let mut problems = Vec::new();
        if torque_rank < 3 {
            problems.push(format!("no control authority about every axis: the torque rows of F have rank {torque_rank} < 3"));
        }
        if hover_residual > HOVER_RESIDUAL_TOLERANCE {
            problems.push(format!(
                "cannot hover: the hover wrench is outside the admissible set (missed by {:.1} % of the weight)",
                100.0 * hover_residual
            ));
        } else if hover_margin < HOVER_MARGIN {
            problems.push(format!(
                "hovers without margin: a rotor keeps only {:.1} % of its thrust range at hover (need {:.0} %)",
                100.0 * hover_margin,
                100.0 * HOVER_MARGIN
            ));
        }
        Ok(Flyability {
            rank: rank(&full),
            torque_rank,
            hover_direction: direction.into(),
            hover_tilt: direction.z.clamp(-1.0, 1.0).acos(),
            hover_thrust: alloc.thrusts,
            hover_residual,
            hover_margin,
            thrust_to_weight,
            problems,
        })
    }

    /// True when no problem was found.
    pub fn is_flyable(&self) -> bool {
        self.problems.is_empty()
    }
}

/// Body z if the zero-torque thrusts can point the force there, else the
/// achievable zero-torque force direction closest to body z.
fn hover_direction(torque_rows: &DMatrix<f64>, force_rows: &DMatrix<f64>) -> Vector3<f64> {
    let n = torque_rows.ncols();
    // Null space of the torque rows: right singular vectors of zero singular value.
    let svd = torque_rows.clone().svd(false, true);
    let vt = svd.v_t.expect("requested Vᵀ");
    let max = svd.singular_values.max();
    let nonzero = svd.singular_values.iter().filter(|s| **s > super::problem::RANK_TOLERANCE * max).count();
    let mut null = Vec::new();
    for k in 0..vt.nrows() {
        if k >= nonzero {
            null.push(vt.row(k).transpose());
        }
    }
    // Also the directions missing from a thin SVD (n > 3).
    if vt.nrows() < n {
        let full = DMatrix::from_fn(n, n, |i, j| if i < vt.nrows() { vt[(i, j)] } else if i == j { 1.0 } else { 0.0 });
        let q = full.transpose().qr().q();
        for k in vt.nrows()..n {
            null.push(q.column(k).into_owned());
        }
    }
    let z = Vector3::z();
    if null.is_empty() {
        return z;
    }
    // Forces reachable with zero torque: span of force_rows · null.
    let reach = DMatrix::from_fn(3, null.len(), |r, c| (force_rows.row(r) * &null[c])[0]);
    let svd = reach.svd(true, false);
    let u = svd.u.expect("requested U");
    let max = svd.singular_values.max();
    let mut projected = Vector3::zeros();
    for k in 0..svd.singular_values.len() {
        if max > 0.0 && svd.singular_values[k] > super::problem::RANK_TOLERANCE * max {
            let uk = Vector3::new(u[(0, k)], u[(1, k)], u[(2, k)]);
            projected += uk * uk.dot(&z);
        }
    }
    if projected.norm() < 1e-12 { z } else { projected.normalize() }
}
