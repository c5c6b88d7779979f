//! The `f32` MLP passes and Adam allocate nothing once the workspace has
//! grown (its scratch for weight panels included): a counting global
//! allocator watches this thread. The `f32` layers run on our own kernel,
//! which needs no packing buffer (`matrixmultiply`, now only on `f64`,
//! allocated one per GEMM call).

use wrenchpilot_sitl::nn::{Activation, Adam, AdamConfig, Mlp, MlpShape, clip_global_norm, mse};
use wrenchpilot_testutil::{CountingAllocator, allocations};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn training_steps_allocate_nothing_once_the_workspace_has_grown() {
    let shapes = [
        MlpShape::dense(15, &[32, 24], Activation::Tanh, 6, Activation::Tanh),
        MlpShape::dense(15, &[64, 64], Activation::Tanh, 1, Activation::Identity),
        MlpShape::dense(
            6,
            &[100, 100, 100],
            Activation::LEAKY_RELU,
            6,
            Activation::Identity,
        ),
    ];
    for shape in shapes {
        let mlp0 = Mlp::<f32>::new(shape.clone(), 1);
        let mut mlp = mlp0.clone();
        let mut ws = mlp.workspace(256);
        let mut adam = Adam::for_mlp(AdamConfig::default(), &mlp);
        let mut grads = mlp.zero_grads();
        let x: Vec<f32> = (0..256 * mlp.inputs())
            .map(|k| (k % 17) as f32 / 8.0 - 1.0)
            .collect();
        let t = vec![0.25f32; 256 * mlp.outputs()];
        let mut d_out = vec![0.0f32; t.len()];
        let mut d_in = vec![0.0f32; x.len()];
        // Warm-up at the largest batch: the workspace and its scratch grow.
        mlp.forward(&x, &mut ws);
        mlp.backward(&mut ws, &d_out, &mut grads, Some(&mut d_in));
        grads.fill(0.0);
        for batch in [256, 64, 256] {
            let (x, t, d_out, d_in) = (
                &x[..batch * mlp.inputs()],
                &t[..batch * mlp.outputs()],
                &mut d_out[..batch * mlp.outputs()],
                &mut d_in[..batch * mlp.inputs()],
            );
            let before = allocations();
            let y = mlp.forward(x, &mut ws);
            assert_eq!(allocations() - before, 0, "{shape}: forward, batch {batch}");

            let _ = mse(y, t, d_out);
            let before = allocations();
            mlp.backward(&mut ws, d_out, &mut grads, None);
            assert_eq!(allocations() - before, 0, "{shape}: backward");
            let before = allocations();
            mlp.backward(&mut ws, d_out, &mut grads, Some(d_in));
            assert_eq!(allocations() - before, 0, "{shape}: backward with d_input");

            let before = allocations();
            clip_global_norm(&mut grads, 0.5);
            adam.step(mlp.params_mut(), &grads);
            grads.fill(0.0);
            assert_eq!(allocations() - before, 0, "{shape}: clip + Adam step");
        }
        assert_ne!(mlp, mlp0, "training changed nothing");
    }
}
