//! The acceleration feed-forward: what the controller net does with a
//! position error, identified from the net itself at start-up, and the
//! set-point shift that makes it deliver a trajectory's acceleration.
//!
//! A feed-forward policy asked to follow a moving reference lags it: it
//! only accelerates once it is off. Knowing the net's quasi-static answer
//! to a position error `e` (the tilt at which it stops turning, and the
//! acceleration it then commands), the step shows the net the error `e*`
//! whose answer is the reference's acceleration. Nets do not answer one
//! axis at a time: a horizontal error also changes the collective (the
//! shipped ones ask ±1–3 m/s² vertically for 0.5 m horizontally), so a
//! per-axis gain lets a horizontal manoeuvre leak into height. The map here
//! is the net's answer over a grid of horizontal errors, every axis of it,
//! and the shift inverts it.

use nalgebra::{UnitQuaternion, Vector2, Vector3};

use crate::airframe::GRAVITY;
use crate::wrench::Wrench;

/// Position offset used to identify the policy's gain, m.
pub const IDENTIFY_STEP_M: f64 = 0.05;
/// Largest tilt searched when identifying the horizontal answer, rad.
const MAX_IDENTIFY_TILT: f64 = 0.6;
/// Gains below this (1/s²) count as not identified.
const MIN_POSITION_GAIN: f64 = 0.1;
/// Half-width of the grid of horizontal errors the map covers, m.
pub const MAP_HALF_WIDTH_M: f64 = 1.0;
/// Grid nodes per side (0.1 m apart).
const MAP_NODES: usize = 21;
/// Newton iterations per grid node (quasi-static tilt) and per shift.
const TILT_ITERATIONS: usize = 30;
const SHIFT_ITERATIONS: usize = 4;

/// The wrench the controller asks for at position error `pe` (vehicle
/// minus target, heading frame), attitude `q` and body rates `w`, at rest.
pub type PolicyProbe<'a> =
    dyn FnMut(Vector3<f64>, UnitQuaternion<f64>, Vector3<f64>) -> Option<Wrench> + 'a;

/// The net's quasi-static acceleration over a grid of horizontal position
/// errors (heading frame: forward, left), with its per-axis gains and lags.
#[derive(Clone, Debug)]
pub struct FeedForward {
    /// −∂a/∂e per axis at hover, 1/s² (infinite where not identified).
    gain: Vector3<f64>,
    /// Lead per axis, s (horizontal: the tilt lag; vertical: motor lag).
    lead: Vector3<f64>,
    /// Quasi-static acceleration (forward, left, up), m/s², at grid node
    /// `i + MAP_NODES·j` (error forward `x_i`, left `y_j`); NaN where no
    /// quasi-static tilt was found. Empty when the horizontal gains are
    /// not identified.
    map: Vec<Vector3<f64>>,
    /// The heading the net settles at relative to its reference, rad.
    heading_offset: f64,
}

/// Tilt (scaled axis, about body x and y) as a rotation.
fn tilt(t: Vector2<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(Vector3::new(t.x, t.y, 0.0))
}

