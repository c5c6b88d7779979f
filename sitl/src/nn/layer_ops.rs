//! The products of a dense layer for each element type, behind one
//! interface: `f32` through our register-tiled kernel ([`super::kernel`]),
//! `f64` through `matrixmultiply` (the independent reference the `f32`
//! passes are tested against).

use super::kernel::{self, Init, Strided, as_panel, padded, transpose_into_panel};
use super::scalar::{Mat, Scalar, gemm};

/// The sizes of one dense-layer product.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerDims {
    /// Rows of the batch.
    pub batch: usize,
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
}

/// The three products of a dense layer and its tanh, for one element type.
/// Matrices are row-major; `W` is the layer's `[outputs × inputs]` weight;
/// `scratch` is free space kept between calls (weight panels, padded
/// inputs).
#[doc(hidden)]
pub trait LayerOps: Sized {
    /// Forward: `Y[b×o] ← 1·biasᵀ + X[b×i]·Wᵀ`.
    fn dense_forward(
        x: &[Self],
        w: &[Self],
        bias: &[Self],
        d: LayerDims,
        y: &mut [Self],
        scratch: &mut Vec<Self>,
    );
    /// Input gradient: `dX[b×i] ← dZ[b×o]·W`.
    fn dense_input_grad(
        dz: &[Self],
        w: &[Self],
        d: LayerDims,
        dx: &mut [Self],
        scratch: &mut Vec<Self>,
    );
    /// Weight gradient: `G[o×i] ← G + dZᵀ·X`.
    fn dense_weight_grad(
        dz: &[Self],
        x: &[Self],
        d: LayerDims,
        g: &mut [Self],
        scratch: &mut Vec<Self>,
    );
    /// `tanh` of every element.
    fn tanh_in_place(y: &mut [Self]);
}

impl LayerOps for f32 {
    fn dense_forward(
        x: &[f32],
        w: &[f32],
        bias: &[f32],
        d: LayerDims,
        y: &mut [f32],
        scratch: &mut Vec<f32>,
    ) {
        let LayerDims {
            batch,
            inputs,
            outputs,
        } = d;
        if outputs == 1 {
            kernel::matvec(batch, inputs, x, w, bias[0], y);
            return;
        }
        // Scratch: Wᵀ as a panel, then the bias padded to whole vectors.
        let ld = padded(outputs);
        transpose_into_panel(w, outputs, inputs, 1, scratch);
        let (panel, bias_row) = scratch.split_at_mut(inputs * ld);
        bias_row[..outputs].copy_from_slice(bias);
        let a = Strided {
            data: x,
            rs: inputs,
            cs: 1,
        };
        let init = Init::Bias(bias_row);
        kernel::matmul(batch, inputs, outputs, a, panel, ld, init, y, outputs);
    }

    fn dense_input_grad(
        dz: &[f32],
        w: &[f32],
        d: LayerDims,
        dx: &mut [f32],
        scratch: &mut Vec<f32>,
    ) {
        let LayerDims {
            batch,
            inputs,
            outputs,
        } = d;
        if outputs == 1 {
            // An outer product: dX[b×i] = dz[b]·w[i].
            for (row, &dzb) in dx[..batch * inputs].chunks_exact_mut(inputs).zip(dz) {
                for (o, &wi) in row.iter_mut().zip(w) {
                    *o = dzb * wi;
                }
            }
            return;
        }
        let (panel, ld) = as_panel(w, outputs, inputs, scratch);
        let a = Strided {
            data: dz,
            rs: outputs,
            cs: 1,
        };
        kernel::matmul(batch, outputs, inputs, a, panel, ld, Init::Zero, dx, inputs);
    }

    fn dense_weight_grad(
        dz: &[f32],
        x: &[f32],
        d: LayerDims,
        g: &mut [f32],
        scratch: &mut Vec<f32>,
    ) {
        let LayerDims {
            batch,
            inputs,
            outputs,
        } = d;
        let (panel, ld) = as_panel(x, batch, inputs, scratch);
        let a = Strided {
            data: dz,
            rs: 1,
            cs: outputs,
        };
        let init = Init::Accumulate;
        kernel::matmul(outputs, batch, inputs, a, panel, ld, init, g, inputs);
    }

    fn tanh_in_place(y: &mut [f32]) {
        kernel::tanh_in_place(y)
    }
}

impl LayerOps for f64 {
    fn dense_forward(
        x: &[f64],
        w: &[f64],
        bias: &[f64],
        d: LayerDims,
        y: &mut [f64],
        _scratch: &mut Vec<f64>,
    ) {
        let y = &mut y[..d.batch * d.outputs];
        for row in y.chunks_exact_mut(d.outputs) {
            row.copy_from_slice(bias);
        }
        // Y[b×o] += X[b×i] · Wᵀ[i×o]
        gemm(
            1.0,
            Mat::rows(x, d.batch, d.inputs),
            Mat::transposed(w, d.inputs, d.outputs),
            1.0,
            y,
        );
    }

    fn dense_input_grad(
        dz: &[f64],
        w: &[f64],
        d: LayerDims,
        dx: &mut [f64],
        _scratch: &mut Vec<f64>,
    ) {
        gemm(
            1.0,
            Mat::rows(dz, d.batch, d.outputs),
            Mat::rows(w, d.outputs, d.inputs),
            0.0,
            dx,
        );
    }

    fn dense_weight_grad(
        dz: &[f64],
        x: &[f64],
        d: LayerDims,
        g: &mut [f64],
        _scratch: &mut Vec<f64>,
    ) {
        gemm(
            1.0,
            Mat::transposed(dz, d.outputs, d.batch),
            Mat::rows(x, d.batch, d.inputs),
            1.0,
            g,
        );
    }

    fn tanh_in_place(y: &mut [f64]) {
        y.iter_mut().for_each(|v| *v = Scalar::tanh(*v));
    }
}
