//! The floating-point element type of the networks (`f32` for training and
//! inference, `f64` for gradient checks), its GEMM dispatch to
//! `matrixmultiply` (the `f64` layers) and our `f32` tanh. The layer
//! products of each type are in [`super::layer_ops`].

use std::fmt::{Debug, Display};
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

use safetensors::Dtype;

use super::layer_ops::LayerOps;

/// An element type of [`Mlp`](super::Mlp): `f32` or `f64`.
pub trait Scalar:
    LayerOps
    + Copy
    + Send
    + Sync
    + Debug
    + Display
    + Default
    + PartialEq
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + 'static
{
    /// `0`.
    const ZERO: Self;
    /// `1`.
    const ONE: Self;
    /// The type's name (`f32`, `f64`), as written in checkpoint metadata.
    const NAME: &'static str;
    /// The safetensors dtype of the type.
    const DTYPE: Dtype;
    /// Size in bytes.
    const BYTES: usize;

    /// Conversion from `f64` (rounding to nearest for `f32`).
    fn from_f64(x: f64) -> Self;
    /// Exact widening to `f64`.
    fn to_f64(self) -> f64;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Hyperbolic tangent.
    fn tanh(self) -> Self;

    /// Appends the little-endian bytes of `values` to `out`.
    fn extend_le_bytes(values: &[Self], out: &mut Vec<u8>);
    /// Decodes little-endian bytes (`bytes.len()` a multiple of
    /// [`Scalar::BYTES`]) into `out` (cleared first).
    fn from_le_bytes_into(bytes: &[u8], out: &mut Vec<Self>);

    /// `C ← α A B + β C` with general strides (`matrixmultiply::sgemm` /
    /// `dgemm`); `A` is `m × k`, `B` is `k × n`, `C` is `m × n`.
    ///
    /// # Safety
    /// The pointers with their strides must address valid elements for the
    /// given dimensions, and `C` must not alias `A` or `B`.
    #[allow(clippy::too_many_arguments)]
    unsafe fn gemm_raw(
        m: usize,
        k: usize,
        n: usize,
        alpha: Self,
        a: *const Self,
        rsa: isize,
        csa: isize,
        b: *const Self,
        rsb: isize,
        csb: isize,
        beta: Self,
        c: *mut Self,
        rsc: isize,
        csc: isize,
    );
}

/// Numerator of the rational tanh: `x·P(x²)/Q(x²)` is the 12th convergent
/// of Lambert's continued fraction `tanh x = x/(1 + x²/(3 + x²/(5 + …)))`
/// (the [13/12] Padé approximant at 0), with integer coefficients from the
/// recurrence of the convergents, lowest power first.
const TANH_P: [f64; 7] = [
    7_905_853_580_625.0,
    1_159_525_191_825.0,
    41_247_931_725.0,
    523_783_260.0,
    2_552_550.0,
    4_095.0,
    1.0,
];
/// Denominator of the rational tanh (see [`TANH_P`]).
const TANH_Q: [f64; 7] = [
    7_905_853_580_625.0,
    3_794_809_718_700.0,
    252_070_693_875.0,
    5_237_832_600.0,
    41_351_310.0,
    120_120.0,
    91.0,
];

/// `coefficients / TANH_Q[0]` rounded to `f32`.
const fn tanh_coefficients(c: [f64; 7]) -> [f32; 7] {
    let mut out = [0.0f32; 7];
    let mut k = 0;
    while k < 7 {
        out[k] = (c[k] / TANH_Q[0]) as f32;
        k += 1;
    }
    out
}
const TANH_P32: [f32; 7] = tanh_coefficients(TANH_P);
const TANH_Q32: [f32; 7] = tanh_coefficients(TANH_Q);

