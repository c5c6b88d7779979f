//! Height decoupled from the horizontal manoeuvre: the collective set so
//! that the world's vertical force is what the controller net's vertical
//! law (its gains, about the weight) asks, whatever the tilt.
//!
//! A net asks its collective as a body force. Tilted to accelerate
//! sideways, the vertical share of that force falls with the cosine of the
//! tilt, and what the net does with its collective while it tilts is
//! whatever training left it with: on a figure eight the shipped nets let
//! height swing 3–9 cm on a flat reference. Here the net's vertical law is
//! identified once at start-up, level and at rest (its force per metre of
//! height error and per m/s of climb rate, about hover), and each tick the
//! body collective is chosen so that `(R F)_z` is exactly that law's force
//! for the vehicle's height error and climb-rate error (plus the
//! reference's vertical acceleration when it is fed forward), with the
//! net's horizontal body force and its torques untouched. It acts only
//! near the reference and near level (weights below), so the net's own
//! recoveries from far away or from a steep tilt are its own, as trained.

use nalgebra::{UnitQuaternion, Vector3};

use crate::airframe::GRAVITY;
use crate::wrench::Wrench;

/// Tilt up to which the decoupling applies in full, rad (25°).
pub const DECOUPLE_FULL_TILT: f64 = 25.0 * std::f64::consts::PI / 180.0;
/// Tilt from which the net's collective is used as it is, rad (40°).
pub const DECOUPLE_NO_TILT: f64 = 40.0 * std::f64::consts::PI / 180.0;
/// Distance from the reference up to which the decoupling applies in
/// full, m.
pub const DECOUPLE_FULL_RADIUS_M: f64 = 0.5;
/// Distance from the reference from which the net's collective is used as
/// it is, m.
pub const DECOUPLE_NO_RADIUS_M: f64 = 1.0;
/// Height error and climb rate of the finite differences that identify
/// the law, m and m/s.
const IDENTIFY_STEP: f64 = 0.05;
/// Largest climb-rate error over which the net's own force range is
/// sampled, m/s.
const RANGE_SPEED_M_S: f64 = 2.0;
/// Samples per axis of the force-range grid.
const RANGE_NODES: usize = 5;

/// The vertical body force (N) the controller asks, level, at rest
/// horizontally and on its set-point horizontally, for height error `e_z`
/// (m, vehicle minus target) and climb rate `v_z` (m/s); `None` if the net
/// gave nothing usable.
pub type VerticalProbe<'a> = dyn FnMut(f64, f64) -> Option<f64> + 'a;

/// The net's vertical law about hover: `f = m (g + a_ref − k_p e_z −
/// k_d e_v)`, clamped to the forces the net itself asks within
/// [`DECOUPLE_NO_RADIUS_M`] and ±2 m/s. The gains are the net's; the hover
/// term is the weight itself, not what the net asks at no error (a few per
/// cent off for the shipped nets), so the decoupling also removes the
/// net's vertical bias.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct VerticalLaw {
    /// Position gain, 1/s² (`−∂a_z/∂e_z`).
    pub k_p: f64,
    /// Damping gain, 1/s (`−∂a_z/∂v_z`).
    pub k_d: f64,
    /// Vehicle mass, kg.
    pub mass: f64,
    /// Least vertical force the net asks over the grid, N.
    pub force_min: f64,
    /// Most vertical force the net asks over the grid, N.
    pub force_max: f64,
}

