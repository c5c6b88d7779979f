//! The learners' model of how a learning flight's errors answer its
//! correction, refined by the flights themselves.
//!
//! The periodic and the start correction both step along a linear model
//! `Δe = J Δx` built from the closed loop identified about hover
//! ([`ClosedLoopResponse`](super::ClosedLoopResponse)). On a large figure
//! the loop is not that one: at some headings the hover model points the
//! step the wrong way (hex_x's periodic error bounced between 2 and 14 mm
//! at 90° whatever the step size, its start error stalled at 7 mm).
//! After each flight, Broyden's secant update (C. G. Broyden, "A class of
//! methods for solving nonlinear simultaneous equations", Math. Comp. 19,
//! 1965) makes the model answer the change just flown exactly and leaves
//! it as it was in every direction orthogonal to that change. On a linear
//! loop with full steps the iteration then reaches the solution in at most
//! twice as many flights as unknowns (D. M. Gay, SIAM J. Numer. Anal. 16,
//! 1979), whatever the starting model.

use nalgebra::{DMatrix, DVector};

/// A linear model `Δe = J Δx` updated by secants.
#[derive(Clone, Debug, PartialEq)]
pub struct SecantModel {
    /// `J`: one row per error entry, one column per correction entry.
    jacobian: DMatrix<f64>,
}

impl SecantModel {
    /// Starts from `jacobian`.
    pub fn new(jacobian: DMatrix<f64>) -> Self {
        SecantModel { jacobian }
    }

    /// The model now.
    pub fn jacobian(&self) -> &DMatrix<f64> {
        &self.jacobian
    }

    /// Broyden's update after the correction changed by `dx` and the
    /// errors by `de`: `J ← J + (de − J dx) dxᵀ / |dx|²`. Whether it was
    /// applied (not for a zero or non-finite change, or sizes that do not
    /// match the model's).
    pub fn update(&mut self, dx: &DVector<f64>, de: &DVector<f64>) -> bool {
        let n2 = dx.norm_squared();
        let usable = n2.is_finite()
            && n2 > 0.0
            && de.iter().all(|v| v.is_finite())
            && dx.len() == self.jacobian.ncols()
            && de.len() == self.jacobian.nrows();
        if !usable {
            return false;
        }
        let residual = de - &self.jacobian * dx;
        self.jacobian += residual * dx.transpose() / n2;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation2;
    use rand::{Rng, SeedableRng};

    fn random(n: usize, m: usize, seed: u64) -> DMatrix<f64> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        DMatrix::from_fn(n, m, |_, _| rng.random_range(-1.0..1.0))
    }

    #[test]
    fn the_update_answers_the_change_flown_and_nothing_else() {
        let mut model = SecantModel::new(random(5, 4, 1));
        let before = model.jacobian().clone();
        let dx = DVector::from_column_slice(&[0.3, -0.1, 0.2, 0.5]);
        let de = DVector::from_column_slice(&[1.0, 2.0, -0.5, 0.0, 0.25]);
        assert!(model.update(&dx, &de));
        // The secant condition, to rounding.
        assert!((model.jacobian() * &dx - &de).amax() < 1e-12);
        // Orthogonal to dx the model is unchanged.
        let v = DVector::from_column_slice(&[0.1, 0.3, 0.0, 0.0]);
        let v = &v - &dx * (dx.dot(&v) / dx.norm_squared());
        assert!((model.jacobian() * &v - &before * &v).amax() < 1e-12);
        // A zero, non-finite or mis-sized change leaves it alone.
        let j = model.jacobian().clone();
        assert!(!model.update(&DVector::zeros(4), &de));
        assert!(!model.update(&dx, &DVector::from_element(5, f64::NAN)));
        assert!(!model.update(&DVector::from_element(3, 1.0), &de));
        assert_eq!(model.jacobian(), &j);
    }

    /// The errors of a linear "loop" `e = A x + b`; the model starts from
    /// `A` with every pair of columns turned by 120°, so the Newton step
    /// on the starting model alone diverges (each pair's iteration matrix
    /// `I − R⁻¹` has spectral radius √3). With the secant update the same
    /// full steps reach the solution within 2n flights (Gay's bound).
    #[test]
    fn on_a_linear_loop_the_updated_model_converges_where_the_first_one_diverges() {
        let n = 6;
        let a = random(n, n, 7) + DMatrix::identity(n, n) * 2.0;
        let b = DVector::from_iterator(n, random(n, 1, 8).iter().copied());
        let turn = Rotation2::new(120f64.to_radians());
        let mut r = DMatrix::zeros(n, n);
        for p in 0..n / 2 {
            r.view_mut((2 * p, 2 * p), (2, 2)).copy_from(turn.matrix());
        }
        let start = &a * &r;
        let error = |x: &DVector<f64>| &a * x + &b;
        let solve = |model: &SecantModel, e: &DVector<f64>| {
            model.jacobian().clone().lu().solve(e).expect("regular")
        };
        let fly = |update: bool| {
            let mut model = SecantModel::new(start.clone());
            let mut x = DVector::zeros(n);
            let mut e = error(&x);
            for _ in 0..2 * n {
                let dx = -solve(&model, &e);
                x += &dx;
                let next = error(&x);
                if update {
                    model.update(&dx, &(&next - &e));
                }
                e = next;
            }
            e.norm()
        };
        let first = error(&DVector::zeros(n)).norm();
        let fixed = fly(false);
        let secant = fly(true);
        assert!(fixed > first, "the fixed model diverges: {first} → {fixed}");
        assert!(secant < 1e-9 * first, "secant: {first} → {secant}");
    }
}
