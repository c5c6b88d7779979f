//! The paper's similarity measures between two airframes (§III-C):
//! `m_c` on their parameters and `m_wd` on their admissible acceleration
//! sets, both physical; `m_r` (flying a library policy on the new
//! airframe) is in [`super::reward_measure`].

use nalgebra::{DMatrix, DVector, Matrix3, UnitQuaternion, Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::Airframe;
use wrenchpilot::allocation::AllocationProblem;
use wrenchpilot::allocation::box_qp::BoxQp;

/// Why a measure could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimilarityError {
    /// `m_c` compares airframes with the same rotor count only.
    #[error("m_c compares airframes of the same rotor count: `{a}` has {na}, `{b}` has {nb}")]
    RotorCount {
        /// First airframe.
        a: String,
        /// Its rotors.
        na: usize,
        /// Second airframe.
        b: String,
        /// Its rotors.
        nb: usize,
    },
    /// The admissible set could not be sampled.
    #[error("`{airframe}`: {message}")]
    Sampling {
        /// The airframe.
        airframe: String,
        /// What went wrong.
        message: String,
    },
}

/// The rotation of a rotor whose thrust axis is `axis` (unit, body FLU):
/// the shortest rotation taking body z onto the axis (about `z × axis`;
/// the identity for an axis along z, a half turn about body x for one
/// along −z). The airframe stores axes only; this makes `R_i` a function
/// of the axis, the same for every airframe.
pub fn rotor_rotation(axis: &Vector3<f64>) -> Matrix3<f64> {
    let z = Vector3::z();
    match UnitQuaternion::rotation_between(&z, axis) {
        Some(q) => q.to_rotation_matrix().into_inner(),
        None => UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
            .to_rotation_matrix()
            .into_inner(),
    }
}

/// The augmented parameter vector `c_aug = [c, vec(J)]` of the paper: per
/// rotor (in the airframe's order) its position (m) and the lower triangle
/// of its rotation (row by row: r11; r21 r22; r31 r32 r33), then the
/// inertia matrix column by column (kg·m²).
pub fn augmented_parameters(airframe: &Airframe) -> DVector<f64> {
    let mut v = Vec::with_capacity(airframe.rotor_count() * 9 + 9);
    for r in &airframe.rotors {
        v.extend(r.position.iter());
        let m = rotor_rotation(&r.axis);
        for i in 0..3 {
            for j in 0..=i {
                v.push(m[(i, j)]);
            }
        }
    }
    v.extend(airframe.inertia.iter());
    DVector::from_vec(v)
}

/// `m_c`: the Euclidean distance of the augmented parameter vectors.
pub fn m_c(a: &Airframe, b: &Airframe) -> Result<f64, SimilarityError> {
    if a.rotor_count() != b.rotor_count() {
        return Err(SimilarityError::RotorCount {
            a: a.name.clone(),
            na: a.rotor_count(),
            b: b.name.clone(),
            nb: b.rotor_count(),
        });
    }
    Ok((augmented_parameters(a) - augmented_parameters(b)).norm())
}

/// Samples for `m_wd` per airframe (the paper leaves n open).
pub const WD_SAMPLES: usize = 256;

/// Largest rejection-sampling draws per accepted sample before giving up.
const MAX_DRAWS_PER_SAMPLE: usize = 10_000;

/// The map from thrusts (N) to accelerations `[F/m ; J⁻¹ τ]` (m/s² and
/// rad/s², body axes; the gyroscopic term, zero at rest, left out).
pub fn acceleration_map(airframe: &Airframe) -> DMatrix<f64> {
    let problem = AllocationProblem::from_airframe(airframe);
    let f = problem.effectiveness();
    let j_inv = airframe
        .inertia
        .try_inverse()
        .unwrap_or_else(|| Matrix3::from_diagonal_element(f64::NAN));
    let mut a = DMatrix::zeros(6, f.ncols());
    for c in 0..f.ncols() {
        let col = f.column(c);
        let lin = Vector3::new(col[0], col[1], col[2]) / airframe.mass;
        let ang = j_inv * Vector3::new(col[3], col[4], col[5]);
        for k in 0..3 {
            a[(k, c)] = lin[k];
            a[(k + 3, c)] = ang[k];
        }
    }
    a
}

