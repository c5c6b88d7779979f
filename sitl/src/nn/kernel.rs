//! The `f32` products of dense layers, register-tiled for the small widths
//! of our nets (6 to 100), without the packing of a general GEMM.
//!
//! One product serves the three passes of a layer:
//!
//! `C[m×n] ← init + A[m×k] · B[k×n]`
//!
//! - `A` is read element by element with any strides (it is broadcast);
//! - `B` is read by rows of whole 8-lane vectors: row `r` starts at
//!   `b[r·ldb]`, `ldb` is a multiple of 8 and at least `n` rounded up to 8,
//!   so lanes past `n` are read and their results discarded;
//! - `C` is row-major with row stride `ldc`; only its `n` valid columns are
//!   written.
//!
//! A tile of 4 rows × 16 columns (eight 8-lane accumulators) is summed over
//! the whole of `k` in registers, then stored once. On x86-64 CPUs with AVX2
//! and FMA (checked at run time) the same code is compiled for 256-bit
//! vectors with fused multiply-adds; elsewhere with the baseline
//! instruction set and separate multiply and add (aarch64 always fuses).
//! Every output element is summed over `k` in increasing order, so a result
//! does not depend on the tiling, only on whether the CPU fuses. A layer with
//! a single output (a critic's value head) goes through [`matvec`] instead.

/// Lanes of one vector.
const LANES: usize = 8;
/// Rows of a full tile.
const TILE_ROWS: usize = 4;

/// What `C` starts from.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Init<'a> {
    /// `C ← A·B`.
    Zero,
    /// `C ← C + A·B`.
    Accumulate,
    /// `C ← 1·biasᵀ + A·B`: `bias` is added to every row; it has
    /// `padded(n)` elements (those past `n` are read, and ignored).
    Bias(&'a [f32]),
}

/// A strided read-only matrix `A`: element `(i, j)` at `data[i·rs + j·cs]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Strided<'a> {
    pub data: &'a [f32],
    pub rs: usize,
    pub cs: usize,
}

/// `n` rounded up to whole vectors: the row stride a `B` panel of `n`
/// columns needs.
pub(crate) fn padded(n: usize) -> usize {
    n.div_ceil(LANES) * LANES
}

/// `C[m×n] ← init + A[m×k]·B[k×n]` (module documentation for the layouts).
///
/// # Panics
/// If an operand is too short for the dimensions or `ldb` is not a multiple
/// of 8 at least `padded(n)`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul(
    m: usize,
    k: usize,
    n: usize,
    a: Strided<'_>,
    b: &[f32],
    ldb: usize,
    init: Init<'_>,
    c: &mut [f32],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        ldb % LANES == 0 && ldb >= padded(n),
        "matmul: ldb {ldb} for {n} columns"
    );
    assert!(ldc >= n, "matmul: ldc {ldc} < {n} columns");
    assert!(c.len() >= (m - 1) * ldc + n, "matmul: C too short");
    if k > 0 {
        assert!(
            a.data.len() > (m - 1) * a.rs + (k - 1) * a.cs,
            "matmul: A too short"
        );
        assert!(b.len() >= (k - 1) * ldb + padded(n), "matmul: B too short");
    }
    if let Init::Bias(bias) = init {
        assert!(bias.len() >= padded(n), "matmul: bias too short");
    }
    #[cfg(target_arch = "x86_64")]
    if fused_available() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above); the
        // extents were checked above.
        unsafe { matmul_avx2_fma(m, k, n, a, b, ldb, init, c, ldc) };
        return;
    }
    // SAFETY: the extents were checked above.
    unsafe { matmul_tiles::<{ cfg!(target_arch = "aarch64") }>(m, k, n, a, b, ldb, init, c, ldc) };
}

