//! ONNX export (`wrenchpilot_sitl::onnx`) against the runtime import
//! (`wrenchpilot::policy::OnnxNet`, tract): exported nets give the outputs of
//! the reference forward pass, and models that do not match what the caller
//! expects — or are not models at all — are refused with errors that name
//! the file and the offending input or output.

use std::path::{Path, PathBuf};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::policy::{NetSpec, OnnxNet, PolicyError, Role};
use wrenchpilot_sitl::nn::Activation;
use wrenchpilot_sitl::onnx::{self, DenseLayerWeights, ExportSpec};

/// A fresh directory for this test's files.
fn scratch(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("wrenchpilot-onnx-{}-{test}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A random net of the given widths, weights uniform in ±1/√inputs (so
/// activations stay of order one), biases in ±0.5.
fn random_spec(
    rng: &mut StdRng,
    input: &str,
    output: &str,
    widths: &[usize],
    hidden: Activation,
    last: Activation,
) -> ExportSpec {
    let layers = widths
        .windows(2)
        .enumerate()
        .map(|(i, w)| {
            let scale = 1.0 / (w[0] as f32).sqrt();
            DenseLayerWeights {
                inputs: w[0],
                outputs: w[1],
                weight: (0..w[0] * w[1])
                    .map(|_| rng.random_range(-scale..scale))
                    .collect(),
                bias: (0..w[1]).map(|_| rng.random_range(-0.5..0.5)).collect(),
                activation: if i + 2 == widths.len() { last } else { hidden }.into(),
            }
        })
        .collect();
    ExportSpec::new(input, output, layers)
}

fn random_inputs(rng: &mut StdRng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-2.0..2.0)).collect()
}

/// The three shapes of DESIGN.md §7: the unconstrained allocation net, the
/// controller and the constrained allocation net.
fn design_nets(rng: &mut StdRng) -> Vec<(&'static str, ExportSpec)> {
    vec![
        (
            "identity_6_32_4",
            random_spec(
                rng,
                "wrench_command",
                "thrust",
                &[6, 32, 4],
                Activation::Identity,
                Activation::Identity,
            ),
        ),
        (
            "tanh_15_32_24_6",
            random_spec(
                rng,
                "observation",
                "action",
                &[15, 32, 24, 6],
                Activation::Tanh,
                Activation::Tanh,
            ),
        ),
        (
            "leaky_6_100x3_6",
            random_spec(
                rng,
                "wrench_command",
                "thrust",
                &[6, 100, 100, 100, 6],
                Activation::LEAKY_RELU,
                Activation::Identity,
            )
            .with_metadata("kind", "constrained_allocation")
            .with_metadata("observation_layout", "box coordinates c[0..6]"),
        ),
    ]
}

fn spec_of(spec: &ExportSpec) -> NetSpec {
    NetSpec::named(
        &spec.input_name,
        &spec.output_name,
        spec.input_width(),
        spec.output_width(),
    )
}

#[test]
fn tract_reproduces_the_reference_forward_pass() {
    let mut rng = StdRng::seed_from_u64(7);
    let dir = scratch("parity");
    for (name, spec) in design_nets(&mut rng) {
        let path = dir.join(format!("{name}.onnx"));
        onnx::write(&spec, &path).unwrap();
        let mut net = OnnxNet::load(&path, &spec_of(&spec)).unwrap();
        assert_eq!(net.producer(), onnx::PRODUCER);
        assert_eq!(net.batch(), 1);
        let mut out = vec![0.0; spec.output_width()];
        let mut worst = 0.0f32;
        for _ in 0..200 {
            let x = random_inputs(&mut rng, spec.input_width());
            net.run(&x, &mut out).unwrap();
            let reference = onnx::forward_reference(&spec, &x).unwrap();
            for (a, b) in out.iter().zip(&reference) {
                worst = worst.max((a - b).abs());
            }
        }
        println!("{name}: max |tract - reference| = {worst:e}");
        assert!(
            worst <= 1e-6,
            "{name}: tract differs from the reference by {worst}"
        );
    }
}

