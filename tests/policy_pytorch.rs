//! The runtime loads a net exported by PyTorch's own ONNX exporter
//! (`tests/fixtures/pytorch_mlp.onnx`, MatMul+Add layout, exporter glue
//! nodes, a named batch dimension; made by `scripts/make_pytorch_fixture.py`)
//! and reproduces the outputs PyTorch computed (`tests/fixtures/pytorch_mlp.json`).
//! The same weights exported by PyTorch's newer default exporter
//! (`torch.export`-based: Gemm layout, IR 10, opset 20) are
//! `tests/fixtures/pytorch_mlp_dynamo.onnx` and must give the same outputs.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use wrenchpilot::policy::{Engine, NetSpec, OnnxNet, PolicyError, Role};

#[derive(Deserialize)]
struct Vectors {
    input_name: String,
    output_name: String,
    inputs: Vec<Vec<f32>>,
    outputs: Vec<Vec<f32>>,
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// The legacy (TorchScript) export and the `torch.export`-based one.
const FILES: [&str; 2] = ["pytorch_mlp.onnx", "pytorch_mlp_dynamo.onnx"];

fn vectors() -> Vectors {
    let text = std::fs::read_to_string(fixture("pytorch_mlp.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

#[test]
fn pytorch_export_matches_pytorch_outputs() {
    let v = vectors();
    assert_eq!(
        (v.input_name.as_str(), v.output_name.as_str()),
        ("wrench_command", "thrust")
    );
    assert_eq!(v.inputs.len(), v.outputs.len());
    assert!(!v.inputs.is_empty());
    for file in FILES {
        let mut net = OnnxNet::load(
            &fixture(file),
            &NetSpec::named("wrench_command", "thrust", 6, 4),
        )
        .unwrap();
        assert_eq!(net.producer(), "pytorch", "{file}");
        // MatMul + Add with the Unsqueeze/Squeeze glue, and Gemm, read as a
        // dense chain that runs without allocating.
        assert_eq!(net.engine(), Engine::Dense, "{file}");
        let mut out = [0.0f32; 4];
        for (x, expected) in v.inputs.iter().zip(&v.outputs) {
            net.run(x, &mut out).unwrap();
            for (a, b) in out.iter().zip(expected) {
                assert!(
                    (a - b).abs() <= 1e-5,
                    "{file}, input {x:?}: runtime {out:?}, PyTorch {expected:?}"
                );
            }
        }
    }
}

#[test]
fn pytorch_export_runs_batched() {
    let v = vectors();
    let batch = v.inputs.len();
    let mut net = OnnxNet::load_batched(
        &fixture("pytorch_mlp.onnx"),
        &NetSpec::named("wrench_command", "thrust", 6, 4),
        batch,
    )
    .unwrap();
    let x: Vec<f32> = v.inputs.concat();
    let mut out = vec![0.0f32; batch * 4];
    net.run(&x, &mut out).unwrap();
    for (a, b) in out.iter().zip(v.outputs.concat()) {
        assert!((a - b).abs() <= 1e-5, "tract {a}, PyTorch {b}");
    }
}

#[test]
fn pytorch_export_with_other_expectations_is_refused() {
    for file in FILES {
        let path = fixture(file);
        let err =
            OnnxNet::load(&path, &NetSpec::named("wrench_command", "thrust", 7, 4)).unwrap_err();
        assert!(
            matches!(
                err,
                PolicyError::Width {
                    role: Role::Input,
                    expected: 7,
                    found: 6,
                    ..
                }
            ),
            "{err}"
        );
        assert!(
            err.to_string()
                .ends_with("input `wrench_command` has width 6, expected 7"),
            "{err}"
        );
        let err =
            OnnxNet::load(&path, &NetSpec::named("wrench_command", "thrusts", 6, 4)).unwrap_err();
        assert!(
            err.to_string()
                .ends_with("has no output named `thrusts` (outputs: `thrust`)"),
            "{err}"
        );
    }
}