/// Whether [`matmul`] and [`tanh_in_place`] run on AVX2 with FMA here.
pub(crate) fn fused_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn matmul_avx2_fma(
    m: usize,
    k: usize,
    n: usize,
    a: Strided<'_>,
    b: &[f32],
    ldb: usize,
    init: Init<'_>,
    c: &mut [f32],
    ldc: usize,
) {
    // SAFETY: forwarded contract.
    unsafe { matmul_tiles::<true>(m, k, n, a, b, ldb, init, c, ldc) }
}

/// Takes the operands as slices, not as one struct of raw parts built by
/// [`matmul`]: measured, that struct made PPO training 28 % slower (the
/// slices carry the no-alias facts the tiles are compiled with).
///
/// # Safety
/// The extents checked by [`matmul`] hold.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn matmul_tiles<const FMA: bool>(
    m: usize,
    k: usize,
    n: usize,
    a: Strided<'_>,
    b: &[f32],
    ldb: usize,
    init: Init<'_>,
    c: &mut [f32],
    ldc: usize,
) {
    let ctx = Ctx {
        k,
        n,
        a: a.data.as_ptr(),
        rsa: a.rs,
        csa: a.cs,
        b: b.as_ptr(),
        ldb,
        init,
        c: c.as_mut_ptr(),
        ldc,
    };
    let full_rows = m - m % TILE_ROWS;
    let mut j0 = 0;
    // SAFETY (all tiles): rows < m, columns < padded(n), within the extents.
    while j0 + 2 * LANES <= padded(n) {
        let mut i0 = 0;
        while i0 < full_rows {
            unsafe { tile::<TILE_ROWS, 2, FMA>(&ctx, i0, j0) };
            i0 += TILE_ROWS;
        }
        while i0 < m {
            unsafe { tile::<1, 2, FMA>(&ctx, i0, j0) };
            i0 += 1;
        }
        j0 += 2 * LANES;
    }
    if j0 < padded(n) {
        // One vector wide: twice the rows, for as many accumulators.
        let mut i0 = 0;
        while i0 + 2 * TILE_ROWS <= m {
            unsafe { tile::<{ 2 * TILE_ROWS }, 1, FMA>(&ctx, i0, j0) };
            i0 += 2 * TILE_ROWS;
        }
        while i0 < full_rows {
            unsafe { tile::<TILE_ROWS, 1, FMA>(&ctx, i0, j0) };
            i0 += TILE_ROWS;
        }
        while i0 < m {
            unsafe { tile::<1, 1, FMA>(&ctx, i0, j0) };
            i0 += 1;
        }
    }
}

/// The operands of one [`matmul`] as raw parts.
struct Ctx<'a> {
    k: usize,
    n: usize,
    a: *const f32,
    rsa: usize,
    csa: usize,
    b: *const f32,
    ldb: usize,
    init: Init<'a>,
    c: *mut f32,
    ldc: usize,
}

