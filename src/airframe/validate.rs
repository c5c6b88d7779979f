//! Checks an [`AirframeParams`] and builds the [`Airframe`] it describes.
//! Each refusal names the file, the field and the value.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use super::inertia::is_positive_definite;
use super::{
    Airframe, AirframeError, AirframeParams, Rotor, RotorOptions, Spin, SpinParam,
    point_mass_inertia,
};

/// Fewest rotors an airframe may have.
pub const MIN_ROTORS: usize = 4;

/// How far from 1 the length of a rotor axis may be (it is then normalised).
pub const AXIS_UNIT_TOLERANCE: f64 = 1e-6;

struct Checker<'a> {
    file: &'a Path,
}

impl Checker<'_> {
    fn invalid(
        &self,
        field: impl Into<String>,
        value: impl std::fmt::Debug,
        problem: impl Into<String>,
    ) -> AirframeError {
        AirframeError::Invalid {
            file: self.file.to_path_buf(),
            field: field.into(),
            value: format!("{value:?}"),
            problem: problem.into(),
        }
    }

    fn finite(&self, field: &str, values: &[f64]) -> Result<(), AirframeError> {
        if values.iter().all(|v| v.is_finite()) {
            Ok(())
        } else if values.len() == 1 {
            Err(self.invalid(field, values[0], "must be a finite number"))
        } else {
            Err(self.invalid(field, values, "every component must be a finite number"))
        }
    }
}

/// Validates parsed airframe parameters; `file` names the origin in errors.
pub fn validate(params: &AirframeParams, file: &Path) -> Result<Airframe, AirframeError> {
    let ck = Checker { file };
    if params.name.trim().is_empty() {
        return Err(ck.invalid("name", &params.name, "must not be empty"));
    }
    ck.finite("mass", &[params.mass])?;
    if params.mass <= 0.0 {
        return Err(ck.invalid("mass", params.mass, "must be > 0 kg"));
    }
    if params.rotor.len() < MIN_ROTORS {
        return Err(ck.invalid(
            "rotor",
            params.rotor.len(),
            format!("an airframe needs at least {MIN_ROTORS} [[rotor]] entries"),
        ));
    }
    check_options(&ck, "rotor_defaults", &params.rotor_defaults)?;

    let mut rotors = Vec::with_capacity(params.rotor.len());
    for (i, rp) in params.rotor.iter().enumerate() {
        let at = |f: &str| format!("rotor[{i}].{f}");
        ck.finite(&at("position"), &rp.position)?;
        ck.finite(&at("axis"), &rp.axis)?;
        let overrides = rp.overrides();
        check_options(&ck, &format!("rotor[{i}]"), &overrides)?;
        let axis = Vector3::from(rp.axis);
        let len = axis.norm();
        if (len - 1.0).abs() > AXIS_UNIT_TOLERANCE {
            return Err(ck.invalid(
                at("axis"),
                rp.axis,
                format!("must have unit length (it has {len:.9})"),
            ));
        }
        let pick = |name: &str, own: Option<f64>, default: Option<f64>| {
            own.or(default).ok_or_else(|| {
                ck.invalid(
                    at(name),
                    "missing",
                    format!("give `{name}` in [rotor_defaults] or in this [[rotor]]"),
                )
            })
        };
        let d = &params.rotor_defaults;
        let rotor = Rotor {
            position: Vector3::from(rp.position),
            axis: axis / len,
            spin: match rp.spin {
                SpinParam::Ccw => Spin::Ccw,
                SpinParam::Cw => Spin::Cw,
            },
            thrust_min: pick("thrust_min", overrides.thrust_min, d.thrust_min)?,
            thrust_max: pick("thrust_max", overrides.thrust_max, d.thrust_max)?,
            torque_coeff: pick("torque_coeff", overrides.torque_coeff, d.torque_coeff)?,
            thrust_coeff: pick("thrust_coeff", overrides.thrust_coeff, d.thrust_coeff)?,
            time_constant: pick("time_constant", overrides.time_constant, d.time_constant)?,
            rotor_mass: pick("rotor_mass", overrides.rotor_mass, d.rotor_mass)?,
        };
        if rotor.thrust_min >= rotor.thrust_max {
            return Err(ck.invalid(
                at("thrust_min"),
                rotor.thrust_min,
                format!("must be below thrust_max = {}", rotor.thrust_max),
            ));
        }
        rotors.push(rotor);
    }

    let rotor_mass_total: f64 = rotors.iter().map(|r| r.rotor_mass).sum();
    if rotor_mass_total >= params.mass {
        return Err(ck.invalid(
            "rotor_mass",
            rotor_mass_total,
            format!(
                "the rotors' masses add up to at least the total mass {} kg",
                params.mass
            ),
        ));
    }
    let inertia_point_mass = point_mass_inertia(rotors.iter().map(|r| (r.rotor_mass, &r.position)));
    if !is_positive_definite(&inertia_point_mass) {
        return Err(ck.invalid(
            "rotor",
            "positions",
            "the rotors lie on one line: the point-mass inertia is singular",
        ));
    }
    let (inertia, inertia_given) = match params.inertia {
        Some(v) => {
            ck.finite("inertia", &v)?;
            let [ixx, iyy, izz, ixy, ixz, iyz] = v;
            let j = Matrix3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz);
            if !is_positive_definite(&j) {
                return Err(ck.invalid(
                    "inertia",
                    v,
                    "the inertia matrix must be positive definite",
                ));
            }
            (j, true)
        }
        None => (inertia_point_mass, false),
    };

    Ok(Airframe {
        name: params.name.clone(),
        mass: params.mass,
        inertia,
        inertia_given,
        inertia_point_mass,
        rotors,
        source: None,
    })
}

/// Range checks of the per-rotor options that are present.
fn check_options(ck: &Checker<'_>, table: &str, o: &RotorOptions) -> Result<(), AirframeError> {
    let fields = [
        ("thrust_min", o.thrust_min, f64::NEG_INFINITY, false),
        ("thrust_max", o.thrust_max, 0.0, true),
        ("torque_coeff", o.torque_coeff, 0.0, false),
        ("thrust_coeff", o.thrust_coeff, 0.0, true),
        ("time_constant", o.time_constant, 0.0, false),
        ("rotor_mass", o.rotor_mass, 0.0, true),
    ];
    for (name, value, floor, strict) in fields {
        let Some(v) = value else { continue };
        let field = format!("{table}.{name}");
        ck.finite(&field, &[v])?;
        if strict && v <= floor {
            return Err(ck.invalid(field, v, format!("must be > {floor}")));
        }
        if !strict && v < floor {
            return Err(ck.invalid(field, v, format!("must be ≥ {floor}")));
        }
    }
    Ok(())
}
