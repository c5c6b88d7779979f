//! What the vehicle is asked to follow: a fixed set-point or a trajectory,
//! as a pure function of time since offboard control began.

use std::f64::consts::TAU;
use std::fmt;
use std::str::FromStr;

use nalgebra::Vector3;

use super::preview::TrackingPreview;

/// The reference of one tick (ENU, local frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reference {
    /// Position, m.
    pub position: Vector3<f64>,
    /// Velocity, m/s (zero for a set-point: the observation then carries the
    /// plain velocity, as in training).
    pub velocity: Vector3<f64>,
    /// Acceleration to feed forward, m/s²: what the tracking preview asks
    /// for the trajectory's ([`Trajectory::at_with_preview`]; the step's
    /// optional feed-forward uses it).
    pub acceleration: Vector3<f64>,
    /// Heading to hold, rad, ENU (counter-clockwise from east: PX4's yaw 0,
    /// north, is π/2). A `heading` observation is taken relative to it;
    /// the daemon holds the heading the vehicle had when it took over.
    pub yaw: f64,
}

impl Reference {
    /// A fixed set-point, heading east (yaw 0).
    pub fn hold(position: Vector3<f64>) -> Self {
        Reference {
            position,
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            yaw: 0.0,
        }
    }

    /// The same reference with heading `yaw` (rad, ENU).
    pub fn with_yaw(self, yaw: f64) -> Self {
        Reference { yaw, ..self }
    }
}

/// Loop time of the Lissajous figure, s (paper §IV-C).
pub const LISSAJOUS_PERIOD_S: f64 = 5.5;
/// Half-width of the figure along x, m.
pub const LISSAJOUS_AMPLITUDE_X: f64 = 1.0;
/// Half-width along y, m (the figure runs twice as fast in y: a figure
/// eight).
pub const LISSAJOUS_AMPLITUDE_Y: f64 = 0.5;
/// Time the figure takes to come up to speed from rest by default, s
/// (`DaemonConfig::trajectory_ramp_s`; 0 starts it at full speed, as
/// before 2026-12-22). The figure's
/// own speed at its centre is 1.62 m/s: started at that speed, the
/// reference would leave a hovering vehicle with a step in velocity
/// (unbounded acceleration) that no airframe follows, and how far behind
/// it falls while saturated depends on how the figure's first stretch
/// falls on the rotor layout, i.e. on the heading. Over this time the
/// figure's clock runs up smoothly from standstill (`dτ/dt` a quintic
/// smoothstep: zero acceleration and jerk at the start), so the path is
/// the same figure, entered asking 2.9 m/s² at most (the figure's own
/// largest is 2.8 m/s²; both checked in the tests). Past it the figure
/// runs `LISSAJOUS_RAMP_S / 2` behind its unramped clock, with the period unchanged.
pub const LISSAJOUS_RAMP_S: f64 = 1.0;

/// A reference as a function of time.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Trajectory {
    /// Hold `centre`.
    Hover,
    /// The horizontal figure eight `x = A sin ωτ, y = B sin 2ωτ` around
    /// the centre, `ω = 2π / 5.5 s`, on the figure's clock `τ(t)`, which
    /// comes up to speed from rest over a ramp ([`LISSAJOUS_RAMP_S`] by
    /// default); 1.62 m/s through the centre.
    Lissajous,
}

/// Where a trajectory's own clock stands at a time since its start.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectoryClock {
    /// The trajectory's time, s: the phase a periodic trajectory is at.
    pub tau: f64,
    /// `dτ/dt`: 0 at rest, 1 once the trajectory is up to speed.
    pub rate: f64,
    /// `d²τ/dt²`, 1/s.
    pub rate_dot: f64,
}

impl Trajectory {
    /// Its period, s (`None`: not periodic; a hover does not move).
    pub const fn period_s(self) -> Option<f64> {
        match self {
            Trajectory::Hover => None,
            Trajectory::Lissajous => Some(LISSAJOUS_PERIOD_S),
        }
    }

