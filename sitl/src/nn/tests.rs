//! Tests of the MLP, its gradients, Adam, the parallel helper and
//! checkpoints. Every random input is seeded.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::*;

const TANH: Activation = Activation::Tanh;
const ID: Activation = Activation::Identity;

fn random_vec(n: usize, seed: u64, scale: f64) -> Vec<f64> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

/// `L = Σ c ⊙ y` for a fixed upstream gradient `c`.
fn weighted_output(mlp: &Mlp<f64>, x: &[f64], c: &[f64]) -> f64 {
    let mut ws = mlp.workspace(1);
    let y = mlp.forward(x, &mut ws);
    y.iter().zip(c).map(|(y, c)| y * c).sum()
}

fn rel_err(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-3)
}

/// Backprop against central differences (h = 1e-5) for every parameter and
/// every input of `shape` at batch 3; relative error (floor 1e-3 on the
/// magnitude) below 1e-6.
fn check_gradients(shape: MlpShape, seed: u64) {
    let mut mlp = Mlp::<f64>::new(shape, seed);
    let batch = 3;
    let x = random_vec(batch * mlp.inputs(), seed + 1, 1.5);
    let c = random_vec(batch * mlp.outputs(), seed + 2, 1.0);
    let mut ws = mlp.workspace(batch);
    mlp.forward(&x, &mut ws);
    let mut grads = mlp.zero_grads();
    let mut d_x = vec![0.0; x.len()];
    mlp.backward(&mut ws, &c, &mut grads, Some(&mut d_x));

    let h = 1e-5;
    let mut worst = 0.0f64;
    for p in 0..mlp.param_count() {
        let orig = mlp.params()[p];
        mlp.params_mut()[p] = orig + h;
        let lp = weighted_output(&mlp, &x, &c);
        mlp.params_mut()[p] = orig - h;
        let lm = weighted_output(&mlp, &x, &c);
        mlp.params_mut()[p] = orig;
        let fd = (lp - lm) / (2.0 * h);
        let e = rel_err(grads[p], fd);
        worst = worst.max(e);
        assert!(
            e < 1e-6,
            "{}: param {p}: backprop {} vs fd {fd}",
            mlp.shape(),
            grads[p]
        );
    }
    for k in 0..x.len() {
        let mut xp = x.clone();
        xp[k] += h;
        let mut xm = x.clone();
        xm[k] -= h;
        let fd = (weighted_output(&mlp, &xp, &c) - weighted_output(&mlp, &xm, &c)) / (2.0 * h);
        let e = rel_err(d_x[k], fd);
        assert!(
            e < 1e-6,
            "{}: input {k}: backprop {} vs fd {fd}",
            mlp.shape(),
            d_x[k]
        );
    }
    // The check must have looked at non-trivial gradients.
    assert!(grads.iter().any(|g| g.abs() > 1e-2));
    assert!(worst.is_finite());
}

#[test]
fn gradients_match_finite_differences_for_each_activation() {
    for (k, act) in [
        ID,
        TANH,
        Activation::LEAKY_RELU,
        Activation::LeakyRelu { alpha: 0.2 },
    ]
    .into_iter()
    .enumerate()
    {
        check_gradients(MlpShape::new(4, [(5, act)]), 10 + k as u64);
    }
}

#[test]
fn gradients_match_finite_differences_for_multilayer_nets() {
    // Mixed activations, and the shapes of the controller and an allocation net.
    check_gradients(
        MlpShape::new(
            5,
            [
                (7, TANH),
                (6, Activation::LeakyRelu { alpha: 0.1 }),
                (4, ID),
            ],
        ),
        21,
    );
    check_gradients(MlpShape::dense(15, &[32, 24], TANH, 6, TANH), 22);
    check_gradients(
        MlpShape::dense(6, &[12, 12, 12], Activation::LEAKY_RELU, 4, ID),
        23,
    );
}

