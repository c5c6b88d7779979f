//! Airframe files: the shipped ones load, bad ones are refused with a
//! one-line error naming file, field and value.

mod common;

use std::path::Path;

use nalgebra::Matrix3;
use wrenchpilot::{Airframe, AirframeError};

fn load_str(text: &str) -> Result<Airframe, AirframeError> {
    Airframe::from_toml_str(text, Path::new("bad.toml"))
}

fn refused(text: &str, needles: &[&str]) {
    let err = load_str(text).expect_err("should be refused").to_string();
    assert!(!err.contains('\n'), "error is not one line: {err:?}");
    assert!(
        err.starts_with("bad.toml"),
        "error does not name the file: {err}"
    );
    for n in needles {
        assert!(err.contains(n), "error `{err}` does not mention `{n}`");
    }
}

#[test]
fn every_shipped_airframe_loads() {
    let names = common::shipped_names();
    for required in [
        "quad_x",
        "hex_x",
        "quad_x_tilt10",
        "hex_x_tilt10",
        "hex_random",
        "quad_random",
    ] {
        assert!(
            names.iter().any(|n| n == required),
            "missing params/airframes/{required}.toml"
        );
    }
    for name in names {
        let af = common::shipped(&name);
        assert_eq!(af.name, name, "name field of {name}.toml");
        for r in &af.rotors {
            assert!((r.axis.norm() - 1.0).abs() < 1e-12);
        }
    }
}

#[test]
fn paper_quad_numbers() {
    let af = common::shipped("quad_x");
    assert_eq!(af.mass, 0.373);
    assert_eq!(af.rotor_count(), 4);
    let arm = af.rotors[0].position.norm();
    assert!((arm - 0.2263).abs() < 1e-3, "arm {arm}");
    let hex = common::shipped("hex_x");
    assert_eq!(hex.mass, 0.421);
    assert!((hex.rotors[0].position.norm() - 0.14).abs() < 1e-9);
}

#[test]
fn point_mass_inertia_matches_hand_computation() {
    // Four 0.015 kg points at (±0.16, ±0.16, 0): Ixx = Σ m y² = 4·0.015·0.0256,
    // Iyy the same, Izz = Σ m (x² + y²) = twice that; products Σ −m x y cancel.
    let af = load_str(common::QUAD_TOML).unwrap();
    let i = 4.0 * 0.015 * 0.0256;
    let expected = Matrix3::new(i, 0.0, 0.0, 0.0, i, 0.0, 0.0, 0.0, 2.0 * i);
    assert!((af.inertia_point_mass - expected).abs().max() < 1e-15);
    // Given inertia is used as is.
    assert_eq!(
        af.inertia,
        Matrix3::new(1.59e-3, 0.0, 0.0, 0.0, 1.53e-3, 0.0, 0.0, 0.0, 2.53e-3)
    );
    // Omitted inertia falls back to the point-mass model.
    let text =
        common::QUAD_TOML.replace("inertia = [1.59e-3, 1.53e-3, 2.53e-3, 0.0, 0.0, 0.0]\n", "");
    let af = load_str(&text).unwrap();
    assert!(!af.inertia_given);
    assert_eq!(af.inertia, af.inertia_point_mass);
}

#[test]
fn rotor_overrides_defaults() {
    let text = common::QUAD_TOML.replacen("spin = \"ccw\"", "spin = \"ccw\"\nthrust_max = 3.5", 1);
    let af = load_str(&text).unwrap();
    assert_eq!(af.rotors[0].thrust_max, 3.5);
    assert_eq!(af.rotors[1].thrust_max, 2.0);
}

#[test]
fn malformed_toml() {
    refused("name = \"x\"\nmass = = 3\n", &["line 2"]);
}

#[test]
fn unknown_field() {
    refused(
        &common::QUAD_TOML.replace("mass = 0.373", "mass = 0.373\nmas = 1.0"),
        &["mas"],
    );
}

