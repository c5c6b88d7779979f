//! The daemon's settings: `params/daemon.toml`, overridden by command-line
//! flags. Every duration names its unit.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::reference::Trajectory;
use super::step::IntegralAction;

/// Settings of one `wrenchpilot run`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// Airframe file.
    pub airframe: Option<PathBuf>,
    /// Model bundle directory.
    pub models: Option<PathBuf>,
    /// Link address (`udpin:…`, `udpout:…`, `serial:…`).
    pub link: Option<String>,
    /// Control rate, Hz: the ODOMETRY rate requested and the period the
    /// deadline and staleness are measured in.
    pub rate_hz: f64,
    /// Set-point, m, ENU local frame; `None` holds the position at which
    /// offboard control began.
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
    /// Arm the vehicle if it is disarmed.
    pub arm: bool,
    /// Acceleration feed-forward on trajectories: the observation's position
    /// error is taken against `p_ref + a_ref / k_p`, with `k_p` the policy's
    /// position gain identified at start-up (see `ControlStep`).
    pub feedforward: bool,
    /// Integral action on the position error, 1/s (0: off; see
    /// `IntegralAction`).
    pub integral_gain: f64,
    /// Largest offset the integral action applies per axis, m.
    pub integral_limit_m: f64,
    /// Position error below which the integral action integrates, m.
    pub integral_radius_m: f64,
    /// Substitute the QP for the allocation net on every tick (to measure
    /// the fallback).
    pub force_qp: bool,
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
            stale_periods: 3.0,
            link_timeout_s: 3.0,
            deadline_us: None,
            deadline_misses: 3,
            wait_vehicle_s: 10.0,
            command_timeout_ms: 300,
            command_attempts: 5,
            prestream_ms: 200,
            arm: true,
            feedforward: true,
            integral_gain: DEFAULT_INTEGRAL.gain,
            integral_limit_m: DEFAULT_INTEGRAL.limit_m,
            integral_radius_m: DEFAULT_INTEGRAL.radius_m,
            force_qp: false,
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
    /// Reads a settings file (unknown keys are an error).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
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
        if !(self.rate_hz.is_finite() && self.rate_hz >= 1.0 && self.rate_hz <= 2000.0) {
            return bad("rate_hz", self.rate_hz, "must be within 1..=2000 Hz");
        }
        if !(self.stale_periods.is_finite() && self.stale_periods >= 1.0) {
            return bad("stale_periods", self.stale_periods, "must be at least 1");
        }
        if !(self.link_timeout_s.is_finite() && self.link_timeout_s > 0.0) {
            return bad("link_timeout_s", self.link_timeout_s, "must be positive");
        }
        if let Some(d) = self.duration_s
            && !(d.is_finite() && d > 0.0)
        {
            return bad("duration_s", d, "must be positive");
        }
        if let Some(d) = self.deadline_us
            && !(d.is_finite() && d >= 0.0)
        {
            return bad("deadline_us", d, "must not be negative");
        }
        if let Some(p) = self.setpoint
            && p.iter().any(|x| !x.is_finite())
        {
            return bad("setpoint", f64::NAN, "must be finite");
        }
        if !(self.integral_gain.is_finite() && (0.0..=5.0).contains(&self.integral_gain)) {
            return bad(
                "integral_gain",
                self.integral_gain,
                "must be within 0..=5 1/s",
            );
        }
        if !(self.integral_limit_m.is_finite() && (0.0..=1.0).contains(&self.integral_limit_m)) {
            return bad(
                "integral_limit_m",
                self.integral_limit_m,
                "must be within 0..=1 m",
            );
        }
        if !(self.integral_radius_m.is_finite() && (0.0..=2.0).contains(&self.integral_radius_m)) {
            return bad(
                "integral_radius_m",
                self.integral_radius_m,
                "must be within 0..=2 m",
            );
        }
        if self.command_attempts == 0 {
            return bad("command_attempts", 0.0, "must be at least 1");
        }
        if self.deadline_misses == 0 {
            return bad("deadline_misses", 0.0, "must be at least 1");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_daemon_toml_is_the_defaults_and_loads() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("params/daemon.toml");
        let c = DaemonConfig::load(&path).unwrap();
        c.validate().unwrap();
        assert_eq!(c.rate_hz, 250.0);
        assert_eq!(c.stale_periods, 3.0);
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
    }
}