/// `n` points uniform inside the admissible acceleration set of
/// `airframe` (the image of its thrust box under [`acceleration_map`]),
/// uniform in the set's own dimension: the set spans the column space of
/// the map (rank 4 for a planar airframe), so points are drawn uniformly in
/// the bounding box of its coordinates in an orthonormal basis of that
/// space and kept when some thrusts within the bounds reach them (a box
/// QP: residual zero). Images of uniform thrusts would pile up in the
/// middle of the set whenever there are more rotors than dimensions.
pub fn admissible_accelerations(
    airframe: &Airframe,
    n: usize,
    seed: u64,
) -> Result<Vec<Vector6<f64>>, SimilarityError> {
    let err = |message: String| SimilarityError::Sampling {
        airframe: airframe.name.clone(),
        message,
    };
    let a = acceleration_map(airframe);
    let rotors = a.ncols();
    let lower: Vec<f64> = airframe.rotors.iter().map(|r| r.thrust_min).collect();
    let upper: Vec<f64> = airframe.rotors.iter().map(|r| r.thrust_max).collect();
    // Orthonormal basis of the column space.
    let svd = a.clone().svd(true, false);
    let u = svd.u.as_ref().ok_or_else(|| err("SVD failed".into()))?;
    let smax = svd.singular_values.max();
    let rank = svd
        .singular_values
        .iter()
        .filter(|&&s| s > 1e-9 * smax)
        .count();
    if rank == 0 {
        return Err(err("the acceleration map is zero".into()));
    }
    let mut q = DMatrix::zeros(6, rank);
    let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
    order.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));
    for (k, &i) in order.iter().take(rank).enumerate() {
        q.set_column(k, &u.column(i));
    }
    let b = q.transpose() * &a; // rank × rotors
    // Bounding box of the set's coordinates: the support function per axis.
    let (mut lo, mut hi) = (vec![0.0; rank], vec![0.0; rank]);
    for k in 0..rank {
        for i in 0..rotors {
            let c = b[(k, i)];
            lo[k] += (c * lower[i]).min(c * upper[i]);
            hi[k] += (c * lower[i]).max(c * upper[i]);
        }
    }
    // Membership: min ½‖B u − y‖² over the box (regularized so the
    // Hessian is definite when rotors outnumber dimensions).
    let mut h = b.transpose() * &b;
    let reg = 1e-12 * h.trace().max(f64::MIN_POSITIVE);
    for i in 0..rotors {
        h[(i, i)] += reg;
    }
    let h_row: Vec<f64> = (0..rotors * rotors)
        .map(|k| h[(k / rotors, k % rotors)])
        .collect();
    let mut qp = BoxQp::new(&h_row, &lower, &upper).map_err(|e| err(e.to_string()))?;
    let scale = lo.iter().chain(&hi).fold(0.0f64, |m, x| m.max(x.abs()));
    let tol = 1e-7 * scale;
    let mut rng = StdRng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(n);
    let (mut g, mut x) = (vec![0.0; rotors], vec![0.0; rotors]);
    let mut draws = 0usize;
    while out.len() < n {
        draws += 1;
        if draws > MAX_DRAWS_PER_SAMPLE * n.max(1) {
            return Err(err(format!(
                "only {} of {n} samples accepted in {} draws",
                out.len(),
                draws - 1
            )));
        }
        let y = DVector::from_fn(rank, |k, _| rng.random_range(lo[k]..=hi[k]));
        let bty = b.transpose() * &y;
        for i in 0..rotors {
            g[i] = -bty[i];
        }
        qp.solve(&g, &mut x).map_err(|e| err(e.to_string()))?;
        let reached = &b * DVector::from_column_slice(&x);
        if (reached - &y).norm() <= tol {
            let p = &q * y;
            out.push(Vector6::from_iterator(p.iter().copied()));
        }
    }
    Ok(out)
}