#[test]
fn a_batched_plan_matches_the_reference_row_by_row() {
    let mut rng = StdRng::seed_from_u64(8);
    let dir = scratch("batched");
    let (_, spec) = design_nets(&mut rng).remove(2);
    let path = dir.join("leaky.onnx");
    onnx::write(&spec, &path).unwrap();
    let batch = 8;
    let mut net = OnnxNet::load_batched(&path, &spec_of(&spec), batch).unwrap();
    assert_eq!(net.metadata("kind"), Some("constrained_allocation"));
    assert_eq!(net.metadata("missing"), None);
    let x = random_inputs(&mut rng, batch * spec.input_width());
    let mut out = vec![0.0; batch * spec.output_width()];
    net.run(&x, &mut out).unwrap();
    let reference = onnx::forward_reference(&spec, &x).unwrap();
    assert_eq!(reference.len(), out.len());
    for (k, (a, b)) in out.iter().zip(&reference).enumerate() {
        assert!((a - b).abs() <= 1e-6, "value {k}: {a} vs {b}");
    }
    // A batch-1 input is the wrong length for this plan.
    let err = net.run(&x[..spec.input_width()], &mut out).unwrap_err();
    assert!(
        matches!(
            err,
            PolicyError::InputLength {
                expected: 48,
                found: 6
            }
        ),
        "{err}"
    );
}

#[test]
fn a_model_of_the_wrong_input_width_is_refused_by_name() {
    let mut rng = StdRng::seed_from_u64(9);
    let dir = scratch("width");
    let spec = random_spec(
        &mut rng,
        "wrench_command",
        "thrust",
        &[7, 16, 4],
        Activation::Tanh,
        Activation::Identity,
    );
    let path = dir.join("allocation.onnx");
    onnx::write(&spec, &path).unwrap();
    let err = OnnxNet::load(&path, &NetSpec::named("wrench_command", "thrust", 6, 4)).unwrap_err();
    match &err {
        PolicyError::Width {
            role: Role::Input,
            name,
            expected: 6,
            found: 7,
            ..
        } => {
            assert_eq!(name, "wrench_command")
        }
        other => panic!("unexpected error {other:?}"),
    }
    assert_eq!(
        err.to_string(),
        format!(
            "{}: input `wrench_command` has width 7, expected 6",
            path.display()
        )
    );
    // The output width is checked too.
    let err = OnnxNet::load(&path, &NetSpec::named("wrench_command", "thrust", 7, 5)).unwrap_err();
    assert!(
        matches!(
            &err,
            PolicyError::Width {
                role: Role::Output,
                expected: 5,
                found: 4,
                ..
            }
        ),
        "{err}"
    );
    assert!(
        err.to_string()
            .ends_with("output `thrust` has width 4, expected 5"),
        "{err}"
    );
}

#[test]
fn a_model_with_a_renamed_output_or_input_is_refused_by_name() {
    let mut rng = StdRng::seed_from_u64(10);
    let dir = scratch("names");
    let spec = random_spec(
        &mut rng,
        "wrench_command",
        "thrust_cmd",
        &[6, 8, 4],
        Activation::Tanh,
        Activation::Identity,
    );
    let path = dir.join("allocation.onnx");
    onnx::write(&spec, &path).unwrap();
    let err = OnnxNet::load(&path, &NetSpec::named("wrench_command", "thrust", 6, 4)).unwrap_err();
    match &err {
        PolicyError::NoSuchOutput { name, found, .. } => {
            assert_eq!(name, "thrust");
            assert_eq!(found, &["thrust_cmd".to_string()]);
        }
        other => panic!("unexpected error {other:?}"),
    }
    assert_eq!(
        err.to_string(),
        format!(
            "{}: has no output named `thrust` (outputs: `thrust_cmd`)",
            path.display()
        )
    );
    let err = OnnxNet::load(&path, &NetSpec::named("observation", "thrust_cmd", 6, 4)).unwrap_err();
    assert!(
        matches!(&err, PolicyError::NoSuchInput { name, .. } if name == "observation"),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("has no input named `observation` (inputs: `wrench_command`)"),
        "{err}"
    );
    // Without names only the widths are checked, and this net loads.
    let net = OnnxNet::load(&path, &NetSpec::widths(6, 4)).unwrap();
    assert_eq!(net.input_name(), "wrench_command");
    assert_eq!(net.output_name(), "thrust_cmd");
}

