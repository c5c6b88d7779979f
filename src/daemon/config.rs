//! The daemon's settings: `params/daemon.toml`, overridden by command-line
//! flags. Every duration names its unit.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::envelope::Envelope;
use super::reference::{LISSAJOUS_RAMP_S, Trajectory};
use super::step::{IntegralAction, StepSettings};

/// Settings of one `wrenchpilot run`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// Airframe file.
    pub airframe: Option<PathBuf>,
    /// Model bundle directory.
    pub models: Option<PathBuf>,
    /// Link address (`udpin:…`, `udpout:…`, `serial:…`; `xrce-udp:…`,
    /// `xrce-serial:…`).
    pub link: Option<String>,
    /// Control rate, Hz: the ODOMETRY rate requested and the period the
    /// deadline and staleness are measured in.
    pub rate_hz: f64,
    /// Set-point, m, ENU local frame; `None` holds the position at which
    /// offboard control began.
    #[serde(deserialize_with = "crate::exact_array::exact_opt")]
    pub setpoint: Option<[f64; 3]>,
    /// `hover` or `lissajous` (around the set-point).
    pub trajectory: Trajectory,
    /// Record every tick to this MCAP file.
    pub record: Option<PathBuf>,
    /// Fly for this long in offboard, s, then hand back; `None` = until
    /// SIGINT/SIGTERM.
    pub duration_s: Option<f64>,
    /// Our MAVLink system id.
    pub system_id: u8,
    /// Our MAVLink component id (191: MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// Only lock onto this vehicle system id.
    pub vehicle_system_id: Option<u8>,
    /// Only lock onto a vehicle at this UDP address.
    pub vehicle_address: Option<SocketAddr>,
    /// Failsafe when no state arrived for this many control periods.
    pub stale_periods: f64,
    /// Failsafe when the vehicle's heartbeat is older than this, s.
    pub link_timeout_s: f64,
    /// A tick is late when state-received → setpoint-sent exceeds this, µs
    /// (default: one control period).
    pub deadline_us: Option<f64>,
    /// Failsafe after this many late ticks in a row.
    pub deadline_misses: u32,
    /// Give up on the vehicle if no heartbeat arrives within this, s.
    pub wait_vehicle_s: f64,
    /// Resend an unacknowledged command after this, ms.
    pub command_timeout_ms: u64,
    /// Attempts per command before giving up.
    pub command_attempts: u32,
    /// Stream setpoints this long before asking for offboard, ms (PX4
    /// refuses offboard without a setpoint stream).
    pub prestream_ms: u64,
    /// Who puts the vehicle into offboard: `operator` (the default: the
    /// daemon streams setpoints and takes control only when the pilot or
    /// ground station switches an armed vehicle into offboard; it never
    /// arms and never switches modes to take control) or `auto` (the
    /// daemon arms, with `arm`, and switches to offboard itself: for SITL).
    pub engage: Engage,
    /// With `engage = "auto"` only: arm the vehicle if it is disarmed.
    pub arm: bool,
    /// Acceleration feed-forward on trajectories: the observation's position
    /// error is taken against `p_ref + a_ref / k_p`, with `k_p` the policy's
    /// position gain identified at start-up (see `ControlStep`).
    pub feedforward: bool,
    /// With the feed-forward: the acceleration it asks on a trajectory is
    /// the trajectory's through the tracking preview, a filter designed at
    /// start-up from the closed loop's own response (see
    /// `TrackingPreview`); off, each axis's acceleration is taken its tilt
    /// lag ahead (the feed-forward before 2026-12-22).
    pub tracking_preview: bool,
    /// With the tracking preview, on a periodic trajectory (`lissajous`):
    /// add the correction learnt at start-up by flying the trajectory on
    /// the daemon's model of the vehicle (see `PeriodicCorrection`; 1.1–1.8
    /// s more to start and to validate a swap on a 2-core x86 machine).
    pub periodic_correction: bool,
    /// Height decoupled from horizontal manoeuvres: near the reference
    /// (within 0.5 m, fading out by 1 m) and near level (25°, out by 40°)
    /// the collective is set so that the world vertical force is the one
    /// the net's vertical law asks (its gains identified at start-up,
    /// about the weight: see `VerticalLaw`); the net's horizontal force
    /// and torques are kept.
    pub height_decoupling: bool,
    /// The latency between the state the vehicle estimated and the thrust
    /// that answers it, ms (state age, link, autopilot, ESCs; 0: not
    /// compensated): the net is shown the state predicted this far ahead
    /// under the commands already sent (see `LatencyCompensation`).
    pub latency_compensation_ms: f64,
    /// Integral action on the position error, 1/s (0: off; see
    /// `IntegralAction`).
    pub integral_gain: f64,
    /// Largest offset the integral action applies per axis, m.
    pub integral_limit_m: f64,
    /// Position error below which the integral action integrates, m.
    pub integral_radius_m: f64,
    /// With the periodic correction (whose mean term carries the net's
    /// own offset from the start), the integral action integrates nothing
    /// during the trajectory's first period: the start from rest is a
    /// transient (0.1–0.5 m when the Lissajous starts at full speed) that
    /// is inside the radius from about 1 s on, and the offset it would
    /// wind up lasts the action's time constant into the figure (see
    /// [`DaemonConfig::integral_held_at`]).
    pub integral_waits_first_period: bool,
    /// Time a trajectory takes to come up to speed from hover, s
    /// (`Trajectory::clock`; 0 starts the Lissajous at its full 1.6 m/s,
    /// as the daemon did before 2026-12-22).
    pub trajectory_ramp_s: f64,
    /// Substitute the QP for the allocation net on every tick (to measure
    /// the fallback).
    pub force_qp: bool,
    /// Flight envelope: failsafe when the vehicle is farther than this from
    /// the reference, m.
    pub max_position_error_m: f64,
    /// Flight envelope: failsafe above this speed, m/s.
    pub max_speed_m_s: f64,
    /// Flight envelope: failsafe above this body rate (norm), rad/s.
    pub max_body_rate_rad_s: f64,
    /// A set-point farther than this from the vehicle when control would
    /// begin is refused, m (the controller was trained from at most
    /// √3·2 m away).
    pub max_setpoint_distance_m: f64,
    /// Failsafe when the guard replaced the allocation net on more than
    /// this fraction of a second's ticks (a net that no longer allocates).
    pub max_fallback_fraction: f64,
    /// MAVLink 2 signing key file (PX4's 40-byte `mavlink-signing-key.bin`,
    /// the bare 32 bytes, or 64 hex digits; mode 0600). Set: every frame
    /// sent is signed and every frame received must be signed with it.
    pub signing_key: Option<PathBuf>,
    /// Where the signing timestamp is reserved across restarts (default:
    /// the key file's path with `.timestamp` appended).
    pub signing_timestamp: Option<PathBuf>,
    /// The link id our signed frames carry.
    pub signing_link_id: u8,
    /// uXRCE-DDS: fly only the PX4 whose topics are under this namespace
    /// (its `uxrce_dds_client -n NS`, or main's `UXRCE_DDS_NS_IDX` as
    /// `uav_N`: topics `rt/NS/fmu/…`); topics of any other namespace are
    /// refused and counted. Unset: whatever namespace PX4 uses.
    pub xrce_namespace: Option<String>,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        DaemonConfig {
            airframe: None,
            models: None,
            link: None,
            rate_hz: 250.0,
            setpoint: None,
            trajectory: Trajectory::Hover,
            record: None,
            duration_s: None,
            system_id: 1,
            component_id: 191,
            vehicle_system_id: None,
            vehicle_address: None,
            stale_periods: 10.0,
            link_timeout_s: 3.0,
            deadline_us: None,
            deadline_misses: 3,
            wait_vehicle_s: 10.0,
            command_timeout_ms: 300,
            command_attempts: 5,
            prestream_ms: 200,
            engage: Engage::Operator,
            arm: true,
            feedforward: true,
            tracking_preview: true,
            periodic_correction: true,
            height_decoupling: true,
            latency_compensation_ms: 0.0,
            integral_gain: DEFAULT_INTEGRAL.gain,
            integral_limit_m: DEFAULT_INTEGRAL.limit_m,
            integral_radius_m: DEFAULT_INTEGRAL.radius_m,
            integral_waits_first_period: true,
            trajectory_ramp_s: LISSAJOUS_RAMP_S,
            force_qp: false,
            max_position_error_m: 5.0,
            max_speed_m_s: 15.0,
            max_body_rate_rad_s: 35.0,
            max_setpoint_distance_m: 3.0,
            max_fallback_fraction: 0.5,
            signing_key: None,
            signing_timestamp: None,
            signing_link_id: 1,
            xrce_namespace: None,
        }
    }
}