#[test]
fn forward_matches_per_sample_reference() {
    let shape = MlpShape::dense(3, &[8, 5], Activation::LEAKY_RELU, 2, TANH);
    let mlp = Mlp::<f64>::new(shape, 3);
    let batch = 7;
    let x = random_vec(batch * 3, 4, 2.0);
    let mut ws = mlp.workspace(2); // grows to 7 rows
    let y = mlp.forward(&x, &mut ws).to_vec();
    assert_eq!(y.len(), batch * 2);
    for b in 0..batch {
        let mut a: Vec<f64> = x[b * 3..(b + 1) * 3].to_vec();
        for l in 0..mlp.layer_count() {
            let lv = mlp.layer(l);
            a = (0..lv.outputs)
                .map(|o| {
                    let z: f64 = lv.bias[o]
                        + (0..lv.inputs)
                            .map(|i| lv.weight[o * lv.inputs + i] * a[i])
                            .sum::<f64>();
                    lv.activation.apply(z)
                })
                .collect();
        }
        for o in 0..2 {
            assert!((a[o] - y[b * 2 + o]).abs() < 1e-12, "row {b} output {o}");
        }
    }
}

#[test]
fn backward_accumulates_and_skips_input_gradient() {
    let mlp = Mlp::<f64>::new(MlpShape::dense(4, &[6], TANH, 3, ID), 5);
    let x = random_vec(8 * 4, 6, 1.0);
    let c = random_vec(8 * 3, 7, 1.0);
    let mut ws = mlp.workspace(8);
    let mut once = mlp.zero_grads();
    mlp.forward(&x, &mut ws);
    mlp.backward(&mut ws, &c, &mut once, None);
    let mut twice = mlp.zero_grads();
    mlp.backward(&mut ws, &c, &mut twice, None);
    mlp.backward(&mut ws, &c, &mut twice, None);
    for (a, b) in once.iter().zip(&twice) {
        assert!((2.0 * a - b).abs() < 1e-12);
    }
}

#[test]
fn workspace_is_reused_for_smaller_batches() {
    let mlp = Mlp::<f32>::new(MlpShape::dense(6, &[32], ID, 6, ID), 1);
    let mut ws = mlp.workspace(64);
    let x = vec![0.5f32; 64 * 6];
    let p64 = mlp.forward(&x, &mut ws).as_ptr();
    assert_eq!(ws.capacity(), 64);
    let p16 = mlp.forward(&x[..16 * 6], &mut ws).as_ptr();
    assert_eq!(p64, p16, "output buffer moved");
    assert_eq!((ws.capacity(), ws.batch()), (64, 16));
    mlp.forward(&vec![0.5f32; 100 * 6], &mut ws);
    assert_eq!(ws.capacity(), 100);
}

#[test]
#[should_panic(expected = "no forward pass")]
fn backward_without_forward_panics() {
    let mlp = Mlp::<f64>::new(MlpShape::new(2, [(2, ID)]), 1);
    let mut ws = mlp.workspace(4);
    let mut g = mlp.zero_grads();
    mlp.backward(&mut ws, &[0.0; 2], &mut g, None);
}

#[test]
fn initialisation_is_seeded_and_pytorch_like() {
    let shape = MlpShape::dense(15, &[32, 24], TANH, 6, TANH);
    let a = Mlp::<f32>::new(shape.clone(), 42);
    let b = Mlp::<f32>::new(shape.clone(), 42);
    let c = Mlp::<f32>::new(shape.clone(), 43);
    assert_eq!(a, b);
    assert_ne!(a.params(), c.params());
    let d = Mlp::<f64>::new(shape.clone(), 42);
    assert_eq!(d.cast::<f32>(), a, "f32 net is the rounded f64 net");
    assert_eq!(a.param_count(), 16 * 32 + 33 * 24 + 25 * 6);
    for i in 0..a.layer_count() {
        let l = a.layer(i);
        let bound = 1.0 / (l.inputs as f32).sqrt();
        assert_eq!(l.weight.len(), l.inputs * l.outputs);
        assert_eq!(l.bias.len(), l.outputs);
        assert!(l.weight.iter().chain(l.bias).all(|w| w.abs() <= bound));
        // Spread like a uniform: max magnitude close to the bound.
        let max = l.weight.iter().fold(0.0f32, |m, w| m.max(w.abs()));
        assert!(max > 0.9 * bound, "layer {i}: max |w| {max}, bound {bound}");
    }
}