/// `tanh` of an `f32` in plain arithmetic, so that loops over slices
/// vectorise (glibc's `tanhf` goes through `expm1f` and was 70 % of a PPO
/// iteration).
///
/// `x` is clamped to ±9 (where `tanh` rounds to ±1 in `f32`), then
/// `x·P(x²)/Q(x²)` ([`TANH_P`]: a Padé approximant, every coefficient
/// positive, so Horner's rule has no cancellation), clamped to ±1: 13
/// multiply-adds, one division. Error against `f64::tanh` on a dense grid
/// over ±24: at most 3.5e-7 relative without fused multiply-adds, 2.9e-7
/// with (about 3 ulp; the test asserts 4e-7). NaN stays NaN.
#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    tanh_f32_with::<{ cfg!(target_arch = "aarch64") }>(x)
}

/// [`tanh_f32`] with its multiply-adds fused (`FMA`) or not.
#[inline(always)]
pub(crate) fn tanh_f32_with<const FMA: bool>(x: f32) -> f32 {
    #[inline(always)]
    fn horner<const FMA: bool>(c: &[f32; 7], y: f32) -> f32 {
        let mut r = c[6];
        for &ck in c[..6].iter().rev() {
            r = if FMA { r.mul_add(y, ck) } else { r * y + ck };
        }
        r
    }
    let x = x.clamp(-9.0, 9.0);
    let y = x * x;
    let t = x * horner::<FMA>(&TANH_P32, y) / horner::<FMA>(&TANH_Q32, y);
    t.clamp(-1.0, 1.0)
}

