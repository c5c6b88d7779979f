//! The environment's frames and signs end to end: a classical geometric
//! controller, mapped into box commands and flown through the frozen
//! allocation net and the batched plant, brings vehicles from the training
//! initial distribution to the set-point.

use std::path::Path;

use nalgebra::Vector3;
use wrenchpilot::Airframe;
use wrenchpilot::policy::{AllocationKind, NetAllocator};
use wrenchpilot_sitl::env::{
    EnvConfig, FrozenAllocation, GeometricController, GeometricGains, RewardTable, VecEnv,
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