#[test]
fn invalid_shapes_and_param_counts_are_errors() {
    assert!(MlpShape::new(3, []).validate().is_err());
    assert!(MlpShape::new(3, [(0, ID)]).validate().is_err());
    assert!(
        MlpShape::new(3, [(2, Activation::LeakyRelu { alpha: 0.0 })])
            .validate()
            .is_err()
    );
    let e = Mlp::<f32>::from_params(MlpShape::new(3, [(2, ID)]), vec![0.0; 7]).unwrap_err();
    assert_eq!(
        e,
        NnError::ParamCount {
            shape: "3 → 2 identity".into(),
            expected: 8,
            found: 7
        }
    );
}

/// Adam written out for one scalar, straight from the PyTorch
/// documentation.
fn reference_adam(p: &mut f64, m: &mut f64, v: &mut f64, g: f64, t: u64, c: AdamConfig) {
    *m = c.beta1 * *m + (1.0 - c.beta1) * g;
    *v = c.beta2 * *v + (1.0 - c.beta2) * g * g;
    let m_hat_scale = c.lr / (1.0 - c.beta1.powf(t as f64));
    let denom = v.sqrt() / (1.0 - c.beta2.powf(t as f64)).sqrt() + c.eps;
    *p -= m_hat_scale * (*m / denom);
}

#[test]
fn adam_matches_scalar_reference_bit_for_bit() {
    let config = AdamConfig {
        lr: 3e-3,
        beta1: 0.85,
        beta2: 0.995,
        eps: 1e-7,
    };
    let n = 17;
    let mut params = random_vec(n, 1, 1.0);
    let mut adam = Adam::<f64>::new(config, n);
    let (mut rp, mut rm, mut rv) = (params.clone(), vec![0.0; n], vec![0.0; n]);
    for t in 1..=60u64 {
        let grads = random_vec(n, 100 + t, 2.0);
        adam.step(&mut params, &grads);
        for i in 0..n {
            reference_adam(&mut rp[i], &mut rm[i], &mut rv[i], grads[i], t, config);
        }
    }
    assert_eq!(adam.step_count(), 60);
    assert_eq!(params, rp);
    assert_eq!(adam.m(), rm.as_slice());
    assert_eq!(adam.v(), rv.as_slice());
}

#[test]
fn adam_first_step_moves_each_parameter_by_lr() {
    // After one step m̂ = g and √v̂ = |g|: Δθ = −lr·sign(g) (up to ε).
    let mut p = vec![0.0f64; 4];
    let mut adam = Adam::new(AdamConfig::with_lr(0.01), 4);
    adam.step(&mut p, &[3.0, -0.5, 1e-3, -20.0]);
    for (p, s) in p.iter().zip([-1.0, 1.0, -1.0, 1.0]) {
        assert!((p - 0.01 * s).abs() < 1e-7, "{p}");
    }
}

#[test]
fn adam_state_is_handed_only_to_nets_of_the_same_shape() {
    let shape = MlpShape::dense(6, &[32], ID, 6, ID);
    let a = Mlp::<f32>::new(shape.clone(), 1);
    let mut adam = Adam::for_mlp(AdamConfig::default(), &a);
    let mut p = a.params().to_vec();
    let g = vec![0.1; p.len()];
    adam.step(&mut p, &g);
    let state = adam.state();

    let b = Mlp::<f32>::new(shape, 2);
    let handed = Adam::from_state_for(state.clone(), &b).unwrap();
    assert_eq!(handed.step_count(), 1);
    assert_eq!(handed.m(), adam.m());

    let other = Mlp::<f32>::new(MlpShape::dense(6, &[33], ID, 6, ID), 1);
    assert!(matches!(
        Adam::from_state_for(state.clone(), &other),
        Err(NnError::AdamLength { expected: 435, .. })
    ));
    // Same parameter count, different architecture: caught by the shape.
    let same_len = Mlp::<f32>::new(MlpShape::dense(6, &[32], TANH, 6, ID), 1);
    let err = Adam::from_state_for(state.clone(), &same_len).unwrap_err();
    assert!(
        err.to_string()
            .contains("layer 0 has activation identity, expected tanh"),
        "{err}"
    );
    // Without a recorded shape only the length is checked.
    let mut anon = state;
    anon.shape = None;
    assert!(Adam::from_state_for(anon, &same_len).is_ok());
}