/// Loading must return an error, never panic.
fn load_bytes(bytes: &[u8]) -> PolicyError {
    OnnxNet::from_bytes(
        Path::new("models/bad/allocation.onnx"),
        bytes,
        &NetSpec::widths(6, 4),
        1,
    )
    .unwrap_err()
}

#[test]
fn truncated_or_garbage_files_are_clean_errors() {
    let mut rng = StdRng::seed_from_u64(11);
    let spec = random_spec(
        &mut rng,
        "wrench_command",
        "thrust",
        &[6, 32, 4],
        Activation::Tanh,
        Activation::Identity,
    );
    let bytes = onnx::to_bytes(&spec).unwrap();
    // Every truncation point in the first bytes and a spread over the rest.
    let cuts: Vec<usize> = (0..64).chain((64..bytes.len()).step_by(97)).collect();
    for cut in cuts {
        let err = load_bytes(&bytes[..cut]);
        assert!(
            err.to_string().starts_with("models/bad/allocation.onnx: "),
            "cut {cut}: {err}"
        );
    }
    let garbage: Vec<u8> = (0..4096).map(|_| rng.random()).collect();
    let err = load_bytes(&garbage);
    assert!(
        matches!(
            err,
            PolicyError::Decode { .. } | PolicyError::NoGraph { .. } | PolicyError::Tract { .. }
        ),
        "{err}"
    );
    assert!(matches!(load_bytes(b""), PolicyError::NoGraph { .. }));
    assert!(matches!(
        load_bytes(b"not an onnx file at all\n"),
        PolicyError::Decode { .. }
    ));
    let missing = scratch("missing").join("nothing.onnx");
    let err = OnnxNet::load(&missing, &NetSpec::widths(6, 4)).unwrap_err();
    assert!(matches!(err, PolicyError::Io { .. }), "{err}");
    assert!(err.to_string().contains("nothing.onnx"), "{err}");
    // The intact file still loads.
    OnnxNet::from_bytes(Path::new("ok.onnx"), &bytes, &NetSpec::widths(6, 4), 1).unwrap();
}

