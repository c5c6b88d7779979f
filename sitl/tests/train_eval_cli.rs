//! `wrenchpilot-sitl train` writes a complete bundle that `eval` (and the
//! runtime's `Bundle::load`) accepts; a tampered controller is refused.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_wrenchpilot-sitl")
}

#[test]
fn train_writes_a_bundle_that_eval_flies() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::env::temp_dir().join(format!("wrenchpilot-train-cli-{}", std::process::id()));
    let status = Command::new(bin())
        .args(["train", "--airframe"])
        .arg(root.join("params/airframes/quad_x.toml"))
        .args([
            "--n-envs",
            "32",
            "--rollout-steps",
            "8",
            "--epochs",
            "1",
            "--max-steps",
            "256",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    for f in [
        "controller.onnx",
        "bundle.toml",
        "allocation.onnx",
        "allocation.toml",
        "learning_curve.csv",
        "learning_curve.png",
        "controller_checkpoint/actor.safetensors",
        "controller_checkpoint/critic.toml",
        "controller_checkpoint/ppo.toml",
        "controller_checkpoint/env.safetensors",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    // A few PPO steps do not make a controller that flies: eval prints its
    // report and fails, unless told what success it may accept.
    let fails = Command::new(bin())
        .args(["eval", "--bundle"])
        .arg(&out)
        .args(["--episodes", "3", "--duration", "5", "--json"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&fails.stderr);
    assert_eq!(fails.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("below --min-success"), "{stderr}");
    assert!(serde_json::from_slice::<Value>(&fails.stdout).is_ok());
    let eval = Command::new(bin())
        .args(["eval", "--bundle"])
        .arg(&out)
        .args([
            "--episodes",
            "3",
            "--duration",
            "5",
            "--min-success",
            "0",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    let v: Value = serde_json::from_slice(&eval.stdout).unwrap();
    for key in [
        "success_rate",
        "final_error_mean",
        "final_error_p95",
        "settling_time_mean",
    ] {
        assert!(v.get(key).is_some(), "no key {key} in {v}");
    }
    assert_eq!(v["episodes"], 3);
    // A controller that is not the one the bundle records is refused.
    let path = out.join("controller.onnx");
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    std::fs::write(&path, bytes).unwrap();
    let bad = Command::new(bin())
        .args(["eval", "--bundle"])
        .arg(&out)
        .args(["--episodes", "1", "--duration", "5"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("controller.onnx has SHA-256"), "{err}");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn absurd_numbers_are_usage_errors_not_panics() {
    for args in [
        &["eval", "--bundle", "models/quad_x", "--episodes", "0"][..],
        &["eval", "--bundle", "models/quad_x", "--duration", "2"],
        &["fly", "--rate", "1e9"],
        &[
            "train",
            "--airframe",
            "x.toml",
            "--out",
            "o",
            "--rollout-steps",
            "0",
        ],
        &[
            "train",
            "--airframe",
            "x.toml",
            "--out",
            "o",
            "--n-envs",
            "100000000000",
        ],
        &[
            "train-alloc",
            "--airframe",
            "x.toml",
            "--out",
            "o",
            "--samples",
            "0",
        ],
    ] {
        let out = std::process::Command::new(bin())
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("is outside"), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}
