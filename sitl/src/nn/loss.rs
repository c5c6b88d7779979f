//! Losses with their gradients with respect to the predictions.

use super::Scalar;

/// Mean squared error over all elements of a batch,
/// `L = (1/N) Σ (p − t)²` with `N = pred.len()`; writes `∂L/∂p = 2(p − t)/N`
/// into `grad` and returns `L` (accumulated in `f64`).
///
/// # Panics
/// If the lengths differ.
pub fn mse<T: Scalar>(pred: &[T], target: &[T], grad: &mut [T]) -> f64 {
    mse_scaled(pred, target, grad, pred.len())
}

/// Like [`mse`] but divides by `n` instead of `pred.len()`: the part of the
/// mean over `n` elements contributed by this slice (for chunked batches).
///
/// # Panics
/// If the lengths differ or `n == 0`.
pub fn mse_scaled<T: Scalar>(pred: &[T], target: &[T], grad: &mut [T], n: usize) -> f64 {
    assert_eq!(pred.len(), target.len(), "mse: pred and target lengths");
    assert_eq!(pred.len(), grad.len(), "mse: pred and grad lengths");
    assert!(n > 0, "mse: zero elements");
    let k = T::from_f64(2.0 / n as f64);
    let mut sum = 0.0;
    for i in 0..pred.len() {
        let e = pred[i] - target[i];
        sum += e.to_f64() * e.to_f64();
        grad[i] = k * e;
    }
    sum / n as f64
}