    /// The CLI name.
    pub const fn name(self) -> &'static str {
        match self {
            Trajectory::Hover => "hover",
            Trajectory::Lissajous => "lissajous",
        }
    }

    /// The reference `t` seconds after the start, around `centre` (m, ENU),
    /// coming up to speed over `ramp_s` ([`Trajectory::clock`]).
    pub fn at(self, centre: &Vector3<f64>, t: f64, ramp_s: f64) -> Reference {
        match self {
            Trajectory::Hover => Reference::hold(*centre),
            Trajectory::Lissajous => {
                let w = TAU / LISSAJOUS_PERIOD_S;
                let (a, b) = (LISSAJOUS_AMPLITUDE_X, LISSAJOUS_AMPLITUDE_Y);
                let TrajectoryClock {
                    tau,
                    rate,
                    rate_dot,
                } = self.clock(t, ramp_s);
                let (sx, cx) = (w * tau).sin_cos();
                let (sy, cy) = (2.0 * w * tau).sin_cos();
                // d/dτ and d²/dτ² of the figure; then the chain rule.
                let d1 = Vector3::new(a * w * cx, 2.0 * b * w * cy, 0.0);
                let d2 = Vector3::new(-a * w * w * sx, -4.0 * b * w * w * sy, 0.0);
                Reference {
                    position: centre + Vector3::new(a * sx, b * sy, 0.0),
                    velocity: d1 * rate,
                    acceleration: d2 * (rate * rate) + d1 * rate_dot,
                    yaw: 0.0,
                }
            }
        }
    }
}

impl Trajectory {
    /// The trajectory's own clock `t` seconds after its start. A hover's
    /// is the time itself. The Lissajous figure's stands at 0 before the
    /// start; over the ramp `ramp_s = T` its rate follows the quintic
    /// smoothstep `10u³ − 15u⁴ + 6u⁵` of `u = t / T`, whose integral is
    /// `T (5u⁴/2 − 3u⁵ + u⁶)`, ending at `T/2`; then it runs at rate 1
    /// (from the start, with no ramp).
    pub fn clock(self, t: f64, ramp_s: f64) -> TrajectoryClock {
        let clock = |tau, rate, rate_dot| TrajectoryClock {
            tau,
            rate,
            rate_dot,
        };
        let ramp = ramp_s.max(0.0);
        match self {
            Trajectory::Hover => clock(t, 1.0, 0.0),
            Trajectory::Lissajous if ramp == 0.0 => clock(t.max(0.0), 1.0, 0.0),
            Trajectory::Lissajous if t <= 0.0 => clock(0.0, 0.0, 0.0),
            Trajectory::Lissajous if t < ramp => {
                let u = t / ramp;
                let (u2, u3) = (u * u, u * u * u);
                clock(
                    ramp * u2 * u2 * (2.5 - 3.0 * u + u2),
                    u3 * (10.0 - 15.0 * u + 6.0 * u2),
                    30.0 * u2 * (1.0 - u) * (1.0 - u) / ramp,
                )
            }
            Trajectory::Lissajous => clock(t - 0.5 * ramp, 1.0, 0.0),
        }
    }
}

impl Trajectory {
    /// [`Trajectory::at`], with the acceleration the feed-forward should
    /// ask for it (`preview` over the trajectory's acceleration, the
    /// vehicle holding heading `yaw`, rad ENU; the reference's own `yaw`
    /// is left to the caller).
    pub fn at_with_preview(
        self,
        centre: &Vector3<f64>,
        t: f64,
        ramp_s: f64,
        preview: &TrackingPreview,
        yaw: f64,
    ) -> Reference {
        let mut r = self.at(centre, t, ramp_s);
        if self != Trajectory::Hover {
            r.acceleration =
                preview.acceleration(|s| self.at(centre, s, ramp_s).acceleration, t, yaw);
        }
        r
    }
}