#[test]
fn missing_field() {
    refused(&common::QUAD_TOML.replace("mass = 0.373\n", ""), &["mass"]);
    refused(
        &common::QUAD_TOML.replace("thrust_max = 2.0\n", ""),
        &["rotor[0].thrust_max", "missing"],
    );
}

#[test]
fn nan_and_infinite_values() {
    refused(
        &common::QUAD_TOML.replace("mass = 0.373", "mass = nan"),
        &["`mass`", "finite"],
    );
    refused(
        &common::QUAD_TOML.replacen(
            "position = [0.16, -0.16, 0.0]",
            "position = [0.16, inf, 0.0]",
            1,
        ),
        &["rotor[0].position", "finite"],
    );
    refused(
        &common::QUAD_TOML.replace("torque_coeff = 0.01", "torque_coeff = nan"),
        &["rotor_defaults.torque_coeff"],
    );
}

#[test]
fn zero_length_and_non_unit_axes() {
    refused(
        &common::QUAD_TOML.replacen("axis = [0.0, 0.0, 1.0]", "axis = [0.0, 0.0, 0.0]", 1),
        &["rotor[0].axis", "unit length"],
    );
    refused(
        &common::QUAD_TOML
            .replacen("axis = [0.0, 0.0, 1.0]", "axis = [0.0, 0.1, 1.0]", 2)
            .replacen("axis = [0.0, 0.1, 1.0]", "axis = [0.0, 0.0, 1.0]", 1),
        &["rotor[1].axis"],
    );
}

#[test]
fn non_positive_mass_and_bad_thrust_range() {
    refused(
        &common::QUAD_TOML.replace("mass = 0.373", "mass = -1.0"),
        &["`mass`", "-1.0", "> 0"],
    );
    refused(
        &common::QUAD_TOML.replace("thrust_min = 0.0", "thrust_min = 2.0"),
        &["thrust_min", "below thrust_max"],
    );
}

#[test]
fn inertia_not_positive_definite() {
    refused(
        &common::QUAD_TOML.replace(
            "[1.59e-3, 1.53e-3, 2.53e-3, 0.0, 0.0, 0.0]",
            "[1.0e-3, 1.0e-3, 2.0e-3, 5.0e-3, 0.0, 0.0]",
        ),
        &["`inertia`", "positive definite"],
    );
}

#[test]
fn too_few_rotors() {
    let cut = common::QUAD_TOML.rfind("[[rotor]]").unwrap();
    refused(&common::QUAD_TOML[..cut], &["`rotor`", "3", "at least 4"]);
}

#[test]
fn unreadable_file() {
    let err = Airframe::load(Path::new("/nonexistent/af.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("/nonexistent/af.toml") && err.contains("cannot read"),
        "{err}"
    );
}

#[test]
fn extra_or_missing_array_elements_are_refused_not_dropped() {
    let text = std::fs::read_to_string(common::airframes_dir().join("quad_x.toml")).unwrap();
    let dir = std::env::temp_dir().join(format!("wp-af-exact-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (what, from, to) in [
        (
            "a 9-value inertia",
            "inertia = [1.59e-3, 1.53e-3, 2.53e-3, 0.0, 0.0, 0.0]",
            "inertia = [1.59e-3, 1.53e-3, 2.53e-3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
        ),
        (
            "a 4-value position",
            "position = [0.16, -0.16, 0.0]",
            "position = [0.16, -0.16, 0.0, 5.0]",
        ),
        (
            "a 2-value axis",
            "axis = [0.0, 0.0, 1.0]",
            "axis = [0.0, 1.0]",
        ),
    ] {
        assert!(text.contains(from), "{from}");
        let p = dir.join("af.toml");
        std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
        let e = wrenchpilot::Airframe::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("af.toml") && e.contains("exactly"),
            "{what}: {e}"
        );
    }
}
