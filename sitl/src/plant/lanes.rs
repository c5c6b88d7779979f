//! The scalar type the dynamics kernel is written over: plain `f64` for one
//! vehicle, [`F64x4`] for four vehicles side by side (structure of arrays in
//! registers).
//!
//! Every operation of [`F64x4`] is the lane-wise IEEE operation of `f64`, with
//! no fused multiply-add and no reassociation, so a vehicle stepped in a lane
//! of the batch follows bit for bit the trajectory of the single-vehicle plant.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Arithmetic the dynamics kernel needs. Implemented for `f64` and [`F64x4`].
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// The value `v` in every lane.
    fn splat(v: f64) -> Self;
    /// Lane-wise square root.
    fn sqrt(self) -> Self;
    /// Lane-wise clamp to `[lo, hi]` (inputs are finite, `lo ≤ hi`).
    fn clamp_to(self, lo: f64, hi: f64) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn clamp_to(self, lo: f64, hi: f64) -> Self {
        if self < lo {
            lo
        } else if self > hi {
            hi
        } else {
            self
        }
    }
}

/// Number of vehicles in one [`F64x4`].
pub const LANES: usize = 4;

/// Four `f64` lanes, one vehicle each.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(32))]
pub struct F64x4(pub [f64; LANES]);

macro_rules! lanewise {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for F64x4 {
            type Output = F64x4;
            #[inline(always)]
            fn $f(self, o: F64x4) -> F64x4 {
                let (a, b) = (self.0, o.0);
                F64x4([a[0] $op b[0], a[1] $op b[1], a[2] $op b[2], a[3] $op b[3]])
            }
        }
    };
}
lanewise!(Add, add, +);
lanewise!(Sub, sub, -);
lanewise!(Mul, mul, *);
lanewise!(Div, div, /);

impl Neg for F64x4 {
    type Output = F64x4;
    #[inline(always)]
    fn neg(self) -> F64x4 {
        let a = self.0;
        F64x4([-a[0], -a[1], -a[2], -a[3]])
    }
}

impl Real for F64x4 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        F64x4([v; LANES])
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        let a = self.0;
        F64x4([a[0].sqrt(), a[1].sqrt(), a[2].sqrt(), a[3].sqrt()])
    }
    #[inline(always)]
    fn clamp_to(self, lo: f64, hi: f64) -> Self {
        let a = self.0;
        F64x4([
            a[0].clamp_to(lo, hi),
            a[1].clamp_to(lo, hi),
            a[2].clamp_to(lo, hi),
            a[3].clamp_to(lo, hi),
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_match_scalar_operations() {
        let a = F64x4([1.5, -2.25, 3.0e-7, 9.0]);
        let b = F64x4([0.3, 7.0, -1.0e3, 2.0]);
        type Op = fn(f64, f64) -> f64;
        let ops: [(F64x4, Op); 4] = [
            (a + b, |x, y| x + y),
            (a - b, |x, y| x - y),
            (a * b, |x, y| x * y),
            (a / b, |x, y| x / y),
        ];
        for (v, f) in ops {
            for l in 0..LANES {
                assert_eq!(v.0[l].to_bits(), f(a.0[l], b.0[l]).to_bits());
            }
        }
        let c = (b * b).sqrt().clamp_to(0.5, 100.0);
        assert_eq!(c.0, [0.5, 7.0, 100.0, 2.0]);
        assert_eq!((-a).0[1], 2.25);
    }
}
