//! An exact primal active-set solver for small strictly convex box QPs,
//!
//! `min ½ xᵀH x + gᵀx  s.t.  l ≤ x ≤ h`, with H positive definite and at most
//! [`MAX_VARS`] variables — the shape of every thrust-allocation problem. For a
//! fixed active set the free variables are found by a Cholesky solve, so the
//! answer is exact up to rounding; the active set changes one bound at a time
//! (Nocedal & Wright, *Numerical Optimization*, §16.5). Everything lives in
//! fixed-size arrays: a solve allocates nothing.

/// Most variables a [`BoxQp`] takes.
pub const MAX_VARS: usize = 16;

/// Why a box QP could not be set up or solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoxQpError {
    /// More variables than [`MAX_VARS`], or mismatched lengths.
    #[error("box QP with {0} variables: expected 1..={MAX_VARS} and matching lengths")]
    Size(usize),
    /// H is not (numerically) positive definite on some free set.
    #[error("box QP Hessian is not positive definite")]
    NotPositiveDefinite,
    /// A bound pair is not an interval.
    #[error("box QP bound {index} is not an interval")]
    Bounds {
        /// Variable index.
        index: usize,
    },
    /// The active set did not settle within the iteration limit.
    #[error("box QP did not converge in {0} active-set changes")]
    NoConvergence(usize),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Bound {
    Free,
    Lower,
    Upper,
}

/// Solver for one fixed Hessian and box; the linear term changes per solve.
#[derive(Clone, Debug)]
pub struct BoxQp {
    n: usize,
    h: [f64; MAX_VARS * MAX_VARS],
    lower: [f64; MAX_VARS],
    upper: [f64; MAX_VARS],
    multiplier_tol: f64,
    x: [f64; MAX_VARS],
    state: [Bound; MAX_VARS],
    warm: bool,
    chol: [f64; MAX_VARS * MAX_VARS],
}

impl BoxQp {
    /// Sets up a solver for `H` (row-major n×n, symmetric positive definite)
    /// and the box `[lower, upper]`.
    pub fn new(h: &[f64], lower: &[f64], upper: &[f64]) -> Result<Self, BoxQpError> {
        let n = lower.len();
        if n == 0 || n > MAX_VARS || upper.len() != n || h.len() != n * n {
            return Err(BoxQpError::Size(n));
        }
        let mut qp = BoxQp {
            n,
            h: [0.0; MAX_VARS * MAX_VARS],
            lower: [0.0; MAX_VARS],
            upper: [0.0; MAX_VARS],
            multiplier_tol: 0.0,
            x: [0.0; MAX_VARS],
            state: [Bound::Free; MAX_VARS],
            warm: false,
            chol: [0.0; MAX_VARS * MAX_VARS],
        };
        for i in 0..n {
            let is_interval = lower[i] <= upper[i];
            if !is_interval {
                return Err(BoxQpError::Bounds { index: i });
            }
            qp.lower[i] = lower[i];
            qp.upper[i] = upper[i];
            for j in 0..n {
                qp.h[i * MAX_VARS + j] = 0.5 * (h[i * n + j] + h[j * n + i]);
            }
        }
        let hmax = qp.h.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let width = (0..n)
            .fold(0.0f64, |m, i| m.max(upper[i] - lower[i]))
            .max(1.0);
        // Gradients at bound variables are computed as H x + g; their rounding
        // noise is about ε·|H|·|x|, and multipliers below it carry no sign.
        qp.multiplier_tol = 64.0 * f64::EPSILON * hmax * width;
        // Every principal submatrix of a PD matrix is PD: checking all free is enough.
        let all = [true; MAX_VARS];
        if !qp.factor(&all) {
            return Err(BoxQpError::NotPositiveDefinite);
        }
        Ok(qp)
    }

    /// Number of variables.
    pub fn len(&self) -> usize {
        self.n
    }

    /// True if the problem has no variables (never: `new` refuses that).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Forgets the previous solution, so the next solve starts cold.
    pub fn reset_warm_start(&mut self) {
        self.warm = false;
    }

