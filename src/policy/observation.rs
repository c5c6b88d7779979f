//! The controller's observation `o = [p_e, v, R6D, ω] ∈ R¹⁵` (paper
//! §III-B-2, DESIGN.md §7), built the same way by the training environment,
//! the evaluation and the daemon, in one of two frames
//! ([`ObservationFrame`], recorded in every bundle as its layout).
//!
//! `world` ([`OBSERVATION_LAYOUT`], the paper's):
//!
//! | index | name | meaning |
//! |---|---|---|
//! | 0–2 | `pe_x pe_y pe_z` | position error `p − p_ref`, m, world ENU |
//! | 3–5 | `v_x v_y v_z` | velocity, m/s, world ENU (with a trajectory: `v − v_ref`) |
//! | 6–8 | `r11 r21 r31` | first column of R (body x axis in the world) |
//! | 9–11 | `r12 r22 r32` | second column of R (body y axis in the world) |
//! | 12–14 | `w_x w_y w_z` | body rates, rad/s, body FLU |
//!
//! `heading` ([`HEADING_OBSERVATION_LAYOUT`]): the same quantities in frames
//! that turn with the vehicle, so that the observation does not change when
//! the vehicle and its reference are turned together about the vertical
//! (the controller is the same at every heading by construction):
//!
//! | index | name | meaning |
//! |---|---|---|
//! | 0–2 | `pe_fwd pe_left pe_up` | `Rz(−ψ) (p − p_ref)`: the position error in the vehicle's heading frame, m |
//! | 3–5 | `v_fwd v_left v_up` | `Rz(−ψ) (v − v_ref)`, m/s |
//! | 6–11 | `h11 h21 h31 h12 h22 h32` | first two columns of `Rz(−ψ_ref) R`: the attitude relative to the reference heading (its yaw is the heading error) |
//! | 12–14 | `w_x w_y w_z` | body rates, rad/s, body FLU |
//!
//! `ψ` is the vehicle's heading: the twist of its attitude about the world
//! vertical, `2 atan2(q_z, q_w)` (ENU, counter-clockwise from east; defined
//! at any tilt short of upside down, unlike the Euler yaw at 90° pitch).
//! `ψ_ref` is the heading the vehicle is to hold (the reference's yaw;
//! training holds 0, east). Splitting the two keeps the position loop free
//! of the heading error: the tilt that moves the vehicle towards its target
//! depends on the target's place in the vehicle's own heading frame only.
//!
//! `R` is the body → world rotation of the attitude quaternion (w first,
//! Hamilton). The 6-D representation is that of Zhou et al. (continuous,
//! no double cover).

use nalgebra::{UnitQuaternion, Vector3};

/// Observation width.
pub const OBSERVATION_WIDTH: usize = 15;

/// Names of the `world` observation entries, in order.
pub const OBSERVATION_LAYOUT: [&str; OBSERVATION_WIDTH] = [
    "pe_x", "pe_y", "pe_z", "v_x", "v_y", "v_z", "r11", "r21", "r31", "r12", "r22", "r32", "w_x",
    "w_y", "w_z",
];

/// Names of the `heading` observation entries, in order.
pub const HEADING_OBSERVATION_LAYOUT: [&str; OBSERVATION_WIDTH] = [
    "pe_fwd", "pe_left", "pe_up", "v_fwd", "v_left", "v_up", "h11", "h21", "h31", "h12", "h22",
    "h32", "w_x", "w_y", "w_z",
];

/// Name of the controller net's input in ONNX files.
pub const CONTROLLER_INPUT: &str = "observation";

/// Name of the controller net's output in ONNX files (the normalized box
/// command in [−1, 1]⁶).
pub const CONTROLLER_OUTPUT: &str = "box_command";

/// The frame the observation is expressed in (module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ObservationFrame {
    /// World ENU, as in the paper.
    World,
    /// The vehicle's heading frame, attitude relative to the reference
    /// heading.
    #[default]
    Heading,
}

impl ObservationFrame {
    /// Both frames.
    pub const ALL: [ObservationFrame; 2] = [ObservationFrame::World, ObservationFrame::Heading];

