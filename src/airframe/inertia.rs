//! Inertia models.

use nalgebra::{Matrix3, Vector3};

/// Point-mass inertia model (DESIGN.md §4): each rotor a point of
/// `rotor_mass` kg at its position, the rest of the mass at the centre (which
/// adds nothing). Returns kg·m² about the centre, body frame:
/// `J = Σ m_i (|t_i|² I − t_i t_iᵀ)`.
pub fn point_mass_inertia<'a>(
    points: impl IntoIterator<Item = (f64, &'a Vector3<f64>)>,
) -> Matrix3<f64> {
    points.into_iter().fold(Matrix3::zeros(), |acc, (m, t)| {
        acc + m * (Matrix3::identity() * t.norm_squared() - t * t.transpose())
    })
}

/// True when the symmetric matrix is positive definite (Cholesky succeeds
/// and every pivot is clearly positive relative to the trace).
pub fn is_positive_definite(m: &Matrix3<f64>) -> bool {
    let scale = m.trace().abs().max(f64::MIN_POSITIVE);
    match m.cholesky() {
        Some(c) => c.l().diagonal().iter().all(|d| d * d > 1e-12 * scale),
        None => false,
    }
}