/// Who engages offboard control (see [`DaemonConfig::engage`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Engage {
    /// The pilot or ground station switches the armed vehicle into
    /// offboard; the daemon follows (and after the pilot switches out,
    /// waits for the next switch in).
    #[default]
    Operator,
    /// The daemon arms (if `arm`) and requests offboard itself.
    Auto,
}

impl Engage {
    /// `operator` or `auto`.
    pub fn name(self) -> &'static str {
        match self {
            Engage::Operator => "operator",
            Engage::Auto => "auto",
        }
    }
}

impl std::str::FromStr for Engage {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "operator" => Ok(Engage::Operator),
            "auto" => Ok(Engage::Auto),
            other => Err(format!(
                "unknown engagement `{other}` (expected operator or auto)"
            )),
        }
    }
}

/// The integral action's defaults: a 2 s time constant, at most 20 cm, only
/// within 30 cm of the reference.
pub const DEFAULT_INTEGRAL: IntegralAction = IntegralAction {
    gain: 0.5,
    limit_m: 0.2,
    radius_m: 0.3,
};

impl DaemonConfig {
    /// The flight envelope these settings ask for.
    pub fn envelope(&self) -> Envelope {
        Envelope {
            max_position_error_m: self.max_position_error_m,
            max_speed_m_s: self.max_speed_m_s,
            max_body_rate_rad_s: self.max_body_rate_rad_s,
        }
    }