#[test]
fn clipping_scales_to_the_max_norm() {
    let mut g = vec![3.0f32, 4.0];
    assert_eq!(clip_global_norm(&mut g, 10.0), 5.0);
    assert_eq!(g, [3.0, 4.0]);
    let norm = clip_global_norm(&mut g, 1.0);
    assert_eq!(norm, 5.0);
    assert!((global_norm(&g) - 1.0).abs() < 1e-6);
    assert!((g[0] / g[1] - 0.75).abs() < 1e-6);
}

#[test]
fn mse_value_and_gradient() {
    let pred = [1.0f64, 2.0, -1.0, 0.5];
    let target = [0.0f64, 2.5, -1.0, 1.0];
    let mut g = [0.0; 4];
    let l = mse(&pred, &target, &mut g);
    assert!((l - (1.0 + 0.25 + 0.0 + 0.25) / 4.0).abs() < 1e-15);
    assert_eq!(g, [0.5, -0.25, 0.0, -0.25]);
}

/// Inputs `x ∈ [-1, 1]³` and targets `y = A x + b`.
fn linear_data(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let a = [[0.5, -1.0, 2.0], [1.5, 0.25, -0.75]];
    let b = [0.3, -0.2];
    let x: Vec<f32> = random_vec(n * 3, seed, 1.0)
        .iter()
        .map(|&v| v as f32)
        .collect();
    let y = (0..n)
        .flat_map(|r| {
            let xr = &x[r * 3..r * 3 + 3];
            (0..2).map(move |o| b[o] + (0..3).map(|i| a[o][i] * xr[i] as f64).sum::<f64>())
        })
        .map(|v| v as f32)
        .collect();
    (x, y)
}

/// `steps` full-batch Adam steps of MSE on `(x, y)`; returns the last loss.
fn train(
    mlp: &mut Mlp<f32>,
    adam: &mut Adam<f32>,
    chunks: &mut ChunkedGrads<f32>,
    x: &[f32],
    y: &[f32],
    steps: usize,
) -> f64 {
    let mut grads = mlp.zero_grads();
    let mut loss = f64::NAN;
    for _ in 0..steps {
        loss = chunks.mse(mlp, x, y, &mut grads);
        clip_global_norm(&mut grads, 5.0);
        adam.step(mlp.params_mut(), &grads);
    }
    loss
}

#[test]
fn linear_net_fits_an_affine_map() {
    let (x, y) = linear_data(256, 5);
    let mut mlp = Mlp::<f32>::new(MlpShape::new(3, [(2, ID)]), 7);
    let mut adam = Adam::for_mlp(AdamConfig::with_lr(0.05), &mlp);
    let mut chunks = ChunkedGrads::new(64);
    let first = train(&mut mlp, &mut adam, &mut chunks, &x, &y, 1);
    let last = train(&mut mlp, &mut adam, &mut chunks, &x, &y, 299);
    assert!(first > 0.1, "initial loss {first}");
    assert!(last < 1e-5, "loss after 300 steps {last}");
    assert!((mlp.layer(0).weight[2] - 2.0).abs() < 1e-2);
}

#[test]
fn tanh_net_fits_a_smooth_function() {
    let n = 200;
    let x: Vec<f32> = (0..n)
        .map(|k| -3.0 + 6.0 * k as f32 / (n - 1) as f32)
        .collect();
    let y: Vec<f32> = x.iter().map(|v| v.sin()).collect();
    let mut mlp = Mlp::<f32>::new(MlpShape::dense(1, &[16, 16], TANH, 1, ID), 3);
    let mut adam = Adam::for_mlp(AdamConfig::with_lr(0.01), &mlp);
    let mut chunks = ChunkedGrads::new(50);
    let last = train(&mut mlp, &mut adam, &mut chunks, &x, &y, 500);
    assert!(last < 2e-3, "loss after 500 steps {last}");
}

