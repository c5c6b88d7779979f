//! Heap allocations per `OnnxNet::run` call, watched by a counting global
//! allocator. tract 0.23 allocates the output tensor of every operator it
//! evaluates, so a run is not allocation-free; this test pins the count
//! (about two per ONNX operator, the same on every call once warm, nothing
//! that grows) so a regression shows.

use wrenchpilot::policy::{NetSpec, OnnxNet};
use wrenchpilot_sitl::nn::Activation;
use wrenchpilot_sitl::onnx::{self, DenseLayer, ExportSpec};
use wrenchpilot_testutil::{CountingAllocator, allocations};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn spec(widths: &[usize], hidden: Activation, last: Activation) -> ExportSpec {
    let layers = widths
        .windows(2)
        .enumerate()
        .map(|(i, w)| DenseLayer {
            inputs: w[0],
            outputs: w[1],
            weight: (0..w[0] * w[1])
                .map(|k| ((k * 37 % 101) as f32 / 101.0 - 0.5) / (w[0] as f32).sqrt())
                .collect(),
            bias: (0..w[1]).map(|k| (k % 7) as f32 * 0.05).collect(),
            activation: if i + 2 == widths.len() { last } else { hidden },
        })
        .collect();
    ExportSpec::new("x", "y", layers)
}

#[test]
fn allocations_per_run_are_few_and_constant() {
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
        let mut net = OnnxNet::load(
            &path,
            &NetSpec::widths(spec.input_width(), spec.output_width()),
        )
        .unwrap();
        let mut out = vec![0.0; spec.output_width()];
        let inputs: Vec<Vec<f32>> = (0..100)
            .map(|i| {
                (0..spec.input_width())
                    .map(|j| ((i * 13 + j * 7) % 23) as f32 / 11.5 - 1.0)
                    .collect()
            })
            .collect();
        // Warm-up: the first runs set up lazily (tract caches scratch space
        // and kernel choices).
        for x in &inputs[..10] {
            net.run(x, &mut out).unwrap();
        }
        let mut counts = Vec::with_capacity(inputs.len());
        for x in &inputs {
            let before = allocations();
            net.run(x, &mut out).unwrap();
            counts.push(allocations() - before);
        }
        let per_call = counts[0];
        println!(
            "{name}: {per_call} allocations per run ({} layers)",
            spec.layers.len()
        );
        assert!(
            counts.iter().all(|&c| c == per_call),
            "{name}: varying counts {counts:?}"
        );
        // Measured with tract 0.23.10: 5, 10 and 17, i.e. about two per ONNX
        // operator (each op's output tensor and the Arc of its value) plus
        // a few for the run itself. Bound: two per operator plus three.
        let operators = spec.layers.len()
            + spec
                .layers
                .iter()
                .filter(|l| l.activation != Activation::Identity)
                .count();
        let bound = 2 * operators + 3;
        assert!(
            per_call <= bound,
            "{name}: {per_call} allocations per run, more than {bound}"
        );
    }
}