impl fmt::Display for Trajectory {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Trajectory {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "hover" => Ok(Trajectory::Hover),
            "lissajous" => Ok(Trajectory::Lissajous),
            _ => Err(format!(
                "unknown trajectory `{s}` (expected hover or lissajous)"
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const R: f64 = LISSAJOUS_RAMP_S;

    #[test]
    fn lissajous_velocity_and_acceleration_are_the_derivatives() {
        let c = Vector3::new(0.5, -1.0, 2.0);
        let h = 1e-6;
        for k in 0..50 {
            let t = k as f64 * 0.37;
            let fd = (Trajectory::Lissajous.at(&c, t + h, R).position
                - Trajectory::Lissajous.at(&c, t - h, R).position)
                / (2.0 * h);
            let v = Trajectory::Lissajous.at(&c, t, R).velocity;
            assert!((fd - v).norm() < 1e-6, "t = {t}: {fd} vs {v}");
            let fa = (Trajectory::Lissajous.at(&c, t + h, R).velocity
                - Trajectory::Lissajous.at(&c, t - h, R).velocity)
                / (2.0 * h);
            let a = Trajectory::Lissajous.at(&c, t, R).acceleration;
            assert!((fa - a).norm() < 1e-6, "t = {t}: {fa} vs {a}");
        }
    }

    #[test]
    fn lissajous_starts_at_rest_at_the_centre_and_closes_every_period_after_its_ramp() {
        let c = Vector3::new(1.0, 2.0, 3.0);
        let start = Trajectory::Lissajous.at(&c, 0.0, R);
        assert_eq!(start, Reference::hold(c));
        // Past the ramp the clock lags by half the ramp: at T/2 + P/4 the
        // figure is a quarter loop in, x at its extreme, y at the centre.
        let lag = LISSAJOUS_RAMP_S / 2.0;
        let q = Trajectory::Lissajous.at(&c, lag + LISSAJOUS_PERIOD_S / 4.0, R);
        assert!((q.position - (c + Vector3::new(1.0, 0.0, 0.0))).norm() < 1e-12);
        for k in 0..20 {
            let t = LISSAJOUS_RAMP_S + k as f64 * 0.29;
            let now = Trajectory::Lissajous.at(&c, t, R);
            let next = Trajectory::Lissajous.at(&c, t + LISSAJOUS_PERIOD_S, R);
            assert!((now.position - next.position).norm() < 1e-12, "t = {t}");
            assert!((now.velocity - next.velocity).norm() < 1e-12, "t = {t}");
            assert!((now.acceleration - next.acceleration).norm() < 1e-12);
        }
        // At full speed through the centre: √2 A ω = 1.62 m/s.
        let centre_pass = Trajectory::Lissajous.at(&c, lag + LISSAJOUS_PERIOD_S, R);
        assert!((centre_pass.position - c).norm() < 1e-12);
        let full = 2f64.sqrt() * LISSAJOUS_AMPLITUDE_X * TAU / LISSAJOUS_PERIOD_S;
        assert!((centre_pass.velocity.norm() - full).abs() < 1e-12);
    }

    #[test]
    fn the_lissajous_ramp_is_smooth_and_asks_a_flyable_acceleration() {
        let c = Vector3::zeros();
        // The ramp's end joins the figure's clock without a jump in
        // position, velocity or acceleration.
        let h = 1e-9;
        let before = Trajectory::Lissajous.at(&c, LISSAJOUS_RAMP_S - h, R);
        let after = Trajectory::Lissajous.at(&c, LISSAJOUS_RAMP_S + h, R);
        assert!((before.position - after.position).norm() < 1e-8);
        assert!((before.velocity - after.velocity).norm() < 1e-7);
        assert!((before.acceleration - after.acceleration).norm() < 1e-6);
        // Just after the start the speed grows as u³ and the acceleration
        // as u² (u = t / T): 1.6·10u³ m/s and 1.6·30u²/T m/s² at first.
        let early = Trajectory::Lissajous.at(&c, 1e-3 * LISSAJOUS_RAMP_S, R);
        assert!(early.velocity.norm() < 2e-8, "{}", early.velocity.norm());
        assert!(early.acceleration.norm() < 6e-5 / LISSAJOUS_RAMP_S);
        // The largest acceleration over a period and a ramp, sampled at
        // 1 kHz: the ramp's is what the constant's doc quotes.
        let largest = |from: f64, to: f64| {
            let n = ((to - from) * 1e3) as usize;
            (0..=n)
                .map(|i| {
                    let t = from + i as f64 * 1e-3;
                    Trajectory::Lissajous.at(&c, t, R).acceleration.norm()
                })
                .fold(0.0, f64::max)
        };
        let ramp = largest(0.0, LISSAJOUS_RAMP_S);
        let figure = largest(LISSAJOUS_RAMP_S, LISSAJOUS_RAMP_S + LISSAJOUS_PERIOD_S);
        assert!((2.85..2.95).contains(&ramp), "ramp {ramp}");
        // The figure's own, near where y turns (4 B ω² along y, A ω² sin
        // 45° along x; the x term moves the largest a little off it).
        let w2 = (TAU / LISSAJOUS_PERIOD_S).powi(2);
        let own =
            (4.0 * LISSAJOUS_AMPLITUDE_Y * w2).hypot(LISSAJOUS_AMPLITUDE_X * w2 / 2f64.sqrt());
        assert!(figure >= own && figure < 1.005 * own, "{figure} vs {own}");
    }

    #[test]
    fn with_no_ramp_the_lissajous_leaves_the_centre_at_full_speed() {
        let c = Vector3::new(1.0, 2.0, 3.0);
        let w = TAU / LISSAJOUS_PERIOD_S;
        for t in [0.0, 0.3, 2.0, 7.1] {
            let r = Trajectory::Lissajous.at(&c, t, 0.0);
            let x = LISSAJOUS_AMPLITUDE_X * (w * t).sin();
            let y = LISSAJOUS_AMPLITUDE_Y * (2.0 * w * t).sin();
            assert!((r.position - (c + Vector3::new(x, y, 0.0))).norm() < 1e-12);
            let vx = LISSAJOUS_AMPLITUDE_X * w * (w * t).cos();
            assert!((r.velocity.x - vx).abs() < 1e-12, "t = {t}");
        }
    }

    #[test]
    fn the_preview_changes_only_the_acceleration() {
        let c = Vector3::zeros();
        let lead = Vector3::new(0.25, 0.0, 0.1);
        let preview = TrackingPreview::lead(&lead);
        let r = Trajectory::Lissajous.at_with_preview(&c, 1.0, R, &preview, 0.0);
        let now = Trajectory::Lissajous.at(&c, 1.0, R);
        assert_eq!((r.position, r.velocity), (now.position, now.velocity));
        assert_eq!(
            r.acceleration.x,
            Trajectory::Lissajous.at(&c, 1.25, R).acceleration.x
        );
        assert_eq!(r.acceleration.y, now.acceleration.y);
        let hover = Trajectory::Hover.at_with_preview(&c, 1.0, R, &preview, 0.0);
        assert_eq!(hover, Trajectory::Hover.at(&c, 1.0, R));
    }

    #[test]
    fn hover_is_the_centre_at_rest_and_names_round_trip() {
        let c = Vector3::new(1.0, 2.0, 3.0);
        assert_eq!(Trajectory::Hover.at(&c, 7.0, R), Reference::hold(c));
        for t in [Trajectory::Hover, Trajectory::Lissajous] {
            assert_eq!(t.name().parse::<Trajectory>().unwrap(), t);
        }
        assert!(
            "circle"
                .parse::<Trajectory>()
                .unwrap_err()
                .contains("circle")
        );
    }
}