#[test]
fn chunked_gradients_do_not_depend_on_thread_count() {
    let shape = MlpShape::dense(6, &[100, 100, 100], Activation::LEAKY_RELU, 6, ID);
    let mlp = Mlp::<f32>::new(shape, 9);
    let batch = 300;
    let x: Vec<f32> = random_vec(batch * 6, 1, 1.0)
        .iter()
        .map(|&v| v as f32)
        .collect();
    let y: Vec<f32> = random_vec(batch * 6, 2, 1.0)
        .iter()
        .map(|&v| v as f32)
        .collect();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut chunks = ChunkedGrads::new(64);
            let mut g = mlp.zero_grads();
            let l = chunks.mse(&mlp, &x, &y, &mut g);
            (l, g)
        })
    };
    let (l1, g1) = run(1);
    let (l2, g2) = run(2);
    assert_eq!(l1.to_bits(), l2.to_bits());
    assert!(g1.iter().zip(&g2).all(|(a, b)| a.to_bits() == b.to_bits()));

    // And it is the gradient of the whole batch (one pass, f64 reference).
    let m64 = mlp.cast::<f64>();
    let mut ws = m64.workspace(batch);
    let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
    let y64: Vec<f64> = y.iter().map(|&v| v as f64).collect();
    let out = m64.forward(&x64, &mut ws).to_vec();
    let mut d = vec![0.0; out.len()];
    let l64 = mse(&out, &y64, &mut d);
    let mut g64 = m64.zero_grads();
    m64.backward(&mut ws, &d, &mut g64, None);
    assert!((l1 - l64).abs() < 1e-5 * l64);
    let scale = g64.iter().fold(0.0f64, |m, g| m.max(g.abs()));
    for (a, b) in g1.iter().zip(&g64) {
        assert!((*a as f64 - b).abs() < 1e-4 * scale);
    }
}