/// The optimal assignment of rows to columns of the square `cost` matrix
/// (row-major n×n): `assignment[row] = column`, minimizing the total cost.
/// Exact (Hungarian method with potentials, O(n³)).
pub fn optimal_assignment(cost: &[f64], n: usize) -> Vec<usize> {
    assert_eq!(cost.len(), n * n, "cost must be n×n");
    // 1-based potentials u (rows), v (columns); p[j] = row matched to
    // column j (0 = none); way[j] = previous column on the augmenting path.
    let inf = f64::INFINITY;
    let (mut u, mut v) = (vec![0.0; n + 1], vec![0.0; n + 1]);
    let (mut p, mut way) = (vec![0usize; n + 1], vec![0usize; n + 1]);
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0usize;
        let mut minv = vec![inf; n + 1];
        let mut used = vec![false; n + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = inf;
            let mut j1 = 0usize;
            for j in 1..=n {
                if !used[j] {
                    let cur = cost[(i0 - 1) * n + (j - 1)] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut assignment = vec![0usize; n];
    for j in 1..=n {
        if p[j] > 0 {
            assignment[p[j] - 1] = j - 1;
        }
    }
    assignment
}

/// The paper's Wasserstein measure between two equal-size samples:
/// `(1/n Σ_j ‖X_j − Y_π(j)‖₂)^(1/2)` minimized over permutations π (as the
/// paper writes it: the root of the mean distance, the assignment exact).
pub fn wasserstein(x: &[Vector6<f64>], y: &[Vector6<f64>]) -> f64 {
    assert_eq!(x.len(), y.len(), "samples of equal size");
    let n = x.len();
    if n == 0 {
        return 0.0;
    }
    let cost: Vec<f64> = (0..n * n).map(|k| (x[k / n] - y[k % n]).norm()).collect();
    let pi = optimal_assignment(&cost, n);
    let total: f64 = pi.iter().enumerate().map(|(i, &j)| cost[i * n + j]).sum();
    (total / n as f64).sqrt()
}

/// `m_wd` between two airframes: [`wasserstein`] of [`WD_SAMPLES`] points
/// from each admissible acceleration set, both drawn with `seed`.
pub fn m_wd(a: &Airframe, b: &Airframe, seed: u64) -> Result<f64, SimilarityError> {
    let x = admissible_accelerations(a, WD_SAMPLES, seed)?;
    let y = admissible_accelerations(b, WD_SAMPLES, seed)?;
    Ok(wasserstein(&x, &y))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(cost: &[f64], n: usize) -> f64 {
        fn go(cost: &[f64], n: usize, row: usize, used: &mut Vec<bool>, acc: f64, best: &mut f64) {
            if row == n {
                *best = best.min(acc);
                return;
            }
            for j in 0..n {
                if !used[j] {
                    used[j] = true;
                    go(cost, n, row + 1, used, acc + cost[row * n + j], best);
                    used[j] = false;
                }
            }
        }
        let mut best = f64::INFINITY;
        go(cost, n, 0, &mut vec![false; n], 0.0, &mut best);
        best
    }

    #[test]
    fn the_assignment_is_optimal_against_brute_force() {
        let mut rng = StdRng::seed_from_u64(7);
        for trial in 0..200 {
            let n = 1 + trial % 7;
            let cost: Vec<f64> = (0..n * n)
                .map(|_| {
                    // Ties and integers as well as reals.
                    if trial % 3 == 0 {
                        rng.random_range(0..4) as f64
                    } else {
                        rng.random_range(-5.0..5.0)
                    }
                })
                .collect();
            let pi = optimal_assignment(&cost, n);
            let mut seen = vec![false; n];
            for &j in &pi {
                assert!(!seen[j], "not a permutation: {pi:?}");
                seen[j] = true;
            }
            let total: f64 = pi.iter().enumerate().map(|(i, &j)| cost[i * n + j]).sum();
            let best = brute_force(&cost, n);
            assert!((total - best).abs() < 1e-9, "n {n}: {total} vs {best}");
        }
    }

    #[test]
    fn wasserstein_of_a_shifted_sample_is_the_root_of_the_shift() {
        // Y = X + d (shuffled): no coupling moves the mean by less than
        // |d|, and pairing each point with its own copy costs exactly |d|
        // per pair, so the measure is √|d|.
        let mut rng = StdRng::seed_from_u64(3);
        let x: Vec<Vector6<f64>> = (0..40)
            .map(|_| Vector6::from_fn(|_, _| rng.random_range(-10.0..10.0)))
            .collect();
        let d = Vector6::new(0.01, -0.02, 0.0, 0.005, 0.0, 0.01);
        let mut y: Vec<Vector6<f64>> = x.iter().map(|p| p + d).collect();
        y.reverse();
        let w = wasserstein(&x, &y);
        assert!(
            (w - d.norm().sqrt()).abs() < 1e-12,
            "{w} vs {}",
            d.norm().sqrt()
        );
        assert_eq!(wasserstein(&x, &x), 0.0);
    }
}
