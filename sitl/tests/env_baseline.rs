//! The environment's frames and signs end to end: a classical geometric
//! controller, mapped into box commands and flown through the frozen
//! allocation net and the batched plant, brings vehicles from the training
//! initial distribution to the set-point.

use std::path::Path;

use nalgebra::Vector3;
use wrenchpilot::Airframe;
use wrenchpilot::policy::{AllocationKind, NetAllocator};
use wrenchpilot_sitl::env::{
    DomainRandomization, EnvConfig, FrozenAllocation, GeometricController, GeometricGains,
    RewardTable, VecEnv,
};
use wrenchpilot_sitl::plant::Fidelity;

fn fly(name: &str, fidelity: Fidelity) -> (f64, usize) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let af = Airframe::load(&root.join(format!("params/airframes/{name}.toml"))).unwrap();
    let net = NetAllocator::load(
        &root.join("models").join(name),
        AllocationKind::Unconstrained,
        &af,
    )
    .unwrap();
    let ctrl = GeometricController::new(
        &af,
        net.meta().wrench_box.clone(),
        GeometricGains::default(),
    );
    let frozen = FrozenAllocation::from_onnx(net.net()).unwrap();
    let reward = RewardTable::shipped().unwrap().paper;
    let n = 128;
    let mut cfg = EnvConfig::new(n, fidelity, reward, 11);
    cfg.episode_steps = 500;
    cfg.stagger = false;
    let mut env = VecEnv::new(&af, frozen, cfg).unwrap();
    let mut actions = vec![0.0f32; n * 6];
    let (mut ended, mut successes) = (0, 0);
    // Exactly one episode per environment: 500 steps.
    for _ in 0..500 {
        for e in 0..n {
            let s = env.state(e).unwrap();
            let c = ctrl.command(&s, &Vector3::zeros());
            for j in 0..6 {
                actions[e * 6 + j] = c[j] as f32;
            }
        }
        let r = env.step(&actions).unwrap();
        ended += r.finished_returns.len();
        successes += r.finished_successes;
    }
    assert_eq!(
        ended, n,
        "{name}: every episode ends exactly once (crashes count)"
    );
    (successes as f64 / n as f64, ended)
}

#[test]
fn the_geometric_baseline_reaches_the_set_point() {
    for (name, fidelity) in [
        ("quad_x", Fidelity::Low),
        ("quad_x", Fidelity::High),
        ("hex_x", Fidelity::High),
    ] {
        let (rate, _) = fly(name, fidelity);
        println!("{name} {}: success {:.1}%", fidelity.name(), 100.0 * rate);
        assert!(rate >= 0.9, "{name} {}: success {rate}", fidelity.name());
    }
}

/// quad_x's batch in high fidelity with domain randomization, commands
/// delayed by up to `delay_max_s`.
fn randomized_env(delay_max_s: f64) -> VecEnv {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let af = Airframe::load(&root.join("params/airframes/quad_x.toml")).unwrap();
    let net = NetAllocator::load(
        &root.join("models/quad_x"),
        AllocationKind::Unconstrained,
        &af,
    )
    .unwrap();
    let frozen = FrozenAllocation::from_onnx(net.net()).unwrap();
    let reward = RewardTable::shipped().unwrap().paper;
    let mut cfg = EnvConfig::new(8, Fidelity::High, reward, 3);
    cfg.stagger = false;
    cfg.randomization = Some(DomainRandomization {
        command_delay_max_s: delay_max_s,
        ..DomainRandomization::default()
    });
    VecEnv::new(&af, frozen, cfg).unwrap()
}

#[test]
fn a_command_delay_keeps_the_initial_states_and_reaches_the_motors_late() {
    let mut plain = randomized_env(0.0);
    let mut late = randomized_env(0.02);
    let mut again = randomized_env(0.02);
    assert_eq!(
        plain.observations(),
        late.observations(),
        "the delays are drawn from a stream of their own"
    );
    // A roll command every environment starts from hover.
    let actions: Vec<f32> = (0..8)
        .flat_map(|_| [0.0, 0.0, 0.3, 0.5, 0.0, 0.0])
        .collect();
    let start: Vec<f64> = (0..8)
        .map(|e| plain.state(e).unwrap().body_rates.x)
        .collect();
    for step in 0..3 {
        plain.step(&actions).unwrap();
        late.step(&actions).unwrap();
        again.step(&actions).unwrap();
        assert_eq!(plain.thrusts(), late.thrusts(), "the same commands");
        assert_eq!(late.observations(), again.observations(), "deterministic");
        for (e, w0) in start.iter().enumerate() {
            let (p, l) = (plain.state(e).unwrap(), late.state(e).unwrap());
            // The motors get the roll later: the delayed vehicle has
            // gained less roll rate (a draw of 0 s aside, which no
            // environment got here).
            assert!(
                l.body_rates.x - w0 < p.body_rates.x - w0,
                "step {step}, env {e}: {} vs {}",
                l.body_rates.x - w0,
                p.body_rates.x - w0
            );
        }
    }
}

#[test]
fn the_saturation_penalty_prices_the_thrusts_beyond_their_bounds() {
    // Two environments alike but for `saturation_penalty` (0 and 2), the
    // same seeded actions: their rewards differ by 2 · Σ_i |y_i − clamp(y_i)|
    // per environment, y_i the allocation net's normalized thrusts computed
    // here by the runtime's own net (f64 ONNX path, against the env's f32
    // MLP: 1e-4).
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};
    use wrenchpilot::allocation::Allocator;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let af = Airframe::load(&root.join("params/airframes/quad_x.toml")).unwrap();
    let mut net = NetAllocator::load(
        &root.join("models/quad_x"),
        AllocationKind::Unconstrained,
        &af,
    )
    .unwrap();
    let n_envs = 16;
    let make = |penalty: f64| {
        let mut reward = RewardTable::shipped().unwrap().paper;
        reward.saturation_penalty = penalty;
        let mut cfg = EnvConfig::new(n_envs, Fidelity::Low, reward, 5);
        cfg.stagger = false;
        VecEnv::new(&af, FrozenAllocation::from_onnx(net.net()).unwrap(), cfg).unwrap()
    };
    let (mut off, mut on) = (make(0.0), make(2.0));
    let mut rng = StdRng::seed_from_u64(8);
    let actions: Vec<f32> = (0..n_envs * 6)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let r_off = off.step(&actions).unwrap().reward.clone();
    let r_on = on.step(&actions).unwrap().reward.clone();
    let b = net.meta().wrench_box.clone();
    let (lo, hi) = (af.rotors[0].thrust_min, af.rotors[0].thrust_max);
    let mut u = vec![0.0; af.rotor_count()];
    let mut saturated = 0;
    for e in 0..n_envs {
        let c: [f64; 6] = std::array::from_fn(|j| actions[e * 6 + j] as f64);
        net.allocate_into(&b.to_wrench(&c), &mut u).unwrap();
        let beyond: f64 = u
            .iter()
            .map(|t| {
                let y = (t - lo) / (hi - lo);
                (y - y.clamp(0.0, 1.0)).abs()
            })
            .sum();
        saturated += usize::from(beyond > 0.0);
        let diff = (r_off[e] - r_on[e]) as f64;
        assert!(
            (diff - 2.0 * beyond).abs() < 1e-4,
            "env {e}: {diff} against {}",
            2.0 * beyond
        );
    }
    // Random box commands leave the set often: the test sees both cases.
    assert!(saturated > 0 && saturated < n_envs, "{saturated}");
}