struct TempDir(std::path::PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("wrenchpilot-nn-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn save_load_continue_is_bit_identical_to_uninterrupted_training() {
    let dir = TempDir::new("resume");
    let (x, y) = linear_data(200, 8);
    let shape = MlpShape::dense(3, &[16], TANH, 2, ID);
    let config = AdamConfig::with_lr(0.01);

    let mut straight = Mlp::<f32>::new(shape.clone(), 11);
    let mut adam_s = Adam::for_mlp(config, &straight);
    train(
        &mut straight,
        &mut adam_s,
        &mut ChunkedGrads::new(64),
        &x,
        &y,
        40,
    );

    let mut first = Mlp::<f32>::new(shape.clone(), 11);
    let mut adam_f = Adam::for_mlp(config, &first);
    train(
        &mut first,
        &mut adam_f,
        &mut ChunkedGrads::new(64),
        &x,
        &y,
        20,
    );
    let mut meta = CheckpointMeta::new(11);
    meta.step = 20;
    meta.provenance.insert("airframe".into(), "quad_x".into());
    checkpoint::save(&dir.0, "actor", &first, Some(&adam_f), &meta).unwrap();
    // A second net in the same directory does not disturb the first.
    let critic = Mlp::<f32>::new(MlpShape::dense(3, &[8], TANH, 1, ID), 12);
    checkpoint::save(&dir.0, "critic", &critic, None, &CheckpointMeta::new(12)).unwrap();

    let (mut resumed, adam_r, meta_r) =
        checkpoint::load::<f32>(&dir.0, "actor", Some(&shape)).unwrap();
    let mut adam_r = adam_r.expect("Adam state saved");
    assert_eq!(meta_r, meta);
    assert_eq!(resumed, first);
    assert_eq!(adam_r, adam_f);
    let (critic_r, none, _) = checkpoint::load::<f32>(&dir.0, "critic", None).unwrap();
    assert_eq!(critic_r, critic);
    assert!(none.is_none());

    train(
        &mut resumed,
        &mut adam_r,
        &mut ChunkedGrads::new(64),
        &x,
        &y,
        20,
    );
    assert_eq!(bits(resumed.params()), bits(straight.params()));
    assert_eq!(bits(adam_r.m()), bits(adam_s.m()));
    assert_eq!(bits(adam_r.v()), bits(adam_s.v()));
    assert_eq!(adam_r.step_count(), 40);
}

fn load_err(dir: &std::path::Path, expected: Option<&MlpShape>) -> String {
    checkpoint::load::<f32>(dir, "net", expected)
        .unwrap_err()
        .to_string()
}

#[test]
fn mismatched_checkpoints_are_clear_errors() {
    let dir = TempDir::new("mismatch");
    let shape = MlpShape::dense(15, &[32, 24], TANH, 6, TANH);
    let mlp = Mlp::<f32>::new(shape.clone(), 1);
    let adam = Adam::for_mlp(AdamConfig::default(), &mlp);
    checkpoint::save(&dir.0, "net", &mlp, Some(&adam), &CheckpointMeta::new(1)).unwrap();
    assert!(checkpoint::load::<f32>(&dir.0, "net", Some(&shape)).is_ok());

    let wider = MlpShape::dense(15, &[32, 32], TANH, 6, TANH);
    let e = load_err(&dir.0, Some(&wider));
    assert!(
        e.contains("net.toml") && e.contains("layer 1 has 24 outputs, expected 32"),
        "{e}"
    );
    let leaky = MlpShape::dense(15, &[32, 24], Activation::LEAKY_RELU, 6, TANH);
    let e = load_err(&dir.0, Some(&leaky));
    assert!(
        e.contains("layer 0 has activation tanh, expected leaky_relu(0.01)"),
        "{e}"
    );
    let e = load_err(&dir.0, Some(&MlpShape::dense(14, &[32, 24], TANH, 6, TANH)));
    assert!(e.contains("15 inputs, expected 14"), "{e}");

    // Wrong element type.
    let e = checkpoint::load::<f64>(&dir.0, "net", None).unwrap_err();
    assert!(matches!(e, CheckpointError::Dtype { .. }), "{e}");

    // Missing tensor: rewrite the file without one Adam tensor.
    let (st_path, toml_path) = checkpoint::paths(&dir.0, "net");
    let bytes = std::fs::read(&st_path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let kept: Vec<_> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| n != "adam.v.layers.2.bias")
        .collect();
    std::fs::write(&st_path, safetensors::serialize(kept, None).unwrap()).unwrap();
    let e = load_err(&dir.0, None);
    assert!(
        e.contains("net.safetensors") && e.contains("missing tensor `adam.v.layers.2.bias`"),
        "{e}"
    );

    // Tensor of the wrong dimensions.
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let swapped: Vec<_> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| {
            if n == "layers.0.weight" {
                let t = safetensors::tensor::TensorView::new(v.dtype(), vec![15, 32], v.data())
                    .unwrap();
                (n, t)
            } else {
                (n, v)
            }
        })
        .collect();
    std::fs::write(&st_path, safetensors::serialize(swapped, None).unwrap()).unwrap();
    let e = load_err(&dir.0, None);
    assert!(
        e.contains("tensor `layers.0.weight` has shape [15, 32], expected [32, 15]"),
        "{e}"
    );

    // Malformed metadata.
    std::fs::write(&toml_path, "format_version = 1\nshape = [").unwrap();
    let e = load_err(&dir.0, None);
    assert!(e.contains("net.toml: malformed metadata"), "{e}");
    // Missing files name the file.
    let e = checkpoint::load::<f32>(&dir.0, "absent", None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("absent.toml"), "{e}");
}