    /// Solves for linear term `g`, writes the minimiser into `x_out`, and
    /// returns the number of active-set changes. Starts from the previous
    /// solution's active set (warm start) when there was one.
    pub fn solve(&mut self, g: &[f64], x_out: &mut [f64]) -> Result<usize, BoxQpError> {
        let n = self.n;
        if g.len() != n || x_out.len() != n {
            return Err(BoxQpError::Size(g.len()));
        }
        if !self.warm {
            // Cold start: the unconstrained minimiser, clamped.
            let all = [true; MAX_VARS];
            self.state = [Bound::Free; MAX_VARS];
            self.x = [0.0; MAX_VARS];
            let mut y = [0.0; MAX_VARS];
            if !self.free_newton(g, &all, &mut y) {
                return Err(BoxQpError::NotPositiveDefinite);
            }
            for i in 0..n {
                self.x[i] = y[i];
                if y[i] <= self.lower[i] {
                    self.x[i] = self.lower[i];
                    self.state[i] = Bound::Lower;
                } else if y[i] >= self.upper[i] {
                    self.x[i] = self.upper[i];
                    self.state[i] = Bound::Upper;
                }
            }
        }
        self.warm = false;
        let max_changes = 8 * n + 32;
        for changes in 0..max_changes {
            let mut free = [false; MAX_VARS];
            for i in 0..n {
                free[i] = self.state[i] == Bound::Free;
            }
            let mut y = [0.0; MAX_VARS];
            if !self.free_newton(g, &free, &mut y) {
                return Err(BoxQpError::NotPositiveDefinite);
            }
            // Longest step towards the free-set minimiser that stays in the box.
            let mut alpha = 1.0;
            let mut block: Option<(usize, Bound)> = None;
            for i in (0..n).filter(|&i| free[i]) {
                let p = y[i] - self.x[i];
                if p < 0.0 && y[i] < self.lower[i] {
                    let a = (self.lower[i] - self.x[i]) / p;
                    if a < alpha {
                        alpha = a;
                        block = Some((i, Bound::Lower));
                    }
                } else if p > 0.0 && y[i] > self.upper[i] {
                    let a = (self.upper[i] - self.x[i]) / p;
                    if a < alpha {
                        alpha = a;
                        block = Some((i, Bound::Upper));
                    }
                }
            }
            for i in (0..n).filter(|&i| free[i]) {
                self.x[i] += alpha * (y[i] - self.x[i]);
            }
            if let Some((i, b)) = block {
                self.x[i] = if b == Bound::Lower {
                    self.lower[i]
                } else {
                    self.upper[i]
                };
                self.state[i] = b;
                continue;
            }
            for i in (0..n).filter(|&i| free[i]) {
                self.x[i] = y[i].clamp(self.lower[i], self.upper[i]);
            }
            // At the free-set minimiser: release the bound whose multiplier has
            // the wrong sign by the most.
            let mut worst: Option<(usize, f64)> = None;
            for i in 0..n {
                let violation = match self.state[i] {
                    Bound::Free => continue,
                    Bound::Lower => -self.gradient(g, i),
                    Bound::Upper => self.gradient(g, i),
                };
                if violation > self.multiplier_tol && worst.is_none_or(|(_, v)| violation > v) {
                    worst = Some((i, violation));
                }
            }
            match worst {
                Some((i, _)) => self.state[i] = Bound::Free,
                None => {
                    x_out.copy_from_slice(&self.x[..n]);
                    self.warm = true;
                    return Ok(changes);
                }
            }
        }
        Err(BoxQpError::NoConvergence(max_changes))
    }

    fn gradient(&self, g: &[f64], i: usize) -> f64 {
        let row = &self.h[i * MAX_VARS..i * MAX_VARS + self.n];
        g[i] + row
            .iter()
            .zip(&self.x[..self.n])
            .map(|(h, x)| h * x)
            .sum::<f64>()
    }

    /// Minimiser over the free variables with the bound ones held at `x`:
    /// `H_FF y_F = −(g_F + H_FB x_B)`; bound entries of `y` copy `x`.
    fn free_newton(&mut self, g: &[f64], free: &[bool; MAX_VARS], y: &mut [f64; MAX_VARS]) -> bool {
        let n = self.n;
        let mut idx = [0usize; MAX_VARS];
        let mut m = 0;
        for i in 0..n {
            if free[i] {
                idx[m] = i;
                m += 1;
            } else {
                y[i] = self.x[i];
            }
        }
        if m == 0 {
            return true;
        }
        if !self.factor(free) {
            return false;
        }
        let mut rhs = [0.0; MAX_VARS];
        for a in 0..m {
            let i = idx[a];
            let mut r = -g[i];
            for j in 0..n {
                if !free[j] {
                    r -= self.h[i * MAX_VARS + j] * self.x[j];
                }
            }
            rhs[a] = r;
        }
        // Forward then backward substitution with L (row-major in `chol`).
        for a in 0..m {
            let mut s = rhs[a];
            for b in 0..a {
                s -= self.chol[a * MAX_VARS + b] * rhs[b];
            }
            rhs[a] = s / self.chol[a * MAX_VARS + a];
        }
        for a in (0..m).rev() {
            let mut s = rhs[a];
            for b in a + 1..m {
                s -= self.chol[b * MAX_VARS + a] * rhs[b];
            }
            rhs[a] = s / self.chol[a * MAX_VARS + a];
        }
        for a in 0..m {
            y[idx[a]] = rhs[a];
        }
        true
    }