    /// Whether the integral action holds its offset (integrates nothing)
    /// `t` s after offboard control began: during the first period of a
    /// periodic trajectory, with `integral_waits_first_period` and the
    /// periodic correction wanted (a function of the settings alone, so a
    /// replay knows it; should the correction fail to learn, the first
    /// period is flown without either).
    pub fn integral_held_at(&self, t: f64) -> bool {
        self.integral_waits_first_period
            && self.wants_periodic_correction()
            && self
                .trajectory
                .period_s()
                .is_some_and(|p| (0.0..p).contains(&t))
    }

    /// Whether a step flown with these settings wants the periodic
    /// correction learnt (`ControlStep::learn_periodic_correction`; see
    /// `validate_bundle_for`).
    pub fn wants_periodic_correction(&self) -> bool {
        self.feedforward
            && self.tracking_preview
            && self.periodic_correction
            && self.trajectory.period_s().is_some()
    }

    /// What these settings choose about the control step.
    pub fn step_settings(&self) -> StepSettings {
        StepSettings {
            feedforward: self.feedforward,
            height_decoupling: self.height_decoupling,
            integral: self.integral(),
            force_qp: self.force_qp,
            latency_s: self.latency_compensation_ms * 1e-3,
        }
    }

    /// The integral action these settings ask for.
    pub fn integral(&self) -> IntegralAction {
        IntegralAction {
            gain: self.integral_gain,
            limit_m: self.integral_limit_m,
            radius_m: self.integral_radius_m,
        }
    }
}

/// A settings file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Not readable.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not valid TOML for these settings.
    #[error("{}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (names the key).
        message: String,
    },
    /// A value out of range.
    #[error("setting `{key}` = {value}: {reason}")]
    Invalid {
        /// The key.
        key: &'static str,
        /// The value given.
        value: String,
        /// Why it is refused.
        reason: &'static str,
    },
}

impl DaemonConfig {
    /// The signing timestamp file: the setting, or beside the key.
    pub fn signing_timestamp_file(&self) -> Option<PathBuf> {
        let key = self.signing_key.as_ref()?;
        Some(self.signing_timestamp.clone().unwrap_or_else(|| {
            let mut p = key.as_os_str().to_owned();
            p.push(".timestamp");
            PathBuf::from(p)
        }))
    }

