//! The `simulate` verb end to end through the built binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_wrenchpilot-sitl")
}

fn quad_x() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/airframes/quad_x.toml")
}

/// A fresh scratch directory for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "wrenchpilot-sitl-cli-{}-{name}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn write(dir: &Path, file: &str, text: &str) -> PathBuf {
    let path = dir.join(file);
    std::fs::write(&path, text).unwrap();
    path
}

fn simulate(csv: &Path, extra: &[&str]) -> Output {
    Command::new(bin())
        .arg("simulate")
        .arg("--airframe")
        .arg(quad_x())
        .arg("--thrusts-csv")
        .arg(csv)
        .args(extra)
        .output()
        .unwrap()
}

/// quad_x hover thrust m g / 4, N.
fn hover() -> f64 {
    0.373 * 9.81 / 4.0
}

fn hover_csv(rows: usize) -> String {
    let h = hover();
    let mut text = String::from("# 2 s of hover\nu1,u2,u3,u4\n");
    for _ in 0..rows {
        text.push_str(&format!("{h},{h},{h},{h}\n"));
    }
    text
}

fn one_line_error(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "expected failure, stdout: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    let stderr = String::from_utf8(out.stderr.clone()).unwrap();
    assert_eq!(
        stderr.trim_end().lines().count(),
        1,
        "stderr not one line: {stderr:?}"
    );
    stderr
}

/// 200 rows of hover thrust (2 s) in CSV and JSON output, both fidelities:
/// one output line per row, times 0.01 … 2.00 s, the vehicle within 1 mm of
/// the origin and level throughout.
#[test]
fn hover_csv_keeps_vehicle_near_origin() {
    let dir = scratch("hover");
    let csv = write(&dir, "hover.csv", &hover_csv(200));
    for fidelity in ["high", "low"] {
        let out = simulate(&csv, &["--fidelity", fidelity]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8(out.stdout).unwrap();
        let mut lines = text.lines();
        assert_eq!(
            lines.next().unwrap(),
            "t,px,py,pz,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz"
        );
        let rows: Vec<Vec<f64>> = lines
            .map(|l| l.split(',').map(|c| c.parse().unwrap()).collect())
            .collect();
        assert_eq!(rows.len(), 200);
        for (k, r) in rows.iter().enumerate() {
            assert_eq!(r.len(), 14);
            assert!((r[0] - 0.01 * (k + 1) as f64).abs() < 1e-12);
            let dist = (r[1] * r[1] + r[2] * r[2] + r[3] * r[3]).sqrt();
            assert!(dist < 1e-3, "{fidelity} row {k}: {r:?}");
            assert!((r[7] - 1.0).abs() < 1e-9, "not level: {r:?}");
        }
    }

    let out = simulate(
        &csv,
        &["--json", "--initial", r#"{"position": [1, 2, 3], "t": 5}"#],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert!((last["t"].as_f64().unwrap() - 7.0).abs() < 1e-9);
    let p: Vec<f64> = last["position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(
        (p[0] - 1.0).abs() < 1e-3 && (p[1] - 2.0).abs() < 1e-3 && (p[2] - 3.0).abs() < 1e-3,
        "{p:?}"
    );
    for key in ["velocity", "quaternion", "body_rates"] {
        assert!(last[key].is_array(), "missing {key}: {last}");
    }
    assert_eq!(last["quaternion"].as_array().unwrap().len(), 4);
}

/// Zero thrust for 1 s: the printed z equals −½ g t² (low fidelity, 1e-9 m).
#[test]
fn zero_thrust_falls() {
    let dir = scratch("fall");
    let csv = write(&dir, "fall.csv", &"0,0,0,0\n".repeat(100));
    let out = simulate(&csv, &["--fidelity", "low"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let last: Vec<f64> = text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|c| c.parse().unwrap())
        .collect();
    assert!((last[3] + 0.5 * 9.81).abs() < 1e-9, "{last:?}");
}

#[test]
fn wrong_column_count_names_file_line_and_counts() {
    let dir = scratch("columns");
    let h = hover();
    let csv = write(
        &dir,
        "bad.csv",
        &format!("u1,u2,u3,u4\n{h},{h},{h},{h}\n{h},{h},{h}\n"),
    );
    let err = one_line_error(&simulate(&csv, &[]));
    assert!(err.contains("bad.csv") && err.contains("line 3"), "{err}");
    assert!(
        err.contains("expected 4") && err.contains("found 3"),
        "{err}"
    );
}

#[test]
fn nan_cell_is_refused() {
    let dir = scratch("nan");
    let csv = write(&dir, "nan.csv", "0.9,0.9,0.9,0.9\n0.9,NaN,0.9,0.9\n");
    let err = one_line_error(&simulate(&csv, &[]));
    assert!(
        err.contains("nan.csv") && err.contains("line 2") && err.contains("column 2"),
        "{err}"
    );
    assert!(err.contains("NaN"), "{err}");
    let csv = write(&dir, "text.csv", "0.9,0.9,0.9,0.9\n0.9,0.9,abc,0.9\n");
    let err = one_line_error(&simulate(&csv, &[]));
    assert!(
        err.contains("line 2, column 3") && err.contains("abc"),
        "{err}"
    );
}

#[test]
fn missing_file_is_refused() {
    let dir = scratch("missing");
    let err = one_line_error(&simulate(&dir.join("nope.csv"), &[]));
    assert!(err.contains("nope.csv"), "{err}");
    let out = Command::new(bin())
        .args([
            "simulate",
            "--airframe",
            "/nonexistent/af.toml",
            "--thrusts-csv",
        ])
        .arg(write(&dir, "ok.csv", "1,1,1,1\n"))
        .output()
        .unwrap();
    let err = one_line_error(&out);
    assert!(err.contains("/nonexistent/af.toml"), "{err}");
}

#[test]
fn bad_initial_json_names_the_key() {
    let dir = scratch("initial");
    let csv = write(&dir, "ok.csv", "1,1,1,1\n");
    for (initial, needle) in [
        (r#"{"position": [1, 2]}"#, "`position`"),
        (r#"{"velocity": "fast"}"#, "`velocity`"),
        (r#"{"quaternion": [2, 0, 0, 0]}"#, "`quaternion`"),
        (r#"{"rotor_thrusts": [1, 1]}"#, "`rotor_thrusts`"),
        (r#"{"spin": 1}"#, "`spin`"),
        (r#"{"position": [1, 2, 3"#, "invalid JSON"),
    ] {
        let err = one_line_error(&simulate(&csv, &["--initial", initial]));
        assert!(err.contains(needle), "{initial}: {err}");
    }
    let file = write(&dir, "init.json", r#"{"body_rates": [0, 0, 1]}"#);
    let out = simulate(&csv, &["--initial", file.to_str().unwrap(), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((line["body_rates"][2].as_f64().unwrap() - 1.0).abs() < 1e-9);
}
