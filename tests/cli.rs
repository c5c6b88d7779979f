//! The `wrenchpilot` command line: the verbs, their JSON contracts, and
//! one-line errors with exit code 1.

mod common;

use std::process::{Command, Output};

fn wrenchpilot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_wrenchpilot"))
        .args(args)
        .output()
        .expect("run wrenchpilot")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

fn fails_with(out: &Output, needles: &[&str]) {
    assert_eq!(
        out.status.code(),
        Some(1),
        "stdout {}",
        String::from_utf8_lossy(&out.stdout)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "error is not one line: {err}");
    for n in needles {
        assert!(
            lines[0].contains(n),
            "`{}` does not mention `{n}`",
            lines[0]
        );
    }
}

fn temp_file(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("wrenchpilot-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn shipped_path(name: &str) -> String {
    common::airframes_dir()
        .join(format!("{name}.toml"))
        .to_string_lossy()
        .into_owned()
}

#[test]
fn check_json_has_the_contract_keys() {
    let v = json(&wrenchpilot(&[
        "check",
        "--airframe",
        &shipped_path("quad_x"),
        "--json",
    ]));
    for key in [
        "mass",
        "inertia",
        "inertia_point_mass",
        "effectiveness",
        "hover_thrust",
        "thrust_to_weight",
        "rank",
        "box",
    ] {
        assert!(v.get(key).is_some(), "missing key {key}");
    }
    for key in ["mean", "axes", "center", "half_width"] {
        assert!(v["box"].get(key).is_some(), "missing box.{key}");
    }
    assert_eq!(v["mass"], 0.373);
    assert_eq!(v["rank"], 4);
    assert_eq!(v["effectiveness"].as_array().unwrap().len(), 6);
    assert_eq!(v["effectiveness"][0].as_array().unwrap().len(), 4);
    assert_eq!(v["inertia"][0][0], 1.59e-3);
    // Hover thrust is a quarter of the weight on every rotor.
    for u in v["hover_thrust"].as_array().unwrap() {
        assert!((u.as_f64().unwrap() - 0.373 * 9.81 / 4.0).abs() < 1e-6);
    }
    let ttw = v["thrust_to_weight"].as_f64().unwrap();
    assert!((ttw - 8.0 / (0.373 * 9.81)).abs() < 1e-9);
}

#[test]
fn check_every_shipped_airframe_passes() {
    for name in common::shipped_names() {
        let out = wrenchpilot(&["check", "--airframe", &shipped_path(&name)]);
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(String::from_utf8_lossy(&out.stdout).contains("verdict       flyable"));
    }
}

#[test]
fn check_refuses_bad_files_in_one_line() {
    let malformed = temp_file("malformed.toml", "name = \"x\"\nmass = = 3\n");
    fails_with(
        &wrenchpilot(&["check", "--airframe", malformed.to_str().unwrap()]),
        &["malformed.toml"],
    );
    let missing = temp_file(
        "missing.toml",
        &common::QUAD_TOML.replace("mass = 0.373\n", ""),
    );
    fails_with(
        &wrenchpilot(&["check", "--airframe", missing.to_str().unwrap()]),
        &["missing.toml", "mass"],
    );
    let nan = temp_file(
        "nan.toml",
        &common::QUAD_TOML.replace("mass = 0.373", "mass = nan"),
    );
    fails_with(
        &wrenchpilot(&["check", "--airframe", nan.to_str().unwrap()]),
        &["nan.toml", "mass", "finite"],
    );
    let zero = temp_file(
        "zero.toml",
        &common::QUAD_TOML.replacen("axis = [0.0, 0.0, 1.0]", "axis = [0.0, 0.0, 0.0]", 1),
    );
    fails_with(
        &wrenchpilot(&["check", "--airframe", zero.to_str().unwrap()]),
        &["zero.toml", "rotor[0].axis", "unit length"],
    );
    fails_with(
        &wrenchpilot(&["check", "--airframe", "/nonexistent/x.toml"]),
        &["/nonexistent/x.toml"],
    );
}

#[test]
fn check_reports_unflyable_airframes() {
    // Every rotor spinning the same way: the reaction torques cannot cancel,
    // so there is no hover with zero yaw torque.
    let same_spin = temp_file(
        "same_spin.toml",
        &common::QUAD_TOML.replace("spin = \"cw\"", "spin = \"ccw\""),
    );
    fails_with(
        &wrenchpilot(&["check", "--airframe", same_spin.to_str().unwrap()]),
        &["same_spin.toml", "cannot hover"],
    );
    // Too weak to lift itself.
    let weak = temp_file(
        "weak.toml",
        &common::QUAD_TOML.replace("thrust_max = 2.0", "thrust_max = 0.8"),
    );
    fails_with(
        &wrenchpilot(&["check", "--airframe", weak.to_str().unwrap()]),
        &["weak.toml", "cannot hover"],
    );
    // Barely able to: no headroom left.
    let marginal = temp_file(
        "marginal.toml",
        &common::QUAD_TOML.replace("thrust_max = 2.0", "thrust_max = 0.95"),
    );
    fails_with(
        &wrenchpilot(&["check", "--airframe", marginal.to_str().unwrap()]),
        &["marginal.toml", "without margin"],
    );
    // Both front rotors ccw and both rear ones cw: pitch torque and yaw
    // torque are then proportional (τy = −x = −0.16 α, τz = −α c_q), so the
    // torque rows of F have rank 2 although the vehicle can hover.
    let coupled = common::QUAD_TOML
        .replace(
            "position = [-0.16, 0.16, 0.0]\naxis = [0.0, 0.0, 1.0]\nspin = \"ccw\"",
            "position = [0.16, 0.16, 0.0]\naxis = [0.0, 0.0, 1.0]\nspin = \"ccw\"",
        )
        .replace(
            "position = [0.16, 0.16, 0.0]\naxis = [0.0, 0.0, 1.0]\nspin = \"cw\"",
            "position = [-0.16, 0.16, 0.0]\naxis = [0.0, 0.0, 1.0]\nspin = \"cw\"",
        );
    assert_ne!(coupled, common::QUAD_TOML);
    let coupled = temp_file("coupled.toml", &coupled);
    fails_with(
        &wrenchpilot(&["check", "--airframe", coupled.to_str().unwrap()]),
        &["coupled.toml", "authority", "rank 2"],
    );
}

#[test]
fn allocate_json_contract_and_methods() {
    let quad = shipped_path("quad_x");
    for method in ["qp", "qp-unbounded", "qp-active-set", "pinv"] {
        let v = json(&wrenchpilot(&[
            "allocate",
            "--airframe",
            &quad,
            "--wrench",
            "0,0,3.66,0.01,-0.02,0.003",
            "--method",
            method,
            "--json",
        ]));
        assert_eq!(v["method"], method);
        let thrusts = v["thrusts"].as_array().unwrap();
        assert_eq!(thrusts.len(), 4);
        let residual: Vec<f64> = v["residual"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(residual.len(), 6);
        assert!(
            residual.iter().all(|r| r.abs() < 1e-6),
            "{method}: feasible request missed: {residual:?}"
        );
        let achieved: Vec<f64> = v["achieved"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert!((achieved[2] - 3.66).abs() < 1e-6);
    }
    // Infeasible: the residual reports what could not be allocated.
    let v = json(&wrenchpilot(&[
        "allocate",
        "--airframe",
        &quad,
        "--wrench",
        "0,0,20,0,0,0",
        "--json",
    ]));
    assert!((v["residual"][2].as_f64().unwrap() + 12.0).abs() < 1e-6);
}

#[test]
fn allocate_refuses_bad_wrenches() {
    let quad = shipped_path("quad_x");
    fails_with(
        &wrenchpilot(&["allocate", "--airframe", &quad, "--wrench", "0,0,3"]),
        &["6 comma-separated", "got 3"],
    );
    fails_with(
        &wrenchpilot(&["allocate", "--airframe", &quad, "--wrench", "0,0,x,0,0,0"]),
        &["component 3", "`x`"],
    );
    fails_with(
        &wrenchpilot(&["allocate", "--airframe", &quad, "--wrench", "0,0,NaN,0,0,0"]),
        &["component 3", "not finite"],
    );
    let out = wrenchpilot(&[
        "allocate",
        "--airframe",
        &quad,
        "--wrench",
        "0,0,1,0,0,0",
        "--method",
        "magic",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown allocation method `magic`"));
}

#[test]
fn a_full_disk_on_stdout_is_an_error_not_a_panic() {
    let Ok(full) = std::fs::File::create("/dev/full") else {
        return; // no /dev/full on this system
    };
    let out = Command::new(env!("CARGO_BIN_EXE_wrenchpilot"))
        .args(["check", "--airframe"])
        .arg(common::airframes_dir().join("quad_x.toml"))
        .stdout(full)
        .output()
        .unwrap();
    fails_with(&out, &["writing to stdout", "No space left"]);
}

#[test]
fn out_of_range_flags_are_usage_errors_naming_the_flag() {
    for (flag, value) in [("--rate", "1e9"), ("--rate", "nan"), ("--duration", "0")] {
        let out = wrenchpilot(&["run", flag, value]);
        assert_eq!(out.status.code(), Some(2), "{flag} {value}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(flag) && err.contains("outside") || err.contains(flag),
            "{err}"
        );
    }
}
