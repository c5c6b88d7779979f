//! The box of the admissible set (paper §III-B-1, DESIGN.md §5): the
//! axis-aligned bounding box of the hull vertices in a frame P made
//! canonical so that box coordinate `k` means the same wrench direction on
//! every airframe, and nearly the same on nearby airframes.
//!
//! A normalized command `c ∈ [−1, 1]⁶` maps to
//! `w = mean + S A⁻¹ (center + half_width ⊙ c)`, with `S = diag(scale)`
//! the half-range of the set along each body axis (N or N·m): the frame is
//! built in these scaled (dimensionless) units, so forces and torques are
//! compared by their share of the authority, not by the choice of metre
//! and newton.
//!
//! The canonical frame ([`canonical_axes`]):
//! 1. the scaled covariance of the vertices splits the wrench space into
//!    the set's span U (eigenvalues above [`NULL_VARIANCE_TOLERANCE`] of the
//!    largest: four dimensions for a planar or a four-rotor airframe, six
//!    for a tilted hexarotor) and its null space;
//! 2. U takes as many body axes as it has dimensions, in the order of
//!    [`CHART_PREFERENCE`] (τx, τy, τz, Fz, Fx, Fy), each only if its
//!    projection onto U is independent of the projections already taken
//!    (smallest singular value above [`CHART_TOLERANCE`]); the null space
//!    takes the others. A fixed order, not a best fit: in scaled units a
//!    tilted quadrotor's lateral force spans as much as its collective, and
//!    a best-fit choice flips between near neighbours;
//! 3. inside each space, the axes are the orthonormal basis closest to the
//!    projections of its assigned body axes (the polar factor: Löwdin's
//!    symmetric orthogonalization, independent of order);
//! 4. row `k` of R_PS is the axis assigned to body axis `k`, oriented so
//!    that its component along that body axis is positive;
//! 5. the frame map is `A = R_PS` with its rows in U whitened symmetrically
//!    (`C_U^(−1/2)`, see [`WrenchBox::from_vertices`]), so the box is tight
//!    where the set is thin; the box is the bounding box of the vertices in
//!    A's coordinates.
//!
//! Version 2 of this construction (see [`BOX_VERSION`]) took the principal
//! axes themselves inside U (each eigenvalue its own space): canonical for
//! one airframe, but on a tilted airframe the principal axes mix body axes
//! and turn abruptly when two variances cross, so two sampled neighbours
//! (axes 5° apart) could read action `k` as nearly orthogonal wrenches,
//! which defeats transferring a policy between them. The frame of step 3
//! is a continuous function of the geometry (while the assignment holds),
//! and on the symmetric airframes, whose principal axes are body axes, it
//! is the same frame as version 2's.

use nalgebra::{DMatrix, Matrix6, Vector6};
use serde::{Deserialize, Serialize};

use super::wrench_set::{WrenchSet, mean, zonotope_volume};
use super::{AllocationError, AllocationProblem};
use crate::wrench::Wrench;

/// A box axis whose half-width is below this fraction of the widest carries
/// no command (a quadrotor's set is 4-dimensional).
pub const DEGENERATE_AXIS_TOLERANCE: f64 = 1e-9;

/// Eigenvalues of the scaled covariance below this fraction of the largest
/// are the null space of the set (a four-rotor set spans four dimensions).
pub const NULL_VARIANCE_TOLERANCE: f64 = 1e-12;

/// The body axes in the order the set's span takes them (module docs, step
/// 2): the three torques, the collective, then the lateral forces, so that a
/// four-rotor airframe, tilted or not, commands what a quadrotor commands.
pub const CHART_PREFERENCE: [usize; 6] = [3, 4, 5, 2, 0, 1];

/// A body axis joins the span's axes only if, with those already chosen,
/// its projection onto the span keeps the smallest singular value of the
/// projections above this (1 for orthogonal unit projections); below it
/// the chart would be ill-conditioned and the next axis is tried.
pub const CHART_TOLERANCE: f64 = 0.3;