/// The quasi-static answer to position error `e`: the tilt at which the
/// commanded torques about both horizontal body axes vanish (Newton with a
/// finite-difference Jacobian from `guess`), and the acceleration the
/// commanded force gives there, m/s² (gravity included). `None` when there
/// is no such tilt within [`MAX_IDENTIFY_TILT`].
fn quasi_static(
    probe: &mut PolicyProbe<'_>,
    mass: f64,
    e: Vector3<f64>,
    guess: Vector2<f64>,
) -> Option<(Vector2<f64>, Vector3<f64>)> {
    let z = Vector3::zeros();
    let mut residual = |t: Vector2<f64>| -> Option<Vector2<f64>> {
        let w = probe(e, tilt(t), z)?;
        Some(Vector2::new(w.torque().x, w.torque().y))
    };
    let h = 1e-3;
    let mut t = guess;
    let mut converged = false;
    for _ in 0..TILT_ITERATIONS {
        let r = residual(t)?;
        let jx = (residual(t + Vector2::new(h, 0.0))? - r) / h;
        let jy = (residual(t + Vector2::new(0.0, h))? - r) / h;
        let j = nalgebra::Matrix2::from_columns(&[jx, jy]);
        let dt = j.lu().solve(&-r)?;
        // Damped: at most 0.1 rad a step.
        let dt = dt * (0.1 / dt.norm()).min(1.0);
        t += dt;
        if t.norm().is_nan() || t.norm() >= MAX_IDENTIFY_TILT {
            return None;
        }
        if dt.norm() < 1e-7 {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    let w = probe(e, tilt(t), z)?;
    let a = tilt(t) * w.force() / mass - Vector3::z() * GRAVITY;
    a.iter().all(|x| x.is_finite()).then_some((t, a))
}

impl FeedForward {
    /// No feed-forward identified (gains infinite: no shift).
    pub fn none() -> Self {
        FeedForward {
            gain: Vector3::repeat(f64::INFINITY),
            lead: Vector3::zeros(),
            map: Vec::new(),
            heading_offset: 0.0,
        }
    }

    /// Identifies the feed-forward of the policy behind `probe` for a
    /// vehicle of `mass` (kg), `inertia` (kg·m², body) and mean motor time
    /// constant `motor_tau` (s).
    pub fn identify(
        probe: &mut PolicyProbe<'_>,
        mass: f64,
        inertia: &nalgebra::Matrix3<f64>,
        motor_tau: f64,
    ) -> Self {
        let yaw = heading_offset(probe);
        let gain = position_gain(probe, mass);
        let lag = tilt_lag(probe, inertia, motor_tau);
        let lead = Vector3::new(
            if lag[0].is_finite() {
                lag[0]
            } else {
                motor_tau
            },
            if lag[1].is_finite() {
                lag[1]
            } else {
                motor_tau
            },
            motor_tau,
        );
        let map = if gain.x.is_finite() && gain.y.is_finite() {
            quasi_static_map(probe, mass)
        } else {
            Vec::new()
        };
        FeedForward {
            gain,
            lead,
            map,
            heading_offset: yaw,
        }
    }

    /// The heading, relative to the one it is told to hold, at which the
    /// net at rest on its set-point commands no yaw torque, rad.
    pub fn heading_offset(&self) -> f64 {
        self.heading_offset
    }

    /// The per-axis position gain, 1/s².
    pub fn gain(&self) -> Vector3<f64> {
        self.gain
    }

    /// The per-axis lead, s.
    pub fn lead(&self) -> Vector3<f64> {
        self.lead
    }

    /// Whether the quasi-static map was identified (otherwise the shift
    /// is per axis, `a / k`).
    pub fn has_map(&self) -> bool {
        !self.map.is_empty() && self.origin().iter().all(|x| x.is_finite())
    }

    /// The quasi-static acceleration at horizontal error `e` (forward,
    /// left, m), bilinear between grid nodes, with its Jacobian in `e`;
    /// `None` outside the grid or next to a node without an answer.
    fn map_at(&self, e: Vector2<f64>) -> Option<(Vector3<f64>, nalgebra::Matrix3x2<f64>)> {
        if !self.has_map() {
            return None;
        }
        let step = 2.0 * MAP_HALF_WIDTH_M / (MAP_NODES - 1) as f64;
        let u = (e + Vector2::repeat(MAP_HALF_WIDTH_M)) / step;
        if !(u.x >= 0.0
            && u.y >= 0.0
            && u.x <= (MAP_NODES - 1) as f64
            && u.y <= (MAP_NODES - 1) as f64)
        {
            return None;
        }
        let i = (u.x.floor() as usize).min(MAP_NODES - 2);
        let j = (u.y.floor() as usize).min(MAP_NODES - 2);
        let (fx, fy) = (u.x - i as f64, u.y - j as f64);
        let node = |a: usize, b: usize| self.map[a + MAP_NODES * b];
        let (a00, a10, a01, a11) = (
            node(i, j),
            node(i + 1, j),
            node(i, j + 1),
            node(i + 1, j + 1),
        );
        let a = a00 * (1.0 - fx) * (1.0 - fy)
            + a10 * fx * (1.0 - fy)
            + a01 * (1.0 - fx) * fy
            + a11 * fx * fy;
        if !a.iter().all(|x| x.is_finite()) {
            return None;
        }
        let dx = ((a10 - a00) * (1.0 - fy) + (a11 - a01) * fy) / step;
        let dy = ((a01 - a00) * (1.0 - fx) + (a11 - a10) * fx) / step;
        Some((a, nalgebra::Matrix3x2::from_columns(&[dx, dy])))
    }

    /// The error the net should be shown (vehicle minus target, same frame
    /// as the gains: heading frame, or world for a world observation), m,
    /// for it to command acceleration `a` (m/s²) on the reference: the
    /// horizontal error whose quasi-static answer differs from the one at
    /// no error by `a`'s horizontal part
    /// (Newton on the map from the per-axis guess), and the vertical error
    /// that cancels what that horizontal error does to the collective.
    /// Where the map does not reach, per axis: `−a / k`.
    pub fn error_for(&self, a: &Vector3<f64>) -> Vector3<f64> {
        let linear = -a.component_div(&self.gain);
        let mut e = linear.xy();
        for _ in 0..SHIFT_ITERATIONS {
            let Some((q, jac)) = self.map_at(e) else {
                return linear;
            };
            let horizontal = jac.fixed_rows::<2>(0).into_owned();
            let Some(de) = horizontal
                .lu()
                .solve(&(a.xy() + self.origin().xy() - q.xy()))
            else {
                return linear;
            };
            e += de;
        }
        if self.map_at(e).is_none() {
            return linear;
        }
        Vector3::new(e.x, e.y, linear.z)
    }

    /// What the net's collective does with a horizontal error `e`
    /// (forward, left, m, as the net sees it): the vertical error that
    /// cancels the change `Δa_z` of its quasi-static answer from the one at
    /// no error, m (`Δa_z / k_z`: shown that much more height error, the
    /// net asks `Δa_z` less). `None` where the map does not reach.
    pub fn vertical_cancel(&self, e: Vector2<f64>) -> Option<f64> {
        if !self.gain.z.is_finite() {
            return None;
        }
        let (a, _) = self.map_at(e)?;
        Some((a.z - self.origin().z) / self.gain.z)
    }

    /// The answer to no error at all (the grid's centre): what the net
    /// asks at rest on its set-point. Both the shift and the vertical
    /// cancel work on answers relative to it, so with no acceleration to
    /// feed forward and no horizontal error nothing moves: a net whose
    /// noise-free resting command is off (quad_x_constrained asks 144 %
    /// of the hover thrust there) hovers as it was trained to.
    fn origin(&self) -> Vector3<f64> {
        let c = MAP_NODES / 2;
        self.map[c + MAP_NODES * c]
    }
}

/// The quasi-static answers over the grid, each node's Newton started from
/// its neighbour towards the centre (continuation from the hover tilt).
fn quasi_static_map(probe: &mut PolicyProbe<'_>, mass: f64) -> Vec<Vector3<f64>> {
    let c = MAP_NODES / 2;
    let step = 2.0 * MAP_HALF_WIDTH_M / (MAP_NODES - 1) as f64;
    let mut map = vec![Vector3::repeat(f64::NAN); MAP_NODES * MAP_NODES];
    let mut tilts = vec![None::<Vector2<f64>>; MAP_NODES * MAP_NODES];
    // Rings of growing Chebyshev distance from the centre: every node's
    // inner neighbour is solved before it.
    for ring in 0..=c {
        for j in c - ring..=c + ring {
            for i in c - ring..=c + ring {
                if i.abs_diff(c).max(j.abs_diff(c)) != ring {
                    continue;
                }
                let inner = |k: usize| match k.cmp(&c) {
                    std::cmp::Ordering::Less => k + 1,
                    std::cmp::Ordering::Greater => k - 1,
                    std::cmp::Ordering::Equal => k,
                };
                let guess = tilts[inner(i) + MAP_NODES * inner(j)].unwrap_or_else(Vector2::zeros);
                let e = Vector3::new(
                    (i as f64 - c as f64) * step,
                    (j as f64 - c as f64) * step,
                    0.0,
                );
                if let Some((t, a)) = quasi_static(probe, mass, e, guess) {
                    tilts[i + MAP_NODES * j] = Some(t);
                    map[i + MAP_NODES * j] = a;
                }
            }
        }
    }
    map
}

/// The heading offset (rad, within ±90°) nearest zero at which the net,
/// level and at rest on its set-point, commands no yaw torque and turns
/// back towards it on either side; 0 if there is none.
fn heading_offset(probe: &mut PolicyProbe<'_>) -> f64 {
    let z = Vector3::zeros();
    let mut yaw_torque = |psi: f64| -> Option<f64> {
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), psi);
        Some(probe(z, turn, z)?.torque().z)
    };
    let step = 2f64.to_radians();
    // Intervals of 2° outwards from 0, alternating sides.
    for k in 0..45 {
        for side in [1.0, -1.0] {
            let (a, b) = (side * k as f64 * step, side * (k + 1) as f64 * step);
            let (mut lo, mut hi) = (a.min(b), a.max(b));
            // Stable: the torque falls through zero as the heading grows.
            match (yaw_torque(lo), yaw_torque(hi)) {
                (Some(f_lo), Some(f_hi)) if f_lo > 0.0 && f_hi <= 0.0 => {}
                _ => continue,
            }
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                match yaw_torque(mid) {
                    Some(f) if f > 0.0 => lo = mid,
                    Some(_) => hi = mid,
                    None => break,
                }
            }
            return 0.5 * (lo + hi);
        }
    }
    0.0
}