    /// Cholesky factor of H restricted to the free set, into `chol`.
    fn factor(&mut self, free: &[bool; MAX_VARS]) -> bool {
        let mut idx = [0usize; MAX_VARS];
        let mut m = 0;
        for i in 0..self.n {
            if free[i] {
                idx[m] = i;
                m += 1;
            }
        }
        for a in 0..m {
            for b in 0..=a {
                let mut s = self.h[idx[a] * MAX_VARS + idx[b]];
                for k in 0..b {
                    s -= self.chol[a * MAX_VARS + k] * self.chol[b * MAX_VARS + k];
                }
                if a == b {
                    let positive = s > 0.0; // false for NaN too
                    if !positive {
                        return false;
                    }
                    self.chol[a * MAX_VARS + a] = s.sqrt();
                } else {
                    self.chol[a * MAX_VARS + b] = s / self.chol[b * MAX_VARS + b];
                }
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force over all 3ⁿ active sets: the KKT point that is feasible and
    /// has correctly signed multipliers is the unique minimiser.
    fn brute_force(h: &[f64], g: &[f64], l: &[f64], u: &[f64]) -> Vec<f64> {
        let n = g.len();
        let mut best: Option<(f64, Vec<f64>)> = None;
        for code in 0..3usize.pow(n as u32) {
            let mut c = code;
            let mut x = vec![0.0; n];
            let mut fixed = vec![false; n];
            for i in 0..n {
                match c % 3 {
                    1 => {
                        x[i] = l[i];
                        fixed[i] = true;
                    }
                    2 => {
                        x[i] = u[i];
                        fixed[i] = true;
                    }
                    _ => {}
                }
                c /= 3;
            }
            let free: Vec<usize> = (0..n).filter(|&i| !fixed[i]).collect();
            if !free.is_empty() {
                let hff = nalgebra::DMatrix::from_fn(free.len(), free.len(), |a, b| {
                    h[free[a] * n + free[b]]
                });
                let rhs = nalgebra::DVector::from_fn(free.len(), |a, _| {
                    -g[free[a]]
                        - (0..n)
                            .filter(|&j| fixed[j])
                            .map(|j| h[free[a] * n + j] * x[j])
                            .sum::<f64>()
                });
                let y = hff.lu().solve(&rhs).unwrap();
                for (a, &i) in free.iter().enumerate() {
                    x[i] = y[a];
                }
            }
            if (0..n).any(|i| x[i] < l[i] - 1e-12 || x[i] > u[i] + 1e-12) {
                continue;
            }
            let f: f64 = (0..n)
                .map(|i| {
                    0.5 * x[i] * (0..n).map(|j| h[i * n + j] * x[j]).sum::<f64>() + g[i] * x[i]
                })
                .sum();
            if best.as_ref().is_none_or(|(bf, _)| f < *bf) {
                best = Some((f, x));
            }
        }
        best.unwrap().1
    }

    #[test]
    fn matches_brute_force_on_random_problems() {
        // Seeded LCG so the test needs no dependency and never changes.
        let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64) / ((1u64 << 53) as f64) * 2.0 - 1.0
        };
        for trial in 0..200 {
            let n = 1 + trial % 6;
            let b: Vec<f64> = (0..n * n).map(|_| rnd()).collect();
            // H = BᵀB + 0.1 I is PD.
            let mut h = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    h[i * n + j] = (0..n).map(|k| b[k * n + i] * b[k * n + j]).sum::<f64>()
                        + if i == j { 0.1 } else { 0.0 };
                }
            }
            let g: Vec<f64> = (0..n).map(|_| 3.0 * rnd()).collect();
            let l: Vec<f64> = (0..n).map(|_| -0.5 + 0.3 * rnd()).collect();
            let u: Vec<f64> = l.iter().map(|v| v + 0.2 + 0.5 * (rnd() + 1.0)).collect();
            let mut qp = BoxQp::new(&h, &l, &u).unwrap();
            let mut x = vec![0.0; n];
            qp.solve(&g, &mut x).unwrap();
            let reference = brute_force(&h, &g, &l, &u);
            for i in 0..n {
                assert!(
                    (x[i] - reference[i]).abs() < 1e-9,
                    "trial {trial}: x = {x:?}, reference {reference:?}"
                );
            }
            // A warm-started second solve of the same problem gives the same answer.
            let mut x2 = vec![0.0; n];
            assert_eq!(qp.solve(&g, &mut x2).unwrap(), 0);
            assert_eq!(x, x2);
        }
    }

    #[test]
    fn refuses_indefinite_hessian_and_bad_sizes() {
        assert_eq!(
            BoxQp::new(&[1.0, 2.0, 2.0, 1.0], &[0.0, 0.0], &[1.0, 1.0]).unwrap_err(),
            BoxQpError::NotPositiveDefinite
        );
        assert_eq!(
            BoxQp::new(&[1.0], &[0.0, 0.0], &[1.0, 1.0]).unwrap_err(),
            BoxQpError::Size(2)
        );
        assert_eq!(
            BoxQp::new(&[1.0], &[1.0], &[0.0]).unwrap_err(),
            BoxQpError::Bounds { index: 0 }
        );
    }
}
