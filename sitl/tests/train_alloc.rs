//! A short allocation training end to end: labels, Adam, ONNX export, the
//! runtime loading it through its metadata, and refusals of mismatched files.

use std::path::{Path, PathBuf};

use wrenchpilot::Airframe;
use wrenchpilot::allocation::{AllocationProblem, Allocator, MinNormAllocator, QpExpert};
use wrenchpilot::policy::{AllocationKind, AllocationMeta, BundleError, NetAllocator};
use wrenchpilot::wrench::Wrench;
use wrenchpilot_sitl::train::alloc::{LinearFit, TrainAllocOptions, train_allocation};

fn airframe_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../params/airframes/{name}.toml"))
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "wrenchpilot-train-alloc-{tag}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn short_constrained_training_reaches_a_stated_accuracy_and_loads_in_the_runtime() {
    let out = temp_dir("constrained");
    let mut opts = TrainAllocOptions::defaults(airframe_path("quad_x"), true, out.clone());
    opts.samples = 20_000;
    opts.eval_samples = 5_000;
    opts.supervised.epochs = 6;
    opts.supervised.batch = 128;
    let mut epochs = 0;
    let outcome = train_allocation(&opts, |_| {}, |_| epochs += 1).unwrap();
    assert_eq!(epochs, 6);
    // Stated target for this small run: mean error under 2 % of the thrust range.
    assert!(outcome.accuracy.mean_abs < 2e-2, "{:?}", outcome.accuracy);
    for f in [
        "allocation_constrained.onnx",
        "allocation_constrained.toml",
        "allocation_constrained_accuracy.toml",
        "allocation_constrained_curve.csv",
        "allocation_constrained_curve.png",
        "checkpoints/allocation_constrained.safetensors",
        "checkpoints/allocation_constrained.toml",
    ] {
        assert!(out.join(f).exists(), "missing {f}");
    }
    // The runtime loads it and allocates close to the bounded expert.
    let af = Airframe::load(&airframe_path("quad_x")).unwrap();
    let mut net = NetAllocator::load(&out, AllocationKind::Constrained, &af).unwrap();
    let mut qp = QpExpert::bounded(AllocationProblem::from_airframe(&af)).unwrap();
    let w = Wrench::from_array([0.0, 0.0, 4.0, 0.02, -0.01, 0.005]);
    let (a, b) = (net.allocate(&w).unwrap(), qp.allocate(&w).unwrap());
    for i in 0..4 {
        assert!(
            (a.thrusts[i] - b.thrusts[i]).abs() < 0.1 * 2.0,
            "rotor {i}: net {} vs qp {}",
            a.thrusts[i],
            b.thrusts[i]
        );
    }
}

#[test]
fn exact_linear_net_through_the_runtime_and_refusals() {
    let out = temp_dir("unconstrained");
    let mut opts = TrainAllocOptions::defaults(airframe_path("hex_x"), false, out.clone());
    opts.samples = 2_000;
    opts.eval_samples = 5_000;
    assert_eq!(opts.linear_fit, LinearFit::LeastSquares);
    let outcome = train_allocation(&opts, |_| {}, |_| {}).unwrap();
    assert!(
        outcome.accuracy.max_abs < 2e-6 && outcome.accuracy.mean_abs < 1e-6,
        "{:?}",
        outcome.accuracy
    );
    let af = Airframe::load(&airframe_path("hex_x")).unwrap();
    let mut net = NetAllocator::load(&out, AllocationKind::Unconstrained, &af).unwrap();
    let mut exact = MinNormAllocator::new(AllocationProblem::from_airframe(&af));
    let w = Wrench::from_array([0.0, 0.0, 4.5, 0.05, -0.03, 0.01]);
    let (a, b) = (net.allocate(&w).unwrap(), exact.allocate(&w).unwrap());
    for i in 0..6 {
        assert!(
            (a.thrusts[i] - b.thrusts[i]).abs() < 1e-5,
            "rotor {i}: {} vs {}",
            a.thrusts[i],
            b.thrusts[i]
        );
    }
    // Another airframe: refused by name.
    let quad = Airframe::load(&airframe_path("quad_x")).unwrap();
    let err = NetAllocator::load(&out, AllocationKind::Unconstrained, &quad)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("allocation.toml") && err.contains("`hex_x`"),
        "{err}"
    );
    // Same name, edited file: refused by checksum.
    let edited = out.join("hex_x.toml");
    std::fs::write(
        &edited,
        std::fs::read_to_string(airframe_path("hex_x"))
            .unwrap()
            .replace("mass = 0.421", "mass = 0.431"),
    )
    .unwrap();
    let err = NetAllocator::load(
        &out,
        AllocationKind::Unconstrained,
        &Airframe::load(&edited).unwrap(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(err.contains("SHA-256"), "{err}");
    // A tampered ONNX file: refused by checksum.
    let onnx = out.join("allocation.onnx");
    let mut bytes = std::fs::read(&onnx).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&onnx, &bytes).unwrap();
    let err = NetAllocator::load(&out, AllocationKind::Unconstrained, &af)
        .err()
        .unwrap();
    assert!(
        matches!(err, BundleError::Invalid { .. }) && err.to_string().contains("allocation.onnx"),
        "{err}"
    );
    // Missing constrained net: an I/O error naming the file.
    let err = NetAllocator::load(&out, AllocationKind::Constrained, &af)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("allocation_constrained.toml"), "{err}");
    // Metadata with an unknown field is refused.
    let meta_path = AllocationMeta::path(&out, AllocationKind::Unconstrained);
    let text = std::fs::read_to_string(&meta_path).unwrap();
    std::fs::write(&meta_path, format!("extra = 1\n{text}")).unwrap();
    assert!(AllocationMeta::load(&meta_path).is_err());
}
