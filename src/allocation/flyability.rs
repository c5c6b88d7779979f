//! Can an airframe hover with margin and control every axis? The verdict of
//! `wrenchpilot check`.

use nalgebra::{DMatrix, DVector, Vector3};
use serde::Serialize;

use super::problem::{RANK_TOLERANCE, rank};
use super::{Allocation, AllocationError, AllocationProblem, Allocator, QpExpert};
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
    /// Body-frame direction of the hover thrust: body z for a level hover, or
    /// the force direction of the zero-torque thrusts closest to equal sharing,
    /// whichever leaves the rotors more headroom.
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
        let force_rows = DMatrix::from_fn(3, n, |r, c| f[(Axis::Fx.index() + r, c)]);
        let mut expert = QpExpert::bounded(problem.clone())?;
        // Of the candidate hover attitudes, keep the one with the most headroom
        // (level first when they tie).
        // (direction, allocation, relative residual, headroom, score)
        let mut best: Option<(Vector3<f64>, Allocation, f64, f64, f64)> = None;
        for direction in hover_directions(&torque_rows, &force_rows) {
            let alloc =
                expert.allocate(&Wrench::from_parts(direction * weight, Vector3::zeros()))?;
            let residual = alloc.unallocated.0.norm() / weight;
            let margin = (0..n)
                .map(|i| {
                    let u = alloc.thrusts[i];
                    (u - problem.thrust_min()[i]).min(problem.thrust_max()[i] - u)
                        / problem.thrust_range(i)
                })
                .fold(f64::INFINITY, f64::min);
            let score = if residual <= HOVER_RESIDUAL_TOLERANCE {
                margin
            } else {
                -residual
            };
            if best.as_ref().is_none_or(|b| score > b.4 + 1e-9) {
                best = Some((direction, alloc, residual, margin, score));
            }
        }
        let (direction, alloc, hover_residual, hover_margin, _) =
            best.expect("at least one candidate direction");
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

/// Candidate hover directions (body frame): body z when a level hover is
/// possible, and the force direction of the zero-torque thrusts closest to
/// equal sharing (the natural hover of an asymmetric or tilted design).
fn hover_directions(torque_rows: &DMatrix<f64>, force_rows: &DMatrix<f64>) -> Vec<Vector3<f64>> {
    let n = torque_rows.ncols();
    // Orthonormal basis of the null space of the torque rows.
    let full = DMatrix::from_fn(
        n,
        n.max(3),
        |i, j| if j < 3 { torque_rows[(j, i)] } else { 0.0 },
    );
    let svd = full.svd(true, false);
    let u = svd.u.expect("requested U");
    let max = svd.singular_values.max();
    let rank = svd
        .singular_values
        .iter()
        .filter(|s| **s > RANK_TOLERANCE * max)
        .count();
    // Columns of U beyond the rank span the null space of the torque rows;
    // complete U when the thin SVD returned fewer than n columns.
    let mut basis = DMatrix::<f64>::zeros(n, n);
    basis.columns_mut(0, u.ncols()).copy_from(&u);
    let q = basis.qr().q();
    let null: Vec<DVector<f64>> = (rank..n).map(|k| q.column(k).into_owned()).collect();
    let z = Vector3::z();
    if null.is_empty() {
        return vec![z];
    }
    let reach = DMatrix::from_fn(3, null.len(), |r, c| (force_rows.row(r) * &null[c])[0]);
    let mut out = Vec::new();
    // Level: body z lies in the reachable force span.
    let svd = reach.clone().svd(true, false);
    let ur = svd.u.expect("requested U");
    let rmax = svd.singular_values.max();
    let mut projected = Vector3::zeros();
    for k in 0..svd.singular_values.len() {
        if rmax > 0.0 && svd.singular_values[k] > RANK_TOLERANCE * rmax {
            let uk = Vector3::new(ur[(0, k)], ur[(1, k)], ur[(2, k)]);
            projected += uk * uk.dot(&z);
        }
    }
    if (projected - z).norm() < 1e-9 {
        out.push(z);
    }
    // Equal sharing projected on zero torque.
    let ones = DVector::repeat(n, 1.0);
    let shared = null.iter().fold(DVector::zeros(n), |acc: DVector<f64>, v| {
        acc + v * v.dot(&ones)
    });
    let force = Vector3::new(
        (force_rows.row(0) * &shared)[0],
        (force_rows.row(1) * &shared)[0],
        (force_rows.row(2) * &shared)[0],
    );
    if force.norm() > 1e-12 {
        let d = if force.z < 0.0 {
            -force.normalize()
        } else {
            force.normalize()
        };
        out.push(d);
    }
    if out.is_empty() {
        out.push(if projected.norm() > 1e-12 {
            projected.normalize()
        } else {
            z
        });
    }
    out
}