macro_rules! impl_scalar {
    ($t:ty, $name:literal, $dtype:expr, $gemm:path, $tanh:path) => {
        impl Scalar for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const NAME: &'static str = $name;
            const DTYPE: Dtype = $dtype;
            const BYTES: usize = std::mem::size_of::<$t>();

            #[inline]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline]
            fn tanh(self) -> Self {
                $tanh(self)
            }

            fn extend_le_bytes(values: &[Self], out: &mut Vec<u8>) {
                out.reserve(values.len() * Self::BYTES);
                for v in values {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
            fn from_le_bytes_into(bytes: &[u8], out: &mut Vec<Self>) {
                out.clear();
                out.extend(
                    bytes
                        .chunks_exact(Self::BYTES)
                        .map(|c| <$t>::from_le_bytes(c.try_into().expect("chunk size"))),
                );
            }
            #[inline]
            unsafe fn gemm_raw(
                m: usize,
                k: usize,
                n: usize,
                alpha: Self,
                a: *const Self,
                rsa: isize,
                csa: isize,
                b: *const Self,
                rsb: isize,
                csb: isize,
                beta: Self,
                c: *mut Self,
                rsc: isize,
                csc: isize,
            ) {
                // SAFETY: forwarded contract of `gemm_raw`.
                unsafe { $gemm(m, k, n, alpha, a, rsa, csa, b, rsb, csb, beta, c, rsc, csc) }
            }
        }
    };
}

impl_scalar!(f32, "f32", Dtype::F32, matrixmultiply::sgemm, tanh_f32);
impl_scalar!(f64, "f64", Dtype::F64, matrixmultiply::dgemm, f64::tanh);

/// A strided matrix operand: `rows × cols`, element `(i, j)` at
/// `data[i·rs + j·cs]`.
#[derive(Clone, Copy)]
pub(crate) struct Mat<'a, T> {
    pub data: &'a [T],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

impl<'a, T> Mat<'a, T> {
    /// A row-major `rows × cols` matrix.
    pub fn rows(data: &'a [T], rows: usize, cols: usize) -> Self {
        Mat {
            data,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }
    /// The transpose of a row-major `cols × rows` matrix stored in `data`,
    /// seen as `rows × cols`.
    pub fn transposed(data: &'a [T], rows: usize, cols: usize) -> Self {
        Mat {
            data,
            rows,
            cols,
            rs: 1,
            cs: rows,
        }
    }
}

/// Largest linear index + 1 of a strided matrix (0 when empty).
fn extent(rows: usize, cols: usize, rs: usize, cs: usize) -> usize {
    if rows == 0 || cols == 0 {
        0
    } else {
        (rows - 1) * rs + (cols - 1) * cs + 1
    }
}

/// `C ← α A B + β C` for a row-major `C` (`a.rows × b.cols`, row stride
/// `b.cols`), bounds-checked. With `β = 0`, `C` need not be initialised.
///
/// # Panics
/// If the inner dimensions disagree or an operand is too short.
pub(crate) fn gemm<T: Scalar>(alpha: T, a: Mat<'_, T>, b: Mat<'_, T>, beta: T, c: &mut [T]) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(k, b.rows, "gemm: inner dimensions differ");
    assert!(
        a.data.len() >= extent(m, k, a.rs, a.cs),
        "gemm: A too short"
    );
    assert!(
        b.data.len() >= extent(k, n, b.rs, b.cs),
        "gemm: B too short"
    );
    assert!(c.len() >= m * n, "gemm: C too short");
    // SAFETY: the extents were checked above; `c` is a unique borrow so it
    // cannot alias `a` or `b`.
    unsafe {
        T::gemm_raw(
            m,
            k,
            n,
            alpha,
            a.data.as_ptr(),
            a.rs as isize,
            a.cs as isize,
            b.data.as_ptr(),
            b.rs as isize,
            b.cs as isize,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gemm_matches_naive_product_with_transposes() {
        // A: 2×3 row-major; Bᵀ stored as 4×3 row-major (so B is 3×4).
        let a = [1.0, 2.0, 3.0, -1.0, 0.5, 2.0];
        let bt: Vec<f64> = (0..12).map(|i| i as f64 * 0.25 - 1.0).collect();
        let mut c = vec![1.0; 8];
        gemm(
            2.0,
            Mat::rows(&a, 2, 3),
            Mat::transposed(&bt, 3, 4),
            1.0,
            &mut c,
        );
        for i in 0..2 {
            for j in 0..4 {
                let dot: f64 = (0..3).map(|l| a[i * 3 + l] * bt[j * 3 + l]).sum();
                assert!((c[i * 4 + j] - (1.0 + 2.0 * dot)).abs() < 1e-12);
            }
        }
    }
}

#[cfg(test)]
mod tanh_tests {
    use super::tanh_f32_with;

    /// Against `f64::tanh` on a dense grid over ±24 and at special points,
    /// with and without fused multiply-adds: relative error at most 4e-7
    /// (3.4 f32 ulp); exact sign and saturation.
    #[test]
    fn fast_tanh_error_is_bounded() {
        check::<false>();
        check::<true>();
    }

    fn check<const FMA: bool>() {
        let tanh = tanh_f32_with::<FMA>;
        let mut worst = (0.0f64, 0.0f32);
        for k in -400_000..=400_000 {
            let x = k as f32 * 6.0e-5;
            let exact = (x as f64).tanh();
            let got = tanh(x) as f64;
            let err = if exact == 0.0 {
                got.abs()
            } else {
                (got - exact).abs() / exact.abs()
            };
            if err > worst.0 {
                worst = (err, x);
            }
        }
        println!(
            "fused {FMA}: worst relative error {:.2e} at x = {}",
            worst.0, worst.1
        );
        assert!(
            worst.0 <= 4e-7,
            "fused {FMA}: worst relative error {:.2e} at {}",
            worst.0,
            worst.1
        );
        for x in [
            -1e3f32, -20.5, -20.0, -9.0, 9.0, 19.9, 20.0, 1e3, 1e-20, -1e-20, 0.25, -0.25,
        ] {
            let exact = (x as f64).tanh();
            let got = tanh(x) as f64;
            assert!(
                (got - exact).abs() <= 4e-7 * exact.abs(),
                "fused {FMA}: {x}: {got} vs {exact}"
            );
        }
        assert_eq!(tanh(0.0), 0.0);
        assert!(tanh(f32::INFINITY) == 1.0 && tanh(f32::NEG_INFINITY) == -1.0);
        assert!(tanh(f32::NAN).is_nan());
    }
}
