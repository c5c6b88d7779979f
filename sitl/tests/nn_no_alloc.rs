//! The MLP passes and Adam allocate nothing of their own once the
//! workspace has grown: a counting global allocator watches this thread.
//! `matrixmultiply` allocates (and frees) exactly one packing buffer per
//! GEMM call; those are the only allocations allowed, counted exactly.

use wrenchpilot_sitl::nn::{Activation, Adam, AdamConfig, Mlp, MlpShape, clip_global_norm, mse};
use wrenchpilot_testutil::{CountingAllocator, allocations};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn training_steps_allocate_only_gemm_packing_buffers() {
    let shapes = [
        MlpShape::dense(15, &[32, 24], Activation::Tanh, 6, Activation::Tanh),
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
        let layers = mlp.layer_count();
        let mut ws = mlp.workspace(256);
        let mut adam = Adam::for_mlp(AdamConfig::default(), &mlp);
        let mut grads = mlp.zero_grads();
        let x: Vec<f32> = (0..256 * mlp.inputs())
            .map(|k| (k % 17) as f32 / 8.0 - 1.0)
            .collect();
        let t = vec![0.25f32; 256 * mlp.outputs()];
        let mut d_out = vec![0.0f32; t.len()];
        let mut d_in = vec![0.0f32; x.len()];
        for batch in [256, 64, 256] {
            let (x, t, d_out, d_in) = (
                &x[..batch * mlp.inputs()],
                &t[..batch * mlp.outputs()],
                &mut d_out[..batch * mlp.outputs()],
                &mut d_in[..batch * mlp.inputs()],
            );
            let before = allocations();
            let y = mlp.forward(x, &mut ws);
            assert_eq!(
                allocations() - before,
                layers,
                "{shape}: forward, batch {batch}"
            );

            let _ = mse(y, t, d_out);
            let before = allocations();
            mlp.backward(&mut ws, d_out, &mut grads, None);
            assert_eq!(allocations() - before, 2 * layers - 1, "{shape}: backward");
            let before = allocations();
            mlp.backward(&mut ws, d_out, &mut grads, Some(d_in));
            assert_eq!(
                allocations() - before,
                2 * layers,
                "{shape}: backward with d_input"
            );

            let before = allocations();
            clip_global_norm(&mut grads, 0.5);
            adam.step(mlp.params_mut(), &grads);
            grads.fill(0.0);
            assert_eq!(allocations() - before, 0, "{shape}: clip + Adam step");
        }
        assert_ne!(mlp, mlp0, "training changed nothing");
    }
}