#[test]
fn checkpoint_metadata_is_readable_toml() {
    let dir = TempDir::new("toml");
    let mlp = Mlp::<f32>::new(MlpShape::dense(6, &[100], Activation::LEAKY_RELU, 4, ID), 1);
    let mut meta = CheckpointMeta::new(7);
    meta.provenance
        .insert("parent".into(), "library/quad_x".into());
    checkpoint::save(&dir.0, "alloc", &mlp, None, &meta).unwrap();
    let text = std::fs::read_to_string(dir.0.join("alloc.toml")).unwrap();
    let table: toml::Table = text.parse().unwrap();
    assert_eq!(table["format_version"].as_integer(), Some(1));
    assert_eq!(table["dtype"].as_str(), Some("f32"));
    assert_eq!(table["seed"].as_integer(), Some(7));
    assert_eq!(table["shape"]["inputs"].as_integer(), Some(6));
    assert_eq!(
        table["shape"]["layers"][0]["activation"]["kind"].as_str(),
        Some("leaky_relu")
    );
    assert_eq!(
        table["provenance"]["parent"].as_str(),
        Some("library/quad_x")
    );
    assert!(table.get("adam").is_none());
    // Seeds beyond TOML's integer range are refused at save time.
    let e =
        checkpoint::save(&dir.0, "big", &mlp, None, &CheckpointMeta::new(u64::MAX)).unwrap_err();
    assert!(matches!(e, CheckpointError::Unwritable { .. }), "{e}");
}

/// The `f32` passes (our tiled kernel) against the `f64` passes of the same
/// net (`matrixmultiply`, checked against finite differences above), for
/// every shape our code trains, at batches around the tile edges: outputs,
/// parameter gradients and input gradients within 2e-5 of the largest
/// magnitude of their `f64` counterpart.
#[test]
fn f32_kernel_passes_match_the_f64_reference() {
    let shapes = [
        MlpShape::dense(15, &[32, 24], TANH, 6, TANH),
        MlpShape::dense(15, &[64, 64], TANH, 1, ID),
        MlpShape::dense(6, &[32], ID, 4, ID),
        MlpShape::dense(6, &[100, 100, 100], Activation::LEAKY_RELU, 6, ID),
    ];
    for (s, shape) in shapes.into_iter().enumerate() {
        let reference = Mlp::<f64>::new(shape, 11 + s as u64);
        let net = reference.cast::<f32>();
        let reference = net.cast::<f64>();
        for batch in [1, 3, 4, 5, 130, 512] {
            let seed = 100 * s as u64 + batch as u64;
            let x64: Vec<f64> = random_vec(batch * net.inputs(), seed, 1.5)
                .iter()
                .map(|&v| v as f32 as f64)
                .collect();
            let c64: Vec<f64> = random_vec(batch * net.outputs(), seed + 1, 1.0)
                .iter()
                .map(|&v| v as f32 as f64)
                .collect();
            let x32: Vec<f32> = x64.iter().map(|&v| v as f32).collect();
            let c32: Vec<f32> = c64.iter().map(|&v| v as f32).collect();

            let mut ws64 = reference.workspace(batch);
            let y64 = reference.forward(&x64, &mut ws64).to_vec();
            let mut g64 = reference.zero_grads();
            let mut dx64 = vec![0.0; x64.len()];
            reference.backward(&mut ws64, &c64, &mut g64, Some(&mut dx64));

            let mut ws32 = net.workspace(batch);
            let y32 = net.forward(&x32, &mut ws32).to_vec();
            let mut g32 = net.zero_grads();
            let mut dx32 = vec![0.0f32; x32.len()];
            net.backward(&mut ws32, &c32, &mut g32, Some(&mut dx32));

            for (what, got, want) in [
                ("output", &y32, &y64),
                ("parameter gradient", &g32, &g64),
                ("input gradient", &dx32, &dx64),
            ] {
                let scale = want.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
                for (i, (g, w)) in got.iter().zip(want.iter()).enumerate() {
                    assert!(
                        (*g as f64 - w).abs() <= 2e-5 * scale,
                        "{} batch {batch}: {what} {i}: {g} vs {w} (scale {scale})",
                        net.shape()
                    );
                }
            }
        }
    }
}