/// −∂a/∂p_e of the policy at hover, heading east (so per heading-frame
/// axis: forward, left, up), 1/s², by central differences of
/// ±[`IDENTIFY_STEP_M`]. Vertically the commanded force is read directly
/// (level, at rest); horizontally the quasi-static answer along the axis.
fn position_gain(probe: &mut PolicyProbe<'_>, mass: f64) -> Vector3<f64> {
    let mut accel = |k: usize, pe: f64| -> Option<f64> {
        let e = Vector3::ith(k, pe);
        if k == 2 {
            let w = probe(e, UnitQuaternion::identity(), Vector3::zeros())?;
            return Some(w.force().z / mass - GRAVITY);
        }
        Some(quasi_static(probe, mass, e, Vector2::zeros())?.1[k])
    };
    let mut gain = Vector3::repeat(f64::INFINITY);
    for k in 0..3 {
        if let (Some(plus), Some(minus)) = (accel(k, IDENTIFY_STEP_M), accel(k, -IDENTIFY_STEP_M)) {
            let gk = -(plus - minus) / (2.0 * IDENTIFY_STEP_M);
            if gk.is_finite() && gk > MIN_POSITION_GAIN {
                gain[k] = gk;
            }
        }
    }
    gain
}

/// The lag from a commanded acceleration to the tilt that delivers it,
/// per horizontal axis (x, y), s: the policy's attitude loop
/// `θ̈ = −k_θ θ − k_ω θ̇` (gains from the controller net by central
/// differences at hover, over the inertia about the tilt axis) lags a
/// slowly moving tilt command by `k_ω / k_θ`; the motors add their time
/// constant.
fn tilt_lag(
    probe: &mut PolicyProbe<'_>,
    inertia: &nalgebra::Matrix3<f64>,
    motor_tau: f64,
) -> [f64; 2] {
    let z = Vector3::zeros();
    let mut torque = |q: UnitQuaternion<f64>, w: Vector3<f64>, u: &Vector3<f64>| {
        Some(probe(z, q, w)?.torque().dot(u))
    };
    let h = 0.02;
    let mut lag = [f64::NAN; 2];
    for k in 0..2 {
        let u = Vector3::z().cross(&Vector3::ith(k, 1.0));
        let j = (inertia * u).dot(&u);
        let tilt = |t: f64| UnitQuaternion::from_scaled_axis(u * t);
        let kt = match (torque(tilt(h), z, &u), torque(tilt(-h), z, &u)) {
            (Some(a), Some(b)) => -(a - b) / (2.0 * h) / j,
            _ => continue,
        };
        let kw = match (
            torque(UnitQuaternion::identity(), u * h, &u),
            torque(UnitQuaternion::identity(), -u * h, &u),
        ) {
            (Some(a), Some(b)) => -(a - b) / (2.0 * h) / j,
            _ => continue,
        };
        if kt > 0.0 && kw > 0.0 {
            lag[k] = kw / kt + motor_tau;
        }
    }
    lag
}
