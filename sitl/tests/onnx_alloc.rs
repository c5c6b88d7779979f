//! Heap allocations per `OnnxNet::run` call, watched by a counting global
//! allocator. Every net we export is a dense chain, so it must run on the
//! allocation-free engine (tract 0.23 itself allocates about two buffers per
//! ONNX operator per run) and allocate nothing per call, single-sample and
//! batched.

use wrenchpilot::policy::{Engine, NetSpec, OnnxNet};
use wrenchpilot_sitl::nn::Activation;
use wrenchpilot_sitl::onnx::{self, DenseLayerWeights, ExportSpec};
use wrenchpilot_testutil::{CountingAllocator, allocations};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn spec(widths: &[usize], hidden: Activation, last: Activation) -> ExportSpec {
    let layers = widths
        .windows(2)
        .enumerate()
        .map(|(i, w)| DenseLayerWeights {
            inputs: w[0],
            outputs: w[1],
            weight: (0..w[0] * w[1])
                .map(|k| ((k * 37 % 101) as f32 / 101.0 - 0.5) / (w[0] as f32).sqrt())
                .collect(),
            bias: (0..w[1]).map(|k| (k % 7) as f32 * 0.05).collect(),
            activation: if i + 2 == widths.len() { last } else { hidden }.into(),
        })
        .collect();
    ExportSpec::new("x", "y", layers)
}

#[test]
fn exported_nets_run_without_allocating() {
    let dir = std::env::temp_dir().join(format!("wrenchpilot-onnx-alloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let nets = [
        (
            "identity 6→32→4",
            spec(&[6, 32, 4], Activation::Identity, Activation::Identity),
        ),
        (
            "tanh 15→32→24→6",
            spec(&[15, 32, 24, 6], Activation::Tanh, Activation::Tanh),
        ),
        (
            "leaky 6→100→100→100→6",
            spec(
                &[6, 100, 100, 100, 6],
                Activation::LEAKY_RELU,
                Activation::Identity,
            ),
        ),
    ];
    for (k, (name, spec)) in nets.iter().enumerate() {
        let path = dir.join(format!("net{k}.onnx"));
        onnx::write(spec, &path).unwrap();
        for batch in [1, 64] {
            let mut net = OnnxNet::load_batched(
                &path,
                &NetSpec::widths(spec.input_width(), spec.output_width()),
                batch,
            )
            .unwrap();
            assert_eq!(net.engine(), Engine::Dense, "{name}");
            let mut out = vec![0.0; batch * spec.output_width()];
            let inputs: Vec<Vec<f32>> = (0..50)
                .map(|i| {
                    (0..batch * spec.input_width())
                        .map(|j| ((i * 13 + j * 7) % 23) as f32 / 11.5 - 1.0)
                        .collect()
                })
                .collect();
            net.run(&inputs[0], &mut out).unwrap();
            let before = allocations();
            for x in &inputs {
                net.run(x, &mut out).unwrap();
            }
            let used = allocations() - before;
            assert_eq!(
                used, 0,
                "{name}, batch {batch}: {used} allocations in 50 runs"
            );
            // And the numbers are the reference forward pass's.
            let x = &inputs[7];
            net.run(x, &mut out).unwrap();
            let expect = onnx::forward_reference(spec, x).unwrap();
            for (a, b) in out.iter().zip(&expect) {
                assert!((a - b).abs() <= 1e-5, "{name}, batch {batch}: {a} vs {b}");
            }
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
