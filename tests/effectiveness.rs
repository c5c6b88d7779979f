//! The effectiveness matrix against matrices derived by hand.

mod common;

use nalgebra::{Matrix6xX, Vector3};
use wrenchpilot::Axis;
use wrenchpilot::airframe::{effectiveness, rotor_column};

const CQ: f64 = 0.01;

#[test]
fn quad_x_by_hand() {
    let f = common::shipped("quad_x").effectiveness();
    let l = 0.16;
    // Column i = [a; t × a − α c_q a] with a = z. For t = (x, y, 0):
    // t × z = (y, −x, 0): roll torque τx = y (thrust on the left side, y > 0,
    // lifts the left side: positive roll about forward x), pitch torque
    // τy = −x (thrust at the front lifts the nose: negative τy about left y).
    // Yaw: a ccw rotor (α = +1) drags the body cw: τz = −c_q; cw gives +c_q.
    #[rustfmt::skip]
    let expected = Matrix6xX::from_row_slice(&[
        //  1 FR ccw  2 RL ccw  3 FL cw  4 RR cw
        0.0, 0.0, 0.0, 0.0, // Fx
        0.0, 0.0, 0.0, 0.0, // Fy
        1.0, 1.0, 1.0, 1.0, // Fz
        -l,  l,   l,   -l,  // τx = y
        -l,  l,   -l,  l,   // τy = −x
        -CQ, -CQ, CQ,  CQ,  // τz = −α c_q
    ]);
    assert!((f - expected).abs().max() < 1e-15);
}

#[test]
fn flat_hex_by_hand() {
    let f = common::shipped("hex_x").effectiveness();
    let l = 0.14;
    let (s, c) = (0.5 * l, 3f64.sqrt() / 2.0 * l);
    // PX4 hexa X order; positions (x, y) in FLU:
    // 1 right (0, −l) cw, 2 left (0, l) ccw, 3 front-left (c, s) cw,
    // 4 rear-right (−c, −s) ccw, 5 front-right (c, −s) ccw, 6 rear-left (−c, s) cw.
    #[rustfmt::skip]
    let expected = Matrix6xX::from_row_slice(&[
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        1.0, 1.0, 1.0, 1.0, 1.0, 1.0,
        -l,  l,   s,   -s,  -s,  s,   // τx = y
        0.0, 0.0, -c,  c,   -c,  c,   // τy = −x
        CQ,  -CQ, CQ,  -CQ, -CQ, CQ,  // τz: cw +c_q, ccw −c_q
    ]);
    assert!((&f - &expected).abs().max() < 1e-12, "{f}");
}

#[test]
fn tilted_rotor_column_by_hand() {
    // Front rotor at (l, 0, 0), axis tilted by θ outwards: a = (sin θ, 0, cos θ).
    // t × a = (0·cos θ − 0·0, 0·sin θ − l cos θ, l·0 − 0·sin θ) = (0, −l cos θ, 0).
    let (l, th) = (0.2, 10f64.to_radians());
    let a = Vector3::new(th.sin(), 0.0, th.cos());
    let col = rotor_column(&Vector3::new(l, 0.0, 0.0), &a, 1.0, CQ);
    let expected = [
        th.sin(),
        0.0,
        th.cos(),
        -CQ * th.sin(),
        -l * th.cos(),
        -CQ * th.cos(),
    ];
    for k in 0..6 {
        assert!(
            (col[k] - expected[k]).abs() < 1e-15,
            "{:?} {k}",
            Axis::ALL[k]
        );
    }
}

#[test]
fn pure_function_of_rotors() {
    let af = common::shipped("hex_random");
    assert_eq!(effectiveness(&af.rotors), af.effectiveness());
    // Swapping two rotors swaps the columns.
    let mut rotors = af.rotors.clone();
    rotors.swap(0, 3);
    let g = effectiveness(&rotors);
    let f = af.effectiveness();
    assert_eq!(g.column(0), f.column(3));
    assert_eq!(g.column(3), f.column(0));
}