/// Version of the box's construction, recorded in allocation metadata
/// (`box_version`): 1 ordered the principal axes by variance with the
/// largest component positive (not canonical, refused); 2 matched each
/// principal axis to a body axis (canonical, but not continuous across
/// airframes); 3 is the body-aligned frame of the set's span described in
/// this module. A file of version 2 or 3 holds its own box and flies as it
/// was trained; only policies meant to transfer between airframes (the
/// policy library) need the same version on both.
pub const BOX_VERSION: u32 = 3;

/// The PCA box. Serialised as-is into model bundles.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WrenchBox {
    /// Mean of the hull vertices, body wrench (N, N·m).
    pub mean: [f64; 6],
    /// Half-range of the set along each body axis (N for Fx Fy Fz, N·m for
    /// τx τy τz; 1 where the set has no extent): the unit of the scaled
    /// wrench space in which the axes are orthonormal.
    pub scale: [f64; 6],
    /// The frame map A as rows (scaled wrench frame S → box frame P): row
    /// `k` belongs to body axis `k` (Fx, Fy, Fz, τx, τy, τz) and is
    /// positive along it. Orthonormal in box version 2; in version 3 the
    /// rows in the set's span are whitened (module docs), so `A⁻¹`, not
    /// `Aᵀ`, maps back.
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

