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

/// A reference as a function of time.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Trajectory {
    /// Hold `centre`.
    Hover,
    /// The horizontal figure eight `x = A sin ωt, y = B sin 2ωt` around the
    /// centre, `ω = 2π / 5.5 s`; peak speed 1.14 m/s.
    Lissajous,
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

    /// The reference `t` seconds after the start, around `centre` (m, ENU).
    pub fn at(self, centre: &Vector3<f64>, t: f64) -> Reference {
        match self {
            Trajectory::Hover => Reference::hold(*centre),
            Trajectory::Lissajous => {
                let w = TAU / LISSAJOUS_PERIOD_S;
                let (a, b) = (LISSAJOUS_AMPLITUDE_X, LISSAJOUS_AMPLITUDE_Y);
                Reference {
                    position: centre
                        + Vector3::new(a * (w * t).sin(), b * (2.0 * w * t).sin(), 0.0),
                    velocity: Vector3::new(
                        a * w * (w * t).cos(),
                        2.0 * b * w * (2.0 * w * t).cos(),
                        0.0,
                    ),
                    acceleration: Vector3::new(
                        -a * w * w * (w * t).sin(),
                        -4.0 * b * w * w * (2.0 * w * t).sin(),
                        0.0,
                    ),
                    yaw: 0.0,
                }
            }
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
        preview: &TrackingPreview,
        yaw: f64,
    ) -> Reference {
        let mut r = self.at(centre, t);
        if self != Trajectory::Hover {
            r.acceleration = preview.acceleration(|s| self.at(centre, s).acceleration, t, yaw);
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

    #[test]
    fn lissajous_velocity_and_acceleration_are_the_derivatives() {
        let c = Vector3::new(0.5, -1.0, 2.0);
        let h = 1e-6;
        for k in 0..50 {
            let t = k as f64 * 0.37;
            let fd = (Trajectory::Lissajous.at(&c, t + h).position
                - Trajectory::Lissajous.at(&c, t - h).position)
                / (2.0 * h);
            let v = Trajectory::Lissajous.at(&c, t).velocity;
            assert!((fd - v).norm() < 1e-6, "t = {t}: {fd} vs {v}");
            let fa = (Trajectory::Lissajous.at(&c, t + h).velocity
                - Trajectory::Lissajous.at(&c, t - h).velocity)
                / (2.0 * h);
            let a = Trajectory::Lissajous.at(&c, t).acceleration;
            assert!((fa - a).norm() < 1e-6, "t = {t}: {fa} vs {a}");
        }
    }

    #[test]
    fn lissajous_closes_after_one_period_and_starts_at_the_centre() {
        let c = Vector3::new(1.0, 2.0, 3.0);
        let start = Trajectory::Lissajous.at(&c, 0.0);
        assert!((start.position - c).norm() < 1e-12);
        let end = Trajectory::Lissajous.at(&c, LISSAJOUS_PERIOD_S);
        assert!((end.position - c).norm() < 1e-12);
        assert!((end.velocity - start.velocity).norm() < 1e-12);
        // A quarter loop in: x at its extreme, y back at the centre.
        let q = Trajectory::Lissajous.at(&c, LISSAJOUS_PERIOD_S / 4.0);
        assert!((q.position - (c + Vector3::new(1.0, 0.0, 0.0))).norm() < 1e-12);
    }

    #[test]
    fn the_preview_changes_only_the_acceleration() {
        let c = Vector3::zeros();
        let lead = Vector3::new(0.25, 0.0, 0.1);
        let preview = TrackingPreview::lead(&lead);
        let r = Trajectory::Lissajous.at_with_preview(&c, 1.0, &preview, 0.0);
        let now = Trajectory::Lissajous.at(&c, 1.0);
        assert_eq!((r.position, r.velocity), (now.position, now.velocity));
        assert_eq!(
            r.acceleration.x,
            Trajectory::Lissajous.at(&c, 1.25).acceleration.x
        );
        assert_eq!(r.acceleration.y, now.acceleration.y);
        let hover = Trajectory::Hover.at_with_preview(&c, 1.0, &preview, 0.0);
        assert_eq!(hover, Trajectory::Hover.at(&c, 1.0));
    }

    #[test]
    fn hover_is_the_centre_at_rest_and_names_round_trip() {
        let c = Vector3::new(1.0, 2.0, 3.0);
        assert_eq!(Trajectory::Hover.at(&c, 7.0), Reference::hold(c));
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
