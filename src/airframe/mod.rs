//! Airframes: the file schema, its validation, and the pure functions of the
//! geometry (effectiveness matrix, inertia models).
//!
//! ```text
//! NAME.toml ─parse─► AirframeParams ─validate─► Airframe ─► effectiveness() (6×n)
//!                                                        └► inertia(), inertia_point_mass()
//! ```

mod effectiveness;
mod error;
mod inertia;
mod params;
mod validate;

pub use effectiveness::{Effectiveness, effectiveness, rotor_column};
pub use error::AirframeError;
pub use inertia::{is_positive_definite, point_mass_inertia};
pub use params::{AirframeParams, RotorOptions, RotorParams, SpinParam};
pub use validate::{AXIS_UNIT_TOLERANCE, MIN_ROTORS};

use std::path::{Path, PathBuf};

use nalgebra::{DVector, Matrix3, Vector3};

/// Standard gravity, m/s² (magnitude; the world-frame vector is `[0, 0, −G]`).
pub const GRAVITY: f64 = 9.81;

/// Spin direction of a rotor seen from above it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Spin {
    /// Counter-clockwise: α = +1, reaction torque `−c_q·u·axis`.
    Ccw,
    /// Clockwise: α = −1, reaction torque `+c_q·u·axis`.
    Cw,
}

impl Spin {
    /// The sign α of paper eq. 6: +1 for ccw, −1 for cw.
    pub const fn alpha(self) -> f64 {
        match self {
            Spin::Ccw => 1.0,
            Spin::Cw => -1.0,
        }
    }

    /// The name used in airframe files.
    pub const fn name(self) -> &'static str {
        match self {
            Spin::Ccw => "ccw",
            Spin::Cw => "cw",
        }
    }
}

/// One validated rotor.
#[derive(Clone, Debug, PartialEq)]
pub struct Rotor {
    /// Position from the centre of mass, m, body FLU.
    pub position: Vector3<f64>,
    /// Unit thrust direction, body FLU.
    pub axis: Vector3<f64>,
    /// Spin direction.
    pub spin: Spin,
    /// Minimum thrust, N.
    pub thrust_min: f64,
    /// Maximum thrust, N.
    pub thrust_max: f64,
    /// Reaction torque per unit thrust `c_q`, m.
    pub torque_coeff: f64,
    /// Thrust coefficient `c_t`, N/(rad/s)².
    pub thrust_coeff: f64,
    /// First-order motor time constant, s.
    pub time_constant: f64,
    /// Point mass of the rotor for the point-mass inertia model, kg.
    pub rotor_mass: f64,
}

impl Rotor {
    /// Thrust range `thrust_max − thrust_min`, N.
    pub fn thrust_range(&self) -> f64 {
        self.thrust_max - self.thrust_min
    }
}

/// A validated airframe: everything the allocation, the plant and the
/// controller need to know about a vehicle.
#[derive(Clone, Debug)]
pub struct Airframe {
    /// Name from the file.
    pub name: String,
    /// Total mass, kg.
    pub mass: f64,
    /// Inertia about the centre of mass, kg·m², body FLU: the one given in
    /// the file, or the point-mass model when the file has none.
    pub inertia: Matrix3<f64>,
    /// Whether `inertia` came from the file (false: point-mass model).
    pub inertia_given: bool,
    /// Inertia of the point-mass model, kg·m² (low-fidelity plant).
    pub inertia_point_mass: Matrix3<f64>,
    /// The rotors in PX4 motor order.
    pub rotors: Vec<Rotor>,
    /// The file it was loaded from, if any.
    pub source: Option<PathBuf>,
}

impl Airframe {
    /// Reads and validates an airframe file.
    pub fn load(path: &Path) -> Result<Self, AirframeError> {
        let text = crate::files::read_bounded_string(path, crate::files::TEXT_FILE_LIMIT).map_err(
            |source| AirframeError::Io {
                file: path.to_path_buf(),
                source,
            },
        )?;
        let mut airframe = Self::from_toml_str(&text, path)?;
        airframe.source = Some(path.to_path_buf());
        Ok(airframe)
    }

    /// Parses and validates airframe TOML; `file` only names the origin in
    /// error messages.
    pub fn from_toml_str(text: &str, file: &Path) -> Result<Self, AirframeError> {
        let params: AirframeParams = toml::from_str(text).map_err(|e| AirframeError::Parse {
            file: file.to_path_buf(),
            message: one_line(&e.to_string()),
        })?;
        validate::validate(&params, file)
    }

    /// Number of rotors.
    pub fn rotor_count(&self) -> usize {
        self.rotors.len()
    }

    /// The effectiveness matrix F (6×n) of this airframe (paper eq. 6).
    pub fn effectiveness(&self) -> Effectiveness {
        effectiveness(&self.rotors)
    }

    /// Lower thrust bounds, N.
    pub fn thrust_min(&self) -> DVector<f64> {
        DVector::from_iterator(self.rotors.len(), self.rotors.iter().map(|r| r.thrust_min))
    }

    /// Upper thrust bounds, N.
    pub fn thrust_max(&self) -> DVector<f64> {
        DVector::from_iterator(self.rotors.len(), self.rotors.iter().map(|r| r.thrust_max))
    }

    /// Weight `m·g`, N.
    pub fn weight(&self) -> f64 {
        self.mass * GRAVITY
    }
}

/// Flattens a multi-line parser message (toml prints a source excerpt) into
/// one line so every error stays a one-liner.
fn one_line(message: &str) -> String {
    message
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.chars().all(|c| c == '|' || c == '^' || c == ' '))
        .collect::<Vec<_>>()
        .join(" ")
}
