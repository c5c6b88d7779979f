//! Helpers shared by the plant's unit tests.

use std::path::{Path, PathBuf};

use wrenchpilot::Airframe;

/// The shipped airframe files, sorted.
pub fn airframe_files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/airframes");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    files
}

/// Loads an airframe file, panicking with its error.
pub fn load(path: &Path) -> Airframe {
    Airframe::load(path).unwrap_or_else(|e| panic!("{e}"))
}

/// A shipped airframe by name (`quad_x`, `hex_x`, …).
pub fn shipped(name: &str) -> Airframe {
    load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../params/airframes/{name}.toml")))
}

/// quad_x with the inertia replaced by a general, non-diagonal one (kg·m²,
/// Ixx Iyy Izz Ixy Ixz Iyz): for tumbling tests.
pub fn quad_general_inertia() -> Airframe {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/airframes/quad_x.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let text = text.replace(
        "inertia = [1.59e-3, 1.53e-3, 2.53e-3, 0.0, 0.0, 0.0]",
        "inertia = [2.0e-3, 3.0e-3, 4.0e-3, 2.0e-4, -1.0e-4, 3.0e-4]",
    );
    assert!(text.contains("2.0e-4"), "quad_x.toml inertia line changed");
    Airframe::from_toml_str(&text, &path).unwrap_or_else(|e| panic!("{e}"))
}

/// quad_x with per-rotor motor time constants 0.047, 0.03, 0.06, 0.047 s
/// (exercises the kernel's per-rotor lag path).
pub fn quad_mixed_lag() -> Airframe {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/airframes/quad_x.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut out = String::new();
    let mut rotor = 0;
    for line in text.lines() {
        out.push_str(line);
        out.push('\n');
        if line.starts_with("spin = ") {
            let tau = [0.047, 0.03, 0.06, 0.047][rotor];
            out.push_str(&format!("time_constant = {tau}\n"));
            rotor += 1;
        }
    }
    assert_eq!(rotor, 4, "quad_x.toml rotor layout changed");
    Airframe::from_toml_str(&out, &path).unwrap_or_else(|e| panic!("{e}"))
}
