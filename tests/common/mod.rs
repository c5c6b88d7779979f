//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

use wrenchpilot::Airframe;

/// `params/airframes/` of this checkout.
pub fn airframes_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("params/airframes")
}

/// Loads a shipped airframe by name.
pub fn shipped(name: &str) -> Airframe {
    Airframe::load(&airframes_dir().join(format!("{name}.toml"))).unwrap_or_else(|e| panic!("{e}"))
}

/// Names of every shipped airframe.
pub fn shipped_names() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(airframes_dir())
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            (p.extension()? == "toml")
                .then(|| p.file_stem().unwrap().to_string_lossy().into_owned())
        })
        .collect();
    names.sort();
    names
}

/// The six airframes of the paper's Table II, in its order.
pub const TABLE_II: [&str; 6] = [
    "quad_x",
    "quad_x_tilt10",
    "quad_random",
    "hex_x",
    "hex_x_tilt10",
    "hex_random",
];

/// A minimal valid quad X file with room for replacements in tests.
pub const QUAD_TOML: &str = r#"
name = "test_quad"
mass = 0.373
inertia = [1.59e-3, 1.53e-3, 2.53e-3, 0.0, 0.0, 0.0]
[rotor_defaults]
thrust_min = 0.0
thrust_max = 2.0
torque_coeff = 0.01
thrust_coeff = 1.286e-5
time_constant = 0.047
rotor_mass = 0.015
[[rotor]]
position = [0.16, -0.16, 0.0]
axis = [0.0, 0.0, 1.0]
spin = "ccw"
[[rotor]]
position = [-0.16, 0.16, 0.0]
axis = [0.0, 0.0, 1.0]
spin = "ccw"
[[rotor]]
position = [0.16, 0.16, 0.0]
axis = [0.0, 0.0, 1.0]
spin = "cw"
[[rotor]]
position = [-0.16, -0.16, 0.0]
axis = [0.0, 0.0, 1.0]
spin = "cw"
"#;