/// The canonical axes of a symmetric covariance (module docs): row `k` is
/// matched to body axis `k` and positive along it.
pub fn canonical_axes(cov: &Matrix6<f64>) -> Matrix6<f64> {
    let eig = cov.symmetric_eigen();
    let largest = eig.eigenvalues.amax().max(f64::MIN_POSITIVE);
    // The span (eigenvalues above the tolerance), then the null space.
    let (span, null): (Vec<usize>, Vec<usize>) =
        (0..6).partition(|&k| eig.eigenvalues[k] > NULL_VARIANCE_TOLERANCE * largest);
    let spaces: Vec<Vec<usize>> = [span, null].into_iter().filter(|s| !s.is_empty()).collect();
    // The body axes the span takes: greedily in CHART_PREFERENCE order, each
    // kept if its projection onto the span is independent enough of those
    // already kept; the null space takes the others.
    let span_dim = spaces[0].len().min(6);
    let coords_of = |b: usize| -> Vec<f64> {
        spaces[0]
            .iter()
            .map(|&k| eig.eigenvectors[(b, k)])
            .collect()
    };
    let least_singular = |chosen: &[usize]| -> f64 {
        let c = DMatrix::from_fn(span_dim, chosen.len(), |i, j| coords_of(chosen[j])[i]);
        c.singular_values().min()
    };
    let mut chosen: Vec<usize> = Vec::with_capacity(span_dim);
    for tolerance in [CHART_TOLERANCE, 0.0] {
        for &b in &CHART_PREFERENCE {
            if chosen.len() == span_dim || chosen.contains(&b) {
                continue;
            }
            let mut with = chosen.clone();
            with.push(b);
            if least_singular(&with) > tolerance {
                chosen = with;
            }
        }
    }
    chosen.sort_unstable();
    let others: Vec<usize> = (0..6).filter(|b| !chosen.contains(b)).collect();
    let members = [chosen, others];
    let mut axes = Matrix6::zeros();
    for (s, space) in spaces.iter().enumerate() {
        let bodies = &members[s];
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

/// The frame map of version 3: the canonical axes `r` (orthonormal rows),
/// with the rows in the set's span replaced by their symmetric (ZCA)
/// whitening `C_U^(−1/2) R_U`, `C_U` the covariance in those axes. The
/// whitening is the one closest to the axes themselves and a smooth function
/// of the covariance, so the frame stays continuous across airframes; it
/// makes the set's spread equal in every direction of its span, so that the
/// box is tight where the set is thin (a tilted hexarotor's lateral force
/// and the torque it couples to), where a body-aligned box would ask
/// thrusts a hundred times the range at its corners. The null-space rows
/// stay orthonormal. On a set whose covariance is diagonal in the axes
/// (the symmetric airframes) it only rescales each axis, which leaves the
/// command → wrench map of the box unchanged.
fn whitened_frame(r: &Matrix6<f64>, cov: &Matrix6<f64>) -> Matrix6<f64> {
    let c = r * cov * r.transpose();
    let largest = c.diagonal().amax().max(f64::MIN_POSITIVE);
    let span: Vec<usize> = (0..6)
        .filter(|&k| c[(k, k)] > NULL_VARIANCE_TOLERANCE * largest)
        .collect();
    let n = span.len();
    if n == 0 {
        return *r;
    }
    let cu = DMatrix::from_fn(n, n, |i, j| c[(span[i], span[j])]);
    let eig = cu.symmetric_eigen();
    let inv_sqrt = DMatrix::from_diagonal(
        &eig.eigenvalues
            .map(|l| 1.0 / l.max(f64::MIN_POSITIVE).sqrt()),
    );
    let w = &eig.eigenvectors * inv_sqrt * eig.eigenvectors.transpose();
    let mut a = *r;
    for (i, &k) in span.iter().enumerate() {
        let mut row = nalgebra::RowVector6::zeros();
        for (j, &l) in span.iter().enumerate() {
            row += r.row(l) * w[(i, j)];
        }
        a.set_row(k, &row);
    }
    a
}

impl WrenchBox {
    /// The box of an admissible set.
    pub fn of(problem: &AllocationProblem) -> Result<Self, AllocationError> {
        Ok(Self::from_vertices(&WrenchSet::of(problem)?.vertices))
    }

    /// The canonical frame of the given hull vertices in scaled units, then
    /// their bounding box in that frame.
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
        let r = whitened_frame(&canonical_axes(&cov), &cov);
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

    /// The frame map A (scaled wrench → box frame) as a matrix: orthonormal
    /// for box version 2, whitened on the span for version 3.
    pub fn frame(&self) -> Matrix6<f64> {
        Matrix6::from_fn(|i, j| self.axes[i][j])
    }

    /// A⁻¹ (box frame → scaled wrench); the pseudo-inverse if a file's A
    /// is singular.
    pub fn frame_inverse(&self) -> Matrix6<f64> {
        let a = self.frame();
        a.try_inverse()
            .unwrap_or_else(|| a.pseudo_inverse(1e-12).unwrap_or_else(|_| a.transpose()))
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
        self.frame()
            * (wrench.0 - Vector6::from(self.mean)).component_div(&Vector6::from(self.scale))
    }

    /// Normalized command → body wrench. Components on degenerate axes are
    /// ignored.
    pub fn to_wrench(&self, command: &[f64; 6]) -> Wrench {
        self.to_wrench_with(&self.frame_inverse(), command)
    }

    /// [`to_wrench`](Self::to_wrench) with `A⁻¹` ([`frame_inverse`](Self::frame_inverse))
    /// computed once by the caller: for a control loop that maps a command
    /// every tick.
    pub fn to_wrench_with(&self, frame_inverse: &Matrix6<f64>, command: &[f64; 6]) -> Wrench {
        let mut y = Vector6::zeros();
        for k in 0..6 {
            y[k] = self.center[k] + self.half_width[k] * command[k];
        }
        let z = frame_inverse * y;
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

    /// The body collectives `F_z` (N) for which `wrench`, its other
    /// components kept, stays inside the box (every active `|c_k| ≤ 1`):
    /// `(lo, hi)`, empty (`lo > hi`) when no collective does. The command
    /// is affine in `F_z`, so each axis bounds it on one interval.
    pub fn collective_range(&self, wrench: &Wrench) -> (f64, f64) {
        let c0 = self.to_command(wrench);
        let mut up = *wrench;
        up.0[2] += 1.0;
        let c1 = self.to_command(&up);
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for k in 0..6 {
            let g = c1[k] - c0[k];
            if !self.is_active(k) || g.abs() < 1e-12 {
                if c0[k].abs() > 1.0 + 1e-12 {
                    return (f64::INFINITY, f64::NEG_INFINITY);
                }
                continue;
            }
            let (a, b) = ((-1.0 - c0[k]) / g, (1.0 - c0[k]) / g);
            lo = lo.max(a.min(b));
            hi = hi.min(a.max(b));
        }
        (wrench.0[2] + lo, wrench.0[2] + hi)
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
        let r = self.frame();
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
