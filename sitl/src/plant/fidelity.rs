//! Simulation fidelity (DESIGN.md §7, paper §IV-A).

use std::fmt;
use std::str::FromStr;

/// How much of the vehicle the plant models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Fidelity {
    /// Library setting: point-mass inertia (`airframe.inertia_point_mass`),
    /// no sensor noise, no motor lag (thrust = clamped command at once).
    Low,
    /// Flight-check setting: the airframe's inertia (`airframe.inertia`),
    /// sensor noise on the measured state, first-order motor lag.
    #[default]
    High,
}

impl Fidelity {
    /// The name accepted by [`FromStr`]: `low` or `high`.
    pub const fn name(self) -> &'static str {
        match self {
            Fidelity::Low => "low",
            Fidelity::High => "high",
        }
    }

    /// Whether the motors follow the command with a first-order lag.
    pub const fn motor_lag(self) -> bool {
        matches!(self, Fidelity::High)
    }

    /// Whether the measured state carries sensor noise.
    pub const fn sensor_noise(self) -> bool {
        matches!(self, Fidelity::High)
    }
}

impl fmt::Display for Fidelity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A fidelity name other than `low` / `high`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown fidelity `{0}` (expected `low` or `high`)")]
pub struct UnknownFidelity(pub String);

impl FromStr for Fidelity {
    type Err = UnknownFidelity;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "low" => Ok(Fidelity::Low),
            "high" => Ok(Fidelity::High),
            other => Err(UnknownFidelity(other.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names_and_refuses_others() {
        assert_eq!("low".parse::<Fidelity>(), Ok(Fidelity::Low));
        assert_eq!("high".parse::<Fidelity>(), Ok(Fidelity::High));
        assert_eq!(
            "High".parse::<Fidelity>(),
            Err(UnknownFidelity("High".into()))
        );
        for f in [Fidelity::Low, Fidelity::High] {
            assert_eq!(f.name().parse::<Fidelity>(), Ok(f));
        }
    }
}