impl VerticalLaw {
    /// Identifies the law of the net behind `probe` for a vehicle of
    /// `mass` (kg) by central differences about zero error; `None` when
    /// the net does not climb for a height deficit, does not damp a climb,
    /// or never asks less or never more than the weight over the grid (no
    /// law to hold height with: the net's collective is flown).
    pub fn identify(probe: &mut VerticalProbe<'_>, mass: f64) -> Option<Self> {
        let h = IDENTIFY_STEP;
        let k_p = -(probe(h, 0.0)? - probe(-h, 0.0)?) / (2.0 * h) / mass;
        let k_d = -(probe(0.0, h)? - probe(0.0, -h)?) / (2.0 * h) / mass;
        if !(k_p.is_finite() && k_p > 0.0 && k_d.is_finite() && k_d > 0.0) {
            return None;
        }
        let (mut force_min, mut force_max) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..RANGE_NODES {
            for j in 0..RANGE_NODES {
                let s = |k: usize| 2.0 * k as f64 / (RANGE_NODES - 1) as f64 - 1.0;
                let f = probe(s(i) * DECOUPLE_NO_RADIUS_M, s(j) * RANGE_SPEED_M_S)?;
                force_min = force_min.min(f);
                force_max = force_max.max(f);
            }
        }
        let hover = mass * GRAVITY;
        (force_min.is_finite() && force_min < hover && force_max > hover).then_some(VerticalLaw {
            k_p,
            k_d,
            mass,
            force_min,
            force_max,
        })
    }

    /// The world vertical force the law asks, N, for height error `e_z`
    /// (m), climb-rate error `e_v` (m/s) and the reference's vertical
    /// acceleration `a_ref` (m/s²).
    pub fn force(&self, e_z: f64, e_v: f64, a_ref: f64) -> f64 {
        // max/min, not clamp: a hand-built law with crossed or NaN bounds
        // must not panic.
        (self.mass * (GRAVITY + a_ref - self.k_p * e_z - self.k_d * e_v))
            .max(self.force_min)
            .min(self.force_max)
    }

    /// How much of the decoupled collective is used, in [0, 1]: 1 up to
    /// [`DECOUPLE_FULL_TILT`] and [`DECOUPLE_FULL_RADIUS_M`], falling
    /// linearly (in the tilt's cosine and in the distance) to 0 at
    /// [`DECOUPLE_NO_TILT`] or [`DECOUPLE_NO_RADIUS_M`].
    pub fn weight(cos_tilt: f64, distance_m: f64) -> f64 {
        let (full, none) = (DECOUPLE_FULL_TILT.cos(), DECOUPLE_NO_TILT.cos());
        let tilt = ((cos_tilt - none) / (full - none)).clamp(0.0, 1.0);
        let near = ((DECOUPLE_NO_RADIUS_M - distance_m)
            / (DECOUPLE_NO_RADIUS_M - DECOUPLE_FULL_RADIUS_M))
            .clamp(0.0, 1.0);
        if tilt.is_nan() || near.is_nan() {
            return 0.0;
        }
        tilt * near
    }

