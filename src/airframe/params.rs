//! The airframe file as written (DESIGN.md §4), before validation.
//!
//! Every table refuses unknown fields. Values are checked and turned into an
//! [`Airframe`](super::Airframe) by [`super::validate`].

use serde::{Deserialize, Serialize};

/// Top level of `params/airframes/NAME.toml`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct AirframeParams {
    /// Airframe name, used to match model bundles.
    pub name: String,
    /// Total mass, kg.
    pub mass: f64,
    /// `[Ixx, Iyy, Izz, Ixy, Ixz, Iyz]`, kg·m², the entries of the inertia
    /// matrix about the centre of mass in body FLU (off-diagonals as they
    /// stand in the matrix). Omitted: the point-mass model is used.
    #[serde(default, deserialize_with = "crate::exact_array::exact_opt")]
    pub inertia: Option<[f64; 6]>,
    /// Values every rotor takes unless it overrides them.
    #[serde(default)]
    pub rotor_defaults: RotorOptions,
    /// The rotors, in PX4 motor order (motor 1 first).
    #[serde(default)]
    pub rotor: Vec<RotorParams>,
}

/// Per-rotor parameters that may be given once in `[rotor_defaults]` and
/// overridden in each `[[rotor]]`.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RotorOptions {
    /// Minimum thrust, N.
    pub thrust_min: Option<f64>,
    /// Maximum thrust, N.
    pub thrust_max: Option<f64>,
    /// Reaction torque per unit thrust `c_q`, m.
    pub torque_coeff: Option<f64>,
    /// Thrust coefficient `c_t` in `u = c_t ω²`, N/(rad/s)².
    pub thrust_coeff: Option<f64>,
    /// First-order motor time constant, s (0: no lag).
    pub time_constant: Option<f64>,
    /// Mass of the rotor for the point-mass inertia model, kg.
    pub rotor_mass: Option<f64>,
}

/// One `[[rotor]]` entry.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RotorParams {
    /// Position from the centre of mass, m, body FLU.
    #[serde(deserialize_with = "crate::exact_array::exact")]
    pub position: [f64; 3],
    /// Thrust direction, body FLU, unit length.
    #[serde(deserialize_with = "crate::exact_array::exact")]
    pub axis: [f64; 3],
    /// Spin direction seen from above the rotor.
    pub spin: SpinParam,
    /// Overrides of `[rotor_defaults]`, N.
    pub thrust_min: Option<f64>,
    /// Override, N.
    pub thrust_max: Option<f64>,
    /// Override, m.
    pub torque_coeff: Option<f64>,
    /// Override, N/(rad/s)².
    pub thrust_coeff: Option<f64>,
    /// Override, s.
    pub time_constant: Option<f64>,
    /// Override, kg.
    pub rotor_mass: Option<f64>,
}

impl RotorParams {
    /// The overrides of this rotor as a [`RotorOptions`] (serde cannot
    /// flatten them into this table and still refuse unknown fields).
    pub fn overrides(&self) -> RotorOptions {
        RotorOptions {
            thrust_min: self.thrust_min,
            thrust_max: self.thrust_max,
            torque_coeff: self.torque_coeff,
            thrust_coeff: self.thrust_coeff,
            time_constant: self.time_constant,
            rotor_mass: self.rotor_mass,
        }
    }
}

/// Spin direction as written in the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SpinParam {
    /// Counter-clockwise seen from above.
    Ccw,
    /// Clockwise seen from above.
    Cw,
}