    /// The CLI name: `world` or `heading`.
    pub const fn name(self) -> &'static str {
        match self {
            ObservationFrame::World => "world",
            ObservationFrame::Heading => "heading",
        }
    }

    /// Names of its entries, in order (what a bundle records).
    pub const fn layout(self) -> [&'static str; OBSERVATION_WIDTH] {
        match self {
            ObservationFrame::World => OBSERVATION_LAYOUT,
            ObservationFrame::Heading => HEADING_OBSERVATION_LAYOUT,
        }
    }

    /// The frame whose layout is `names`, if any.
    pub fn from_layout<S: AsRef<str>>(names: &[S]) -> Option<Self> {
        Self::ALL.into_iter().find(|f| {
            names.len() == OBSERVATION_WIDTH
                && names.iter().zip(f.layout()).all(|(a, b)| a.as_ref() == b)
        })
    }

    /// Observation of a vehicle at `position` (m, ENU) with `velocity`
    /// (m/s, ENU), `attitude` (body → world) and `body_rates` (rad/s, FLU),
    /// relative to the reference `position_ref`, `velocity_ref` (zero for
    /// set-point hover) and heading `yaw_ref` (rad, ENU; the world frame
    /// ignores it).
    #[allow(clippy::too_many_arguments)]
    pub fn observe(
        self,
        position: &Vector3<f64>,
        velocity: &Vector3<f64>,
        attitude: &UnitQuaternion<f64>,
        body_rates: &Vector3<f64>,
        position_ref: &Vector3<f64>,
        velocity_ref: &Vector3<f64>,
        yaw_ref: f64,
    ) -> [f32; OBSERVATION_WIDTH] {
        let q = attitude.quaternion();
        self.observe_wxyz(
            &(position - position_ref).into(),
            &(velocity - velocity_ref).into(),
            &[q.w, q.i, q.j, q.k],
            &(*body_rates).into(),
            yaw_ref,
        )
    }

    /// [`observe`](Self::observe) on plain arrays: position error (m),
    /// velocity (error), m/s, quaternion `[w, x, y, z]` (need not be exactly
    /// unit: it is normalized here), body rates (rad/s), reference heading
    /// (rad).
    pub fn observe_wxyz(
        self,
        position_error: &[f64; 3],
        velocity: &[f64; 3],
        q: &[f64; 4],
        body_rates: &[f64; 3],
        yaw_ref: f64,
    ) -> [f32; OBSERVATION_WIDTH] {
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        let [w, x, y, z] = q.map(|c| c / n);
        // First two columns of the rotation matrix of (w, x, y, z).
        let mut c1 = [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y + w * z),
            2.0 * (x * z - w * y),
        ];
        let mut c2 = [
            2.0 * (x * y - w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z + w * x),
        ];
        let (mut pe, mut v) = (*position_error, *velocity);
        if self == ObservationFrame::Heading {
            let psi = heading_of_wxyz(&[w, x, y, z]);
            rotate_z(&mut pe, -psi);
            rotate_z(&mut v, -psi);
            rotate_z(&mut c1, -yaw_ref);
            rotate_z(&mut c2, -yaw_ref);
        }
        let mut o = [0.0f32; OBSERVATION_WIDTH];
        let values = pe.iter().chain(&v).chain(&c1).chain(&c2).chain(body_rates);
        for (slot, v) in o.iter_mut().zip(values) {
            *slot = *v as f32;
        }
        o
    }
}

/// Rotates `v` by `angle` (rad) about the z axis.
fn rotate_z(v: &mut [f64; 3], angle: f64) {
    let (s, c) = angle.sin_cos();
    let (x, y) = (v[0], v[1]);
    v[0] = c * x - s * y;
    v[1] = s * x + c * y;
}

/// The heading of a unit quaternion `[w, x, y, z]` (body → world): the
/// angle of its twist about the world vertical, rad in (−π, π], ENU
/// (counter-clockwise from east). It equals the Euler yaw when level.
pub fn heading_of_wxyz(q: &[f64; 4]) -> f64 {
    let a = 2.0 * q[3].atan2(q[0]);
    // Wrap (−2π, 2π] to (−π, π].
    if a > std::f64::consts::PI {
        a - std::f64::consts::TAU
    } else if a <= -std::f64::consts::PI {
        a + std::f64::consts::TAU
    } else {
        a
    }
}