    /// `wrench` (body FLU) with its collective replaced, by
    /// [`weight`](Self::weight), by the one whose world vertical force is
    /// [`force`](Self::force) at `attitude` (body → world ENU): the body
    /// `F_z` solving `r₃₁ F_x + r₃₂ F_y + r₃₃ F_z = f`. The horizontal body
    /// force and the torques are the net's.
    pub fn decouple(
        &self,
        wrench: &Wrench,
        attitude: &UnitQuaternion<f64>,
        error: &Vector3<f64>,
        e_v: f64,
        a_ref: f64,
    ) -> Wrench {
        let r = attitude.to_rotation_matrix();
        let r = r.matrix();
        let w = Self::weight(r[(2, 2)], error.norm());
        if w <= 0.0 {
            return *wrench;
        }
        let f = wrench.force();
        let collective =
            (self.force(error.z, e_v, a_ref) - r[(2, 0)] * f.x - r[(2, 1)] * f.y) / r[(2, 2)];
        let mut out = *wrench;
        out.0[2] = w * collective + (1.0 - w) * f.z;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector6;

    const MASS: f64 = 0.5;

    /// A net whose vertical law is linear with known gains, saturating at
    /// 0.2 and 2 g.
    fn linear_net(k_p: f64, k_d: f64) -> impl FnMut(f64, f64) -> Option<f64> {
        move |e, v| {
            Some(
                (MASS * (GRAVITY - k_p * e - k_d * v))
                    .clamp(0.2 * MASS * GRAVITY, 2.0 * MASS * GRAVITY),
            )
        }
    }

    #[test]
    fn identification_recovers_a_known_law() {
        let law = VerticalLaw::identify(&mut linear_net(9.0, 4.5), MASS).unwrap();
        assert!((law.k_p - 9.0).abs() < 1e-9, "{law:?}");
        assert!((law.k_d - 4.5).abs() < 1e-9, "{law:?}");
        // 1 m and 2 m/s of deficit saturate at 2 g; the same surplus at 0.2 g.
        assert!(
            (law.force_max - 2.0 * MASS * GRAVITY).abs() < 1e-9,
            "{law:?}"
        );
        assert!(
            (law.force_min - 0.2 * MASS * GRAVITY).abs() < 1e-9,
            "{law:?}"
        );
    }

    #[test]
    fn a_net_that_does_not_hold_height_has_no_law() {
        // Climbs when above its target: no law.
        assert!(VerticalLaw::identify(&mut linear_net(-9.0, 4.5), MASS).is_none());
        // No damping: no law.
        assert!(VerticalLaw::identify(&mut linear_net(9.0, 0.0), MASS).is_none());
        // A net that fails: no law.
        assert!(VerticalLaw::identify(&mut |_, _| None, MASS).is_none());
    }

    fn law() -> VerticalLaw {
        VerticalLaw::identify(&mut linear_net(9.0, 4.5), MASS).unwrap()
    }

    #[test]
    fn tilted_the_world_vertical_force_is_the_laws() {
        // Seeded tilts within 25° in every direction, headings over the
        // circle, small errors: (R F')_z equals the law's force to rounding,
        // and the horizontal force and torques are the net's.
        let mut rng = 0x2545f4914f6cdd1du64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..200 {
            let tilt = 25f64.to_radians() * next();
            let dir = std::f64::consts::TAU * next();
            let yaw = std::f64::consts::TAU * next();
            let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
                * UnitQuaternion::from_scaled_axis(Vector3::new(dir.cos(), dir.sin(), 0.0) * tilt);
            let net = Wrench(Vector6::new(
                next() - 0.5,
                next() - 0.5,
                MASS * GRAVITY * (0.8 + 0.4 * next()),
                0.01 * (next() - 0.5),
                0.01 * (next() - 0.5),
                0.001 * (next() - 0.5),
            ));
            let e = Vector3::new(
                0.2 * (next() - 0.5),
                0.2 * (next() - 0.5),
                0.1 * (next() - 0.5),
            );
            let (e_v, a_ref) = (0.4 * (next() - 0.5), next() - 0.5);
            let out = law().decouple(&net, &q, &e, e_v, a_ref);
            let world = q * out.force();
            let want = MASS * (GRAVITY + a_ref - 9.0 * e.z - 4.5 * e_v);
            assert!((world.z - want).abs() < 1e-9, "{} vs {want}", world.z);
            for k in [0, 1, 3, 4, 5] {
                assert_eq!(out.0[k], net.0[k], "component {k}");
            }
        }
    }

    #[test]
    fn far_away_or_steep_the_net_flies_its_own_collective() {
        let net = Wrench(Vector6::new(0.3, -0.2, 4.0, 0.0, 0.0, 0.0));
        let level = UnitQuaternion::identity();
        let steep = UnitQuaternion::from_scaled_axis(Vector3::x() * 41f64.to_radians());
        let near = Vector3::new(0.1, 0.0, 0.05);
        let far = Vector3::new(1.0, 0.0, 0.05);
        assert_eq!(law().decouple(&net, &steep, &near, 0.0, 0.0), net);
        assert_eq!(law().decouple(&net, &level, &far, 0.0, 0.0), net);
        assert_ne!(law().decouple(&net, &level, &near, 0.0, 0.0), net);
        // Half way out in distance and level: half of each.
        let half = Vector3::new(0.75, 0.0, 0.0);
        let out = law().decouple(&net, &level, &half, 0.0, 0.0);
        let full = MASS * (GRAVITY - 9.0 * 0.0);
        assert!(
            (out.0[2] - 0.5 * (full + 4.0)).abs() < 1e-12,
            "{}",
            out.0[2]
        );
        assert_eq!(VerticalLaw::weight(f64::NAN, 0.0), 0.0);
    }

    #[test]
    fn the_tilt_fades_it_out_linearly_in_the_cosine() {
        let (full, none) = (DECOUPLE_FULL_TILT.cos(), DECOUPLE_NO_TILT.cos());
        let mid = (0.5 * (full + none)).acos();
        let q = UnitQuaternion::from_scaled_axis(Vector3::y() * mid);
        let net = Wrench(Vector6::new(0.0, 0.0, 4.0, 0.0, 0.0, 0.0));
        let out = law().decouple(&net, &q, &Vector3::zeros(), 0.0, 0.0);
        let full_collective = MASS * GRAVITY / q.to_rotation_matrix().matrix()[(2, 2)];
        assert!(
            (out.0[2] - 0.5 * (full_collective + 4.0)).abs() < 1e-9,
            "{}",
            out.0[2]
        );
        assert!((VerticalLaw::weight(full, 0.0) - 1.0).abs() < 1e-12);
        assert_eq!(VerticalLaw::weight(none, 0.0), 0.0);
    }

    #[test]
    fn upside_down_or_with_absurd_errors_the_output_stays_finite() {
        let net = Wrench(Vector6::new(0.1, 0.2, 4.0, 0.01, 0.0, 0.0));
        let inverted = UnitQuaternion::from_scaled_axis(Vector3::x() * std::f64::consts::PI);
        assert_eq!(
            law().decouple(&net, &inverted, &Vector3::zeros(), 0.0, 0.0),
            net
        );
        let sideways = UnitQuaternion::from_scaled_axis(Vector3::x() * std::f64::consts::FRAC_PI_2);
        assert_eq!(
            law().decouple(&net, &sideways, &Vector3::zeros(), 0.0, 0.0),
            net
        );
        let level = UnitQuaternion::identity();
        for (e_v, a_ref) in [(1e300, 0.0), (-1e300, 0.0), (0.0, 1e300), (0.0, -1e300)] {
            let out = law().decouple(&net, &level, &Vector3::zeros(), e_v, a_ref);
            assert!(out.is_finite(), "{e_v} {a_ref}: {out:?}");
        }
        let huge = Vector3::new(1e300, 0.0, 0.0);
        assert_eq!(law().decouple(&net, &level, &huge, 0.0, 0.0), net);
    }

    #[test]
    fn a_law_with_crossed_bounds_does_not_panic() {
        let l = VerticalLaw {
            force_min: 5.0,
            force_max: 1.0,
            ..law()
        };
        assert!(l.force(0.0, 0.0, 0.0).is_finite());
        let l = VerticalLaw {
            force_min: f64::NAN,
            ..law()
        };
        assert!(l.force(0.0, 0.0, 0.0).is_finite());
    }

    #[test]
    fn a_clamped_force_is_what_the_level_collective_asks() {
        // 1 m below and sinking: the law saturates at the net's most.
        let net = Wrench(Vector6::new(0.0, 0.0, 4.0, 0.0, 0.0, 0.0));
        let level = UnitQuaternion::identity();
        let out = law().decouple(&net, &level, &Vector3::new(0.0, 0.0, -0.45), -3.0, 0.0);
        assert!((out.0[2] - law().force_max).abs() < 1e-12, "{}", out.0[2]);
    }

    #[test]
    fn the_force_never_leaves_the_nets_own_range() {
        let l = law();
        assert_eq!(l.force(-5.0, 0.0, 0.0), l.force_max);
        assert_eq!(l.force(5.0, 0.0, 0.0), l.force_min);
    }
}
