//! The binary as `cargo install` leaves it: run from a directory outside the
//! checkout, it finds the shipped defaults through `--root` or
//! `WRENCHPILOT_ROOT`, and without either says what it looked for.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_wrenchpilot-sitl")
}

fn checkout() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .unwrap()
}

/// A scratch directory that is not inside the checkout.
fn elsewhere(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("wp-installed-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    assert!(
        !dir.starts_with(checkout()),
        "the temp dir is inside the checkout"
    );
    dir
}

fn fly_from(dir: &Path, root: Option<&Path>, env_root: Option<&Path>) -> std::process::Output {
    let mut c = Command::new(bin());
    c.current_dir(dir).env_remove("WRENCHPILOT_ROOT");
    if let Some(r) = root {
        c.arg("--root").arg(r);
    }
    if let Some(r) = env_root {
        c.env("WRENCHPILOT_ROOT", r);
    }
    c.args(["fly", "--duration", "1", "--json"])
        .output()
        .unwrap()
}

#[test]
fn outside_the_checkout_without_a_root_the_error_says_where_it_looked() {
    let dir = elsewhere("none");
    let out = fly_from(&dir, None, None);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no shipped files"), "{err}");
    assert!(err.contains(&dir.display().to_string()), "{err}");
    assert!(err.contains("--root"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_root_that_is_not_a_checkout_is_named() {
    let dir = elsewhere("bad-root");
    let out = fly_from(&dir, Some(&dir), None);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--root") && err.contains("not a wrenchpilot checkout"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn outside_the_checkout_root_flag_or_env_flies_the_shipped_quad() {
    let dir = elsewhere("root");
    for (flag, env) in [(Some(checkout()), None), (None, Some(checkout()))] {
        let out = fly_from(&dir, flag.as_deref(), env.as_deref());
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["end"]["kind"], "completed", "{text}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