#[test]
fn run_rejects_bad_lengths_and_non_finite_values() {
    let mut rng = StdRng::seed_from_u64(12);
    let dir = scratch("run");
    let mut spec = random_spec(
        &mut rng,
        "x",
        "y",
        &[3, 4, 2],
        Activation::Identity,
        Activation::Identity,
    );
    // A weight past MAX_ABS_WEIGHT is no trained net: refused at load.
    spec.layers[0].weight[0] = 3e38;
    let path = dir.join("absurd.onnx");
    onnx::write(&spec, &path).unwrap();
    let err = OnnxNet::load(&path, &NetSpec::named("x", "y", 3, 2)).unwrap_err();
    assert!(
        matches!(err, PolicyError::BadWeight { index: 0, .. }),
        "{err}"
    );
    // The largest weight allowed, with a huge (finite) input, overflows f32
    // in the hidden layer, and so in the output.
    spec.layers[0].weight[0] = wrenchpilot::policy::MAX_ABS_WEIGHT;
    let path = dir.join("overflow.onnx");
    onnx::write(&spec, &path).unwrap();
    let mut net = OnnxNet::load(&path, &NetSpec::named("x", "y", 3, 2)).unwrap();
    let mut out = [0.0f32; 2];
    assert!(matches!(
        net.run(&[0.0; 2], &mut out),
        Err(PolicyError::InputLength {
            expected: 3,
            found: 2
        })
    ));
    assert!(matches!(
        net.run(&[0.0; 3], &mut [0.0; 3]),
        Err(PolicyError::OutputLength {
            expected: 2,
            found: 3
        })
    ));
    let err = net.run(&[0.0, f32::NAN, 0.0], &mut out).unwrap_err();
    assert!(
        matches!(err, PolicyError::NonFiniteInput { index: 1, .. }),
        "{err}"
    );
    let err = net.run(&[1e36, 0.0, 0.0], &mut out).unwrap_err();
    assert!(
        err.to_string()
            .starts_with(&format!("{}: output[0] is ", path.display())),
        "{err}"
    );
    match err {
        PolicyError::NonFiniteOutput {
            index: 0, value, ..
        } => assert!(!value.is_finite()),
        other => panic!("unexpected error {other:?}"),
    }
    // The net keeps working after errors.
    let x = [0.1, -0.2, 0.3];
    let mut small = spec.clone();
    small.layers[0].weight[0] = 0.5;
    let small_path = dir.join("small.onnx");
    onnx::write(&small, &small_path).unwrap();
    let mut net = OnnxNet::load(&small_path, &NetSpec::named("x", "y", 3, 2)).unwrap();
    assert!(net.run(&[f32::INFINITY; 3], &mut out).is_err());
    net.run(&x, &mut out).unwrap();
    let reference = onnx::forward_reference(&small, &x).unwrap();
    assert!((out[0] - reference[0]).abs() <= 1e-6 && (out[1] - reference[1]).abs() <= 1e-6);
}

#[test]
fn invalid_specs_are_not_written() {
    let mut rng = StdRng::seed_from_u64(13);
    let dir = scratch("invalid");
    let mut spec = random_spec(
        &mut rng,
        "x",
        "y",
        &[3, 4, 2],
        Activation::Tanh,
        Activation::Identity,
    );
    spec.layers[0].bias[2] = f32::INFINITY;
    let path = dir.join("bad.onnx");
    let err = onnx::write(&spec, &path).unwrap_err();
    assert!(matches!(
        err,
        onnx::ExportError::NonFinite {
            layer: 0,
            what: onnx::Param::Bias,
            index: 2,
            ..
        }
    ));
    assert!(!path.exists());
    let zero = OnnxNet::load(&path, &NetSpec::widths(0, 2)).unwrap_err();
    assert!(matches!(zero, PolicyError::InvalidSpec { .. }), "{zero}");
}

/// Writes the three design nets and their test vectors (inputs and the
/// reference outputs) for `scripts/check_onnx.py`, into
/// `$WRENCHPILOT_ONNX_OUT` (default: a temporary directory):
/// `cargo test -p wrenchpilot-sitl --test onnx_export -- --ignored write_check_vectors`.
#[test]
#[ignore = "writes files for scripts/check_onnx.py"]
fn write_check_vectors() {
    let dir = std::env::var_os("WRENCHPILOT_ONNX_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| scratch("check"));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = StdRng::seed_from_u64(14);
    for (name, spec) in design_nets(&mut rng) {
        let batch = 16;
        let x = random_inputs(&mut rng, batch * spec.input_width());
        let y = onnx::forward_reference(&spec, &x).unwrap();
        onnx::write(&spec, dir.join(format!("{name}.onnx"))).unwrap();
        let rows = |v: &[f32], w: usize| v.chunks(w).map(|r| r.to_vec()).collect::<Vec<_>>();
        let vectors = serde_json::json!({
            "input_name": spec.input_name,
            "output_name": spec.output_name,
            "inputs": rows(&x, spec.input_width()),
            "outputs": rows(&y, spec.output_width()),
        });
        std::fs::write(
            dir.join(format!("{name}.json")),
            serde_json::to_string_pretty(&vectors).unwrap(),
        )
        .unwrap();
        println!("wrote {}", dir.join(format!("{name}.onnx")).display());
    }
}
