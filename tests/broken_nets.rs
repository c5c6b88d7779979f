//! Broken controllers are refused before they fly (issue #12): a bundle
//! with one NaN bias, an absurd weight, or a controller without its output
//! squashing, each with its checksum updated so that only the net itself
//! is wrong. The shipped bundle passes the same checks (probe flights
//! included).

use std::path::{Path, PathBuf};

use wrenchpilot::Airframe;
use wrenchpilot::daemon::{ValidationError, validate_bundle};
use wrenchpilot::policy::{DenseActivation, DenseLayerWeights, PolicyError};
use wrenchpilot_sitl::fly::tamper;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn quad() -> Airframe {
    Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap()
}

fn shipped_bundle() -> PathBuf {
    root().join("models/quad_x")
}

fn bundle_with_controller(tag: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("wp-broken-{tag}-{}", std::process::id()));
    tamper::bundle_with_controller(&shipped_bundle(), &dir, bytes).unwrap()
}

fn shipped_layers() -> Vec<DenseLayerWeights> {
    tamper::controller_layers(&shipped_bundle()).unwrap()
}

fn export(layers: Vec<DenseLayerWeights>) -> Vec<u8> {
    tamper::controller_bytes(layers).unwrap()
}

fn refuse(dir: &Path) -> ValidationError {
    match validate_bundle(&quad(), dir) {
        Ok(_) => panic!("{} was accepted", dir.display()),
        Err(e) => e,
    }
}

#[test]
fn the_shipped_bundle_re_exported_passes() {
    let dir = bundle_with_controller("same", &export(shipped_layers()));
    let (_, check) = validate_bundle(&quad(), &dir).unwrap();
    assert_eq!(
        check.probe_flights.len(),
        wrenchpilot::daemon::PROBE_FLIGHTS
    );
    assert!(check.probe_flights.iter().all(|f| f.passed()));
    // The same flights with the height decoupling, as the daemon flies.
    assert_eq!(
        check.decoupled_probe_flights.len(),
        wrenchpilot::daemon::PROBE_FLIGHTS
    );
    assert!(check.decoupled_probe_flights.iter().all(|f| f.passed()));
}

#[test]
fn a_nan_bias_is_refused_naming_the_weight() {
    let bytes = tamper::nan_bias_controller(&shipped_bundle()).unwrap();
    let dir = bundle_with_controller("nan", &bytes);
    let e = refuse(&dir);
    assert!(
        matches!(
            &e,
            ValidationError::Bundle(wrenchpilot::policy::BundleError::Net(
                PolicyError::BadWeight { index: 3, value, .. }
            )) if value.is_nan()
        ),
        "{e}"
    );
    assert!(e.to_string().contains("controller.onnx"), "{e}");
}

#[test]
fn an_absurd_weight_is_refused() {
    let mut layers = shipped_layers();
    layers[1].weight[7] = 1e6;
    let dir = bundle_with_controller("huge", &export(layers));
    let e = refuse(&dir).to_string();
    assert!(
        e.contains("1000000") && e.contains("not a trained net"),
        "{e}"
    );
}

#[test]
fn a_controller_without_its_output_tanh_is_refused_by_its_probe_flights() {
    let mut layers = shipped_layers();
    let last = layers.last_mut().unwrap();
    assert_eq!(last.activation, DenseActivation::Tanh);
    last.activation = DenseActivation::Identity;
    // Box axis 3 is τx (canonical box): a full roll torque.
    last.bias[3] = 50.0;
    let dir = bundle_with_controller("notanh", &export(layers));
    let e = refuse(&dir);
    assert!(
        matches!(e, ValidationError::ProbeFlight { .. }),
        "expected a failed probe flight, got: {e}"
    );
    assert!(e.to_string().contains("does not hold hover"), "{e}");
}

#[cfg(unix)]
#[test]
fn files_that_never_end_are_refused_at_once() {
    // A controller that is a symlink to /dev/zero, an allocation net that
    // is a FIFO, an airframe that is /dev/zero: each an immediate error
    // naming the file (no read, no hang, no memory growth).
    let dir = bundle_with_controller("zero", &export(shipped_layers()));
    let onnx = dir.join("controller.onnx");
    std::fs::remove_file(&onnx).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &onnx).unwrap();
    let e = refuse(&dir).to_string();
    assert!(
        e.contains("controller.onnx") && e.contains("not a regular file (a character device)"),
        "{e}"
    );

    let dir = bundle_with_controller("fifo", &export(shipped_layers()));
    let alloc = dir.join("allocation.onnx");
    std::fs::remove_file(&alloc).unwrap();
    let made = std::process::Command::new("mkfifo")
        .arg(&alloc)
        .status()
        .is_ok_and(|s| s.success());
    if made {
        let e = refuse(&dir).to_string();
        assert!(e.contains("allocation.onnx") && e.contains("a FIFO"), "{e}");
    }

    let e = Airframe::load(Path::new("/dev/zero"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/dev/zero") && e.contains("character device"),
        "{e}"
    );
}