#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// Rows `i0..i0+R`, columns `j0..j0+8V` (those below `n` stored).
///
/// # Safety
/// The rows and the vectors of `B` read exist (see [`matmul_tiles`]).
#[inline(always)]
unsafe fn tile<const R: usize, const V: usize, const FMA: bool>(
    ctx: &Ctx<'_>,
    i0: usize,
    j0: usize,
) {
    let mut acc = [[[0.0f32; LANES]; V]; R];
    let valid = ctx.n.saturating_sub(j0).min(V * LANES);
    match ctx.init {
        Init::Zero => {}
        Init::Accumulate => {
            for (r, row) in acc.iter_mut().enumerate() {
                // SAFETY: row i0+r < m, columns j0..j0+valid < n.
                let src = unsafe { ctx.c.add((i0 + r) * ctx.ldc + j0) };
                if valid == V * LANES {
                    *row = unsafe { std::ptr::read_unaligned(src as *const [[f32; LANES]; V]) };
                } else {
                    for j in 0..valid {
                        row[j / LANES][j % LANES] = unsafe { *src.add(j) };
                    }
                }
            }
        }
        Init::Bias(bias) => {
            // SAFETY: `bias` has padded(n) ≥ j0 + 8V elements (checked).
            let b = unsafe {
                std::ptr::read_unaligned(bias.as_ptr().add(j0) as *const [[f32; LANES]; V])
            };
            for row in acc.iter_mut() {
                *row = b;
            }
        }
    }
    for kk in 0..ctx.k {
        // SAFETY: row kk < k of B, lanes j0..j0+8V ≤ padded(n) ≤ ldb.
        let brow = unsafe { ctx.b.add(kk * ctx.ldb + j0) };
        let mut bv = [[0.0f32; LANES]; V];
        for (v, bvec) in bv.iter_mut().enumerate() {
            *bvec = unsafe { std::ptr::read_unaligned(brow.add(v * LANES) as *const [f32; LANES]) };
        }
        for (r, row) in acc.iter_mut().enumerate() {
            // SAFETY: A(i0+r, kk) with i0+r < m, kk < k.
            let av = unsafe { *ctx.a.add((i0 + r) * ctx.rsa + kk * ctx.csa) };
            for (accv, bvec) in row.iter_mut().zip(&bv) {
                for l in 0..LANES {
                    accv[l] = madd::<FMA>(av, bvec[l], accv[l]);
                }
            }
        }
    }
    for (r, row) in acc.iter().enumerate() {
        // SAFETY: row i0+r < m, columns j0..j0+valid < n ≤ ldc.
        let dst = unsafe { ctx.c.add((i0 + r) * ctx.ldc + j0) };
        if valid == V * LANES {
            unsafe { std::ptr::write_unaligned(dst as *mut [[f32; LANES]; V], *row) };
        } else {
            for j in 0..valid {
                unsafe { *dst.add(j) = row[j / LANES][j % LANES] };
            }
        }
    }
}

/// `y[r] ← bias + Σ_j x[r·k + j]·w[j]` for `rows` rows of `x` (row-major
/// `rows × k`): a layer with one output, where a `B` panel would use one
/// lane in eight. Eight partial sums per row over `j mod 8`, added in a
/// fixed order.
///
/// # Panics
/// If `x` is shorter than `rows·k`, `w` than `k` or `y` than `rows`.
pub(crate) fn matvec(rows: usize, k: usize, x: &[f32], w: &[f32], bias: f32, y: &mut [f32]) {
    assert!(
        x.len() >= rows * k && w.len() >= k && y.len() >= rows,
        "matvec: lengths"
    );
    #[cfg(target_arch = "x86_64")]
    if fused_available() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        unsafe { matvec_avx2_fma(rows, k, x, w, bias, y) };
        return;
    }
    matvec_rows::<{ cfg!(target_arch = "aarch64") }>(rows, k, x, w, bias, y);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma")]
unsafe fn matvec_avx2_fma(rows: usize, k: usize, x: &[f32], w: &[f32], bias: f32, y: &mut [f32]) {
    matvec_rows::<true>(rows, k, x, w, bias, y);
}

#[inline(always)]
fn matvec_rows<const FMA: bool>(
    rows: usize,
    k: usize,
    x: &[f32],
    w: &[f32],
    bias: f32,
    y: &mut [f32],
) {
    let w = &w[..k];
    let whole = k - k % LANES;
    for (yr, xr) in y[..rows].iter_mut().zip(x.chunks_exact(k)) {
        let mut acc = [0.0f32; LANES];
        for (xv, wv) in xr[..whole]
            .chunks_exact(LANES)
            .zip(w[..whole].chunks_exact(LANES))
        {
            for l in 0..LANES {
                acc[l] = madd::<FMA>(xv[l], wv[l], acc[l]);
            }
        }
        let mut sum = bias;
        for (xj, wj) in xr[whole..].iter().zip(&w[whole..]) {
            sum = madd::<FMA>(*xj, *wj, sum);
        }
        // Pairwise over the lanes.
        let mut half = LANES / 2;
        while half > 0 {
            for l in 0..half {
                acc[l] += acc[l + half];
            }
            half /= 2;
        }
        *yr = sum + acc[0];
    }
}