    /// Reads a settings file (unknown keys are an error).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = crate::files::read_bounded_string(path, crate::files::TEXT_FILE_LIMIT).map_err(
            |source| ConfigError::Io {
                path: path.to_path_buf(),
                source,
            },
        )?;
        toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// The control period, s.
    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// The tick deadline, s.
    pub fn deadline_s(&self) -> f64 {
        self.deadline_us.map_or(self.period_s(), |us| us * 1e-6)
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key, value: f64, reason| {
            Err(ConfigError::Invalid {
                key,
                value: value.to_string(),
                reason,
            })
        };
        let range = |key, value: f64, lo: f64, hi: f64, reason| {
            if crate::arg_range::within(value, lo, hi) {
                Ok(())
            } else {
                bad(key, value, reason)
            }
        };
        range(
            "rate_hz",
            self.rate_hz,
            1.0,
            2000.0,
            "must be within 1..=2000 Hz",
        )?;
        range(
            "stale_periods",
            self.stale_periods,
            1.0,
            1e5,
            "must be within 1..=100000 periods",
        )?;
        range(
            "link_timeout_s",
            self.link_timeout_s,
            0.01,
            60.0,
            "must be within 0.01..=60 s",
        )?;
        if let Some(d) = self.duration_s {
            range("duration_s", d, 1e-3, 1e6, "must be within 0.001..=1e6 s")?;
        }
        if let Some(d) = self.deadline_us {
            range("deadline_us", d, 0.0, 1e6, "must be within 0..=1e6 µs")?;
        }
        if let Some(p) = self.setpoint {
            for x in p {
                range(
                    "setpoint",
                    x,
                    -1e4,
                    1e4,
                    "each coordinate must be finite and within ±10 km",
                )?;
            }
        }
        range(
            "wait_vehicle_s",
            self.wait_vehicle_s,
            0.1,
            86_400.0,
            "must be within 0.1..=86400 s",
        )?;
        range(
            "command_timeout_ms",
            self.command_timeout_ms as f64,
            10.0,
            60_000.0,
            "must be within 10..=60000 ms",
        )?;
        range(
            "command_attempts",
            self.command_attempts as f64,
            1.0,
            100.0,
            "must be within 1..=100",
        )?;
        range(
            "prestream_ms",
            self.prestream_ms as f64,
            0.0,
            60_000.0,
            "must be within 0..=60000 ms",
        )?;
        range(
            "deadline_misses",
            self.deadline_misses as f64,
            1.0,
            1e6,
            "must be within 1..=1000000",
        )?;
        range(
            "latency_compensation_ms",
            self.latency_compensation_ms,
            0.0,
            super::latency::MAX_LATENCY_S * 1e3,
            "must be within 0..=50 ms",
        )?;
        range(
            "integral_gain",
            self.integral_gain,
            0.0,
            5.0,
            "must be within 0..=5 1/s",
        )?;
        range(
            "integral_limit_m",
            self.integral_limit_m,
            0.0,
            1.0,
            "must be within 0..=1 m",
        )?;
        range(
            "integral_radius_m",
            self.integral_radius_m,
            0.0,
            2.0,
            "must be within 0..=2 m",
        )?;
        range(
            "trajectory_ramp_s",
            self.trajectory_ramp_s,
            0.0,
            5.0,
            "must be within 0..=5 s",
        )?;
        range(
            "max_position_error_m",
            self.max_position_error_m,
            0.1,
            100.0,
            "must be within 0.1..=100 m",
        )?;
        range(
            "max_speed_m_s",
            self.max_speed_m_s,
            0.1,
            100.0,
            "must be within 0.1..=100 m/s",
        )?;
        range(
            "max_body_rate_rad_s",
            self.max_body_rate_rad_s,
            0.1,
            100.0,
            "must be within 0.1..=100 rad/s",
        )?;
        range(
            "max_setpoint_distance_m",
            self.max_setpoint_distance_m,
            0.0,
            self.max_position_error_m,
            "must be within 0..=max_position_error_m",
        )?;
        range(
            "max_fallback_fraction",
            self.max_fallback_fraction,
            0.0,
            1.0,
            "must be within 0..=1",
        )?;
        if let Some(ns) = &self.xrce_namespace {
            crate::xrce::check_namespace(ns).map_err(|reason| ConfigError::Invalid {
                key: "xrce_namespace",
                value: format!("{ns:?}"),
                reason,
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_integral_action_is_held_through_a_periodic_trajectorys_first_period() {
        let liss = DaemonConfig {
            trajectory: Trajectory::Lissajous,
            ..DaemonConfig::default()
        };
        let period = Trajectory::Lissajous.period_s().unwrap();
        assert!(liss.integral_held_at(0.0) && liss.integral_held_at(period - 1e-6));
        assert!(!liss.integral_held_at(period) && !liss.integral_held_at(-1.0));
        let off = DaemonConfig {
            integral_waits_first_period: false,
            ..liss.clone()
        };
        assert!(!off.integral_held_at(1.0));
        let uncorrected = DaemonConfig {
            periodic_correction: false,
            ..liss.clone()
        };
        assert!(
            !uncorrected.integral_held_at(1.0),
            "nothing carries the offset"
        );
        assert!(
            !DaemonConfig::default().integral_held_at(1.0),
            "hover: never"
        );
    }

    #[test]
    fn the_shipped_daemon_toml_is_the_defaults_and_loads() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("params/daemon.toml");
        let c = DaemonConfig::load(&path).unwrap();
        c.validate().unwrap();
        assert_eq!(c.rate_hz, 250.0);
        assert_eq!(c.stale_periods, 10.0);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let dir = std::env::temp_dir().join(format!("wp-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("d.toml");
        std::fs::write(&p, "rate_hz = 250.0\nrat_hz = 3\n").unwrap();
        let e = DaemonConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("rat_hz") && e.contains("d.toml"), "{e}");
        let c = DaemonConfig {
            rate_hz: 0.0,
            ..DaemonConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("rate_hz"), "{e}");
        let c = DaemonConfig {
            xrce_namespace: Some("uav-1".into()),
            ..DaemonConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("xrce_namespace") && e.contains("uav-1"), "{e}");
    }
}