/// [`heading_of_wxyz`] of an attitude.
pub fn heading(attitude: &UnitQuaternion<f64>) -> f64 {
    let q = attitude.quaternion();
    heading_of_wxyz(&[q.w, q.i, q.j, q.k])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    fn world(
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        q: &UnitQuaternion<f64>,
        w: &Vector3<f64>,
        p_ref: &Vector3<f64>,
    ) -> [f32; OBSERVATION_WIDTH] {
        ObservationFrame::World.observe(p, v, q, w, p_ref, &Vector3::zeros(), 0.0)
    }

    #[test]
    fn rotation_columns_match_nalgebra() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.7, 2.1);
        let o = world(
            &Vector3::new(1.0, 2.0, 3.0),
            &Vector3::new(-1.0, 0.5, 0.0),
            &q,
            &Vector3::new(0.1, 0.2, 0.3),
            &Vector3::new(0.5, 0.5, 0.5),
        );
        let r = q.to_rotation_matrix();
        let m = r.matrix();
        let expect = [
            0.5,
            1.5,
            2.5,
            -1.0,
            0.5,
            0.0,
            m[(0, 0)],
            m[(1, 0)],
            m[(2, 0)],
            m[(0, 1)],
            m[(1, 1)],
            m[(2, 1)],
            0.1,
            0.2,
            0.3,
        ];
        for (k, (a, b)) in o.iter().zip(expect).enumerate() {
            assert!(
                (*a as f64 - b).abs() < 1e-6,
                "{} = {a}, expected {b}",
                OBSERVATION_LAYOUT[k]
            );
        }
    }

    #[test]
    fn yaw_90_degrees_by_hand() {
        // Yawed +90° about z (ENU): body x points to world y (north), body
        // y to world −x.
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let z = Vector3::zeros();
        let o = world(&z, &z, &q, &z, &z);
        let expect = [0.0, 1.0, 0.0, -1.0, 0.0, 0.0];
        for (a, b) in o[6..12].iter().zip(expect) {
            assert!((*a - b).abs() < 1e-7, "{:?}", &o[6..12]);
        }
        // In the heading frame, facing north with the reference heading
        // north: the target 1 m north is 1 m ahead, and the attitude is
        // level and on heading.
        let o = ObservationFrame::Heading.observe(
            &z,
            &Vector3::new(0.0, 2.0, 0.0),
            &q,
            &z,
            &Vector3::new(0.0, 1.0, 0.0),
            &z,
            std::f64::consts::FRAC_PI_2,
        );
        let expect = [
            -1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0,
        ];
        for (k, (a, b)) in o.iter().zip(expect).enumerate() {
            assert!(
                (*a - b).abs() < 1e-7,
                "{}: {o:?}",
                HEADING_OBSERVATION_LAYOUT[k]
            );
        }
    }

    #[test]
    fn heading_frame_is_invariant_under_a_common_turn() {
        // Seeded random states: turning the vehicle, its reference and its
        // reference heading together about the vertical leaves the heading
        // observation unchanged (to f32 rounding), and the world one not.
        let mut rng = StdRng::seed_from_u64(5);
        let mut u = |s: f64| rng.random_range(-s..s);
        for _ in 0..500 {
            let p = Vector3::new(u(3.0), u(3.0), u(3.0));
            let v = Vector3::new(u(2.0), u(2.0), u(2.0));
            let q = UnitQuaternion::from_euler_angles(u(1.2), u(1.2), u(std::f64::consts::PI));
            let w = Vector3::new(u(2.0), u(2.0), u(2.0));
            let p_ref = Vector3::new(u(1.0), u(1.0), u(1.0));
            let v_ref = Vector3::new(u(1.0), u(1.0), 0.0);
            let yaw_ref = u(std::f64::consts::PI);
            let angle = u(std::f64::consts::PI);
            let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle);
            let a = ObservationFrame::Heading.observe(&p, &v, &q, &w, &p_ref, &v_ref, yaw_ref);
            let b = ObservationFrame::Heading.observe(
                &(turn * p),
                &(turn * v),
                &(turn * q),
                &w,
                &(turn * p_ref),
                &(turn * v_ref),
                yaw_ref + angle,
            );
            for k in 0..OBSERVATION_WIDTH {
                assert!((a[k] - b[k]).abs() < 2e-5, "{k}: {a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn heading_is_the_twist_about_the_vertical() {
        for deg in [-179.0, -120.0, -45.0, 0.0, 30.0, 90.0, 170.0, 180.0] {
            let yaw = f64::to_radians(deg);
            // Level: the Euler yaw; tilted 50° about the body's own x: still
            // the yaw (a roll does not turn the heading).
            for roll in [0.0, 0.87] {
                let q = UnitQuaternion::from_euler_angles(roll, 0.0, yaw);
                let h = heading(&q);
                let d = (h - yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                assert!(
                    d.abs() < 1e-12 || roll > 0.0 && d.abs() < 0.25,
                    "{deg}°, roll {roll}: {h}"
                );
            }
        }
        // Swing-twist: what is left after removing the twist has no
        // rotation about the vertical.
        let q = UnitQuaternion::from_euler_angles(0.4, -0.3, 2.0);
        let twist = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading(&q));
        let swing = twist.inverse() * q;
        assert!(swing.quaternion().k.abs() < 1e-12, "{swing:?}");
    }

    #[test]
    fn layouts_name_their_frame() {
        for f in ObservationFrame::ALL {
            assert_eq!(ObservationFrame::from_layout(&f.layout()), Some(f));
        }
        assert_eq!(ObservationFrame::from_layout(&["pe_x"]), None);
    }
}