/// `y ← tanh y` element-wise by [`tanh_f32`](super::scalar::tanh_f32),
/// 8 lanes at a time with fused multiply-adds on AVX2 + FMA CPUs.
pub(crate) fn tanh_in_place(y: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if fused_available() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        unsafe { tanh_avx2_fma(y) };
        return;
    }
    for v in y.iter_mut() {
        *v = super::scalar::tanh_f32(*v);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma")]
unsafe fn tanh_avx2_fma(y: &mut [f32]) {
    for v in y.iter_mut() {
        *v = super::scalar::tanh_f32_with::<true>(*v);
    }
}

/// `dst[r·ld + j] = src[j·rows + r]` for `r < rows`, `j < cols`, padding
/// lanes `cols..ld` zeroed: the transpose of a row-major `cols × rows`
/// matrix as a `B` panel of `rows` rows (`ld = padded(cols)`). `dst` is
/// resized to `(rows + extra_rows)·ld`; the extra rows are zeroed (room
/// for a padded bias, say).
pub(crate) fn transpose_into_panel(
    src: &[f32],
    cols: usize,
    rows: usize,
    extra_rows: usize,
    dst: &mut Vec<f32>,
) {
    let ld = padded(cols);
    dst.clear();
    dst.resize((rows + extra_rows) * ld, 0.0);
    for (j, col) in src[..cols * rows].chunks_exact(rows).enumerate() {
        for (r, &x) in col.iter().enumerate() {
            dst[r * ld + j] = x;
        }
    }
}

/// A row-major `rows × cols` matrix as a `B` panel: borrowed when `cols` is
/// already a multiple of 8, else copied into `scratch` with zeroed padding.
/// Returns the panel and its row stride.
pub(crate) fn as_panel<'a>(
    src: &'a [f32],
    rows: usize,
    cols: usize,
    scratch: &'a mut Vec<f32>,
) -> (&'a [f32], usize) {
    let ld = padded(cols);
    if ld == cols {
        return (&src[..rows * cols], cols);
    }
    scratch.clear();
    scratch.resize(rows * ld, 0.0);
    for (d, s) in scratch
        .chunks_exact_mut(ld)
        .zip(src[..rows * cols].chunks_exact(cols))
    {
        d[..cols].copy_from_slice(s);
    }
    (&scratch[..], ld)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// `A·B` in `f64`, the reference.
    fn reference(m: usize, k: usize, n: usize, a: &[f32], b: &[f32]) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k)
                    .map(|l| a[i * k + l] as f64 * b[l * n + j] as f64)
                    .sum();
            }
        }
        c
    }

    /// Every init, shapes around the tile edges, both strides of `A`:
    /// within 1e-5 relative to the sum of |terms| of the `f64` product; the
    /// columns past `n` of `C` untouched.
    #[test]
    fn matmul_matches_f64_reference() {
        let mut rng = StdRng::seed_from_u64(7);
        for &(m, k, n) in &[
            (1, 1, 1),
            (3, 15, 6),
            (4, 15, 32),
            (5, 24, 6),
            (9, 64, 64),
            (17, 32, 24),
            (7, 6, 100),
            (6, 100, 1),
            (512, 15, 17),
        ] {
            let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-2.0..2.0)).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-2.0..2.0)).collect();
            let mut bias: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            // Padding lanes that must not leak into C.
            bias.resize(padded(n), f32::NAN);
            let exact = reference(m, k, n, &a, &b);
            let scale: Vec<f64> = {
                let aa: Vec<f32> = a.iter().map(|x| x.abs()).collect();
                let bb: Vec<f32> = b.iter().map(|x| x.abs()).collect();
                reference(m, k, n, &aa, &bb)
            };
            let mut scratch = Vec::new();
            let (panel, ldb) = as_panel(&b, k, n, &mut scratch);
            let panel = panel.to_vec();
            // Aᵀ stored row-major k × m, read through strides.
            let at: Vec<f32> = (0..k * m).map(|x| a[(x % m) * k + x / m]).collect();
            let ldc = n + 3;
            for transposed_a in [false, true] {
                let sa = if transposed_a {
                    Strided {
                        data: &at,
                        rs: 1,
                        cs: m,
                    }
                } else {
                    Strided {
                        data: &a,
                        rs: k,
                        cs: 1,
                    }
                };
                for which in 0..3 {
                    let start = 0.5f32;
                    let mut c = vec![start; m * ldc];
                    let init = match which {
                        0 => Init::Zero,
                        1 => Init::Accumulate,
                        _ => Init::Bias(&bias),
                    };
                    matmul(m, k, n, sa, &panel, ldb, init, &mut c, ldc);
                    for i in 0..m {
                        for j in 0..ldc {
                            let got = c[i * ldc + j] as f64;
                            if j >= n {
                                assert_eq!(got, start as f64, "padding column {j} written");
                                continue;
                            }
                            let base = match which {
                                0 => 0.0,
                                1 => start as f64,
                                _ => bias[j] as f64,
                            };
                            let want = base + exact[i * n + j];
                            let tol = 1e-5 * (scale[i * n + j] + base.abs() + 1.0);
                            assert!(
                                (got - want).abs() <= tol,
                                "{m}×{k}×{n} init {which} Aᵀ {transposed_a}: ({i},{j}) {got} vs {want}"
                            );
                        }
                    }
                }
            }
        }
    }

    /// `matvec` against the `f64` dot product, lengths around the lane count.
    #[test]
    fn matvec_matches_f64_reference() {
        let mut rng = StdRng::seed_from_u64(9);
        for &(rows, k) in &[(1, 1), (3, 7), (5, 8), (9, 15), (513, 64), (2, 100)] {
            let x: Vec<f32> = (0..rows * k).map(|_| rng.random_range(-2.0..2.0)).collect();
            let w: Vec<f32> = (0..k).map(|_| rng.random_range(-2.0..2.0)).collect();
            let mut y = vec![0.0f32; rows + 1];
            y[rows] = 7.0;
            matvec(rows, k, &x, &w, 0.25, &mut y);
            for r in 0..rows {
                let terms = (0..k).map(|j| x[r * k + j] as f64 * w[j] as f64);
                let want = 0.25 + terms.clone().sum::<f64>();
                let scale = 0.25 + terms.map(f64::abs).sum::<f64>();
                assert!(
                    (y[r] as f64 - want).abs() <= 1e-6 * scale,
                    "{rows}×{k} row {r}: {} vs {want}",
                    y[r]
                );
            }
            assert_eq!(y[rows], 7.0, "wrote past the rows");
        }
    }

    /// The slice tanh (AVX2 with FMA where the CPU has them) within 4e-7
    /// relative of `f64::tanh`, NaN and saturation kept.
    #[test]
    fn tanh_in_place_matches_f64_tanh() {
        let mut y: Vec<f32> = (-3000..3000).map(|i| i as f32 * 0.011).collect();
        y.extend([f32::INFINITY, f32::NEG_INFINITY, 0.0, f32::NAN]);
        let x = y.clone();
        tanh_in_place(&mut y);
        for (g, x) in y.iter().zip(&x) {
            if x.is_nan() {
                assert!(g.is_nan());
                continue;
            }
            let want = (*x as f64).tanh();
            assert!(
                (*g as f64 - want).abs() <= 4e-7 * want.abs(),
                "{x}: {g} vs {want}"
            );
        }
    }

    #[test]
    fn transpose_into_panel_pads_with_zeros() {
        // src: 3 × 2 row-major (cols = 3 columns of the panel, rows = 2).
        let src = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let mut dst = vec![9.0; 3];
        transpose_into_panel(&src, 3, 2, 1, &mut dst);
        assert_eq!(dst.len(), 24);
        assert_eq!(&dst[..8], &[1.0, 3.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(&dst[8..16], &[2.0, 4.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(&dst[16..], &[0.0; 8]);
    }
}
