//! PPO on the batched plant: a short run improves the return, a resumed run
//! equals an uninterrupted one bit for bit, and `--init-from` a checkpoint
//! of another shape is a clear error.

use std::path::{Path, PathBuf};

use wrenchpilot_sitl::env::RewardKind;
use wrenchpilot_sitl::train::ppo::{self, PpoConfig, TrainOptions, checkpoint};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn options(n_envs: usize, out: &str) -> TrainOptions {
    let mut o = TrainOptions::new(
        root().join("params/airframes/quad_x.toml"),
        std::env::temp_dir().join(format!("wrenchpilot-ppo-{out}-{}", std::process::id())),
    );
    o.n_envs = n_envs;
    o.reward = RewardKind::PositionOnly;
    o.seed = 3;
    o.ppo = PpoConfig {
        rollout_steps: 16,
        epochs: 2,
        minibatch: 1024,
        chunk_rows: 256,
        ..PpoConfig::default()
    };
    o
}

#[test]
fn a_short_run_improves_the_return() {
    let opts = options(256, "improve");
    let mut s = ppo::setup(&opts).unwrap();
    let mut returns = Vec::new();
    for _ in 0..60 {
        let p = s.ppo.iterate().unwrap().point.unwrap();
        println!(
            "iteration {}: reward/step {:.3}, mean return {:.1} over {} episodes",
            p.iteration, p.mean_reward, p.mean_return, p.episodes
        );
        returns.push(p.mean_return);
    }
    let mean = |xs: &[f64]| {
        let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    // Episodes end (crash or timeout) from iteration 2 on.
    let first = mean(&returns[1..11]);
    let last = mean(&returns[50..]);
    println!("mean episode return: iterations 2–11 {first:.1}, 51–60 {last:.1}");
    // 256 environments × 16 steps × 60 iterations = 246k interactions.
    // Measured (seed 3): about 128 → 269, the policy learning first to stay
    // alive (fewer crashes, longer episodes); asserting +25 %.
    assert!(last > 1.25 * first, "{first} → {last}");
}

#[test]
fn resume_equals_uninterrupted_training_bit_for_bit() {
    let opts = options(64, "resume");
    let mut straight = ppo::setup(&opts).unwrap();
    for _ in 0..4 {
        straight.ppo.iterate().unwrap();
    }
    let mut first = ppo::setup(&opts).unwrap();
    for _ in 0..2 {
        first.ppo.iterate().unwrap();
    }
    let dir = opts.out.join("checkpoint");
    let snap = first.ppo.env().snapshot().unwrap();
    checkpoint::save(&dir, &first.ppo.learner, Some(&snap), &toml::Table::new()).unwrap();
    let mut resumed_opts = opts.clone();
    resumed_opts.resume = Some(dir);
    let mut resumed = ppo::setup(&resumed_opts).unwrap();
    for _ in 0..2 {
        resumed.ppo.iterate().unwrap();
    }
    let (a, b) = (&straight.ppo.learner, &resumed.ppo.learner);
    assert_eq!(a.iteration, b.iteration);
    assert_eq!(a.actor.params(), b.actor.params());
    assert_eq!(a.critic.params(), b.critic.params());
    assert_eq!(a.log_std, b.log_std);
    assert_eq!(a.adam_actor.m(), b.adam_actor.m());
    assert_eq!(a.adam_critic.v(), b.adam_critic.v());
    assert_eq!(a.obs_stats, b.obs_stats);
    let ra: Vec<u64> = a.curve.iter().map(|p| p.mean_reward.to_bits()).collect();
    let rb: Vec<u64> = b.curve.iter().map(|p| p.mean_reward.to_bits()).collect();
    assert_eq!(ra, rb);
    std::fs::remove_dir_all(&opts.out).ok();
}

#[test]
fn init_from_a_checkpoint_of_another_shape_is_a_clear_error() {
    let opts = options(16, "shape");
    let s = ppo::setup(&opts).unwrap();
    let dir = opts.out.join("checkpoint");
    checkpoint::save(&dir, &s.ppo.learner, None, &toml::Table::new()).unwrap();
    let mut other = opts.clone();
    other.init_from = Some(dir.clone());
    other.ppo.critic_hidden = vec![32, 32];
    let err = ppo::setup(&other)
        .err()
        .expect("a shape mismatch")
        .to_string();
    assert!(err.contains("critic") && err.contains("expected"), "{err}");
    // The same shape initializes: weights and Adam moments carried over,
    // counters fresh.
    let mut same = opts.clone();
    same.init_from = Some(dir.clone());
    let t = ppo::setup(&same).unwrap();
    assert_eq!(t.ppo.learner.actor.params(), s.ppo.learner.actor.params());
    assert_eq!(t.ppo.learner.iteration, 0);
    // A library entry without the environments' state still initializes,
    // but cannot be resumed.
    std::fs::remove_file(dir.join("env.safetensors")).unwrap();
    assert!(ppo::setup(&same).is_ok());
    let mut resume = opts.clone();
    resume.resume = Some(dir);
    let err = ppo::setup(&resume).err().expect("no env state").to_string();
    assert!(err.contains("no environment state"), "{err}");
    std::fs::remove_dir_all(&opts.out).ok();
}

#[test]
fn the_exported_controller_is_the_deterministic_policy_on_raw_observations() {
    use wrenchpilot::policy::{CONTROLLER_INPUT, CONTROLLER_OUTPUT, NetSpec, OnnxNet};
    let opts = options(64, "export");
    let mut s = ppo::setup(&opts).unwrap();
    for _ in 0..3 {
        s.ppo.iterate().unwrap();
    }
    let learner = &s.ppo.learner;
    let spec = wrenchpilot_sitl::onnx::ExportSpec::new(
        CONTROLLER_INPUT,
        CONTROLLER_OUTPUT,
        learner.controller_layers(),
    );
    std::fs::create_dir_all(&opts.out).unwrap();
    let path = opts.out.join("controller.onnx");
    wrenchpilot_sitl::onnx::write(&spec, &path).unwrap();
    let mut net = OnnxNet::load(
        &path,
        &NetSpec::named(CONTROLLER_INPUT, CONTROLLER_OUTPUT, 15, 6),
    )
    .unwrap();
    let raw = s.ppo.env().observations();
    let mut normalized = vec![0.0f32; raw.len()];
    learner.obs_stats.normalize(raw, &mut normalized);
    let mut ws = learner.actor.workspace(1);
    let mut out = [0.0f32; 6];
    for e in 0..64 {
        let o = &raw[e * 15..(e + 1) * 15];
        net.run(o, &mut out).unwrap();
        let mu = learner
            .actor
            .forward(&normalized[e * 15..(e + 1) * 15], &mut ws);
        for j in 0..6 {
            let expect = mu[j].tanh();
            assert!(
                (out[j] - expect).abs() <= 1e-5,
                "env {e} output {j}: {} vs {expect}",
                out[j]
            );
        }
    }
    std::fs::remove_dir_all(&opts.out).ok();
}
