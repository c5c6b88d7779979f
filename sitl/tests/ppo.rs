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

/// `controller.onnx` at `path` against `learner`'s deterministic policy
/// `tanh μ(normalize(o))` on the raw observations `raw` (rows of 15):
/// within 1e-5.
fn assert_controller_is_policy(path: &Path, learner: &ppo::Learner, raw: &[f32]) {
    use wrenchpilot::policy::{CONTROLLER_INPUT, CONTROLLER_OUTPUT, NetSpec, OnnxNet};
    let mut net = OnnxNet::load(
        path,
        &NetSpec::named(CONTROLLER_INPUT, CONTROLLER_OUTPUT, 15, 6),
    )
    .unwrap();
    let mut normalized = vec![0.0f32; raw.len()];
    learner.obs_stats.normalize(raw, &mut normalized);
    let mut ws = learner.actor.workspace(1);
    let mut out = [0.0f32; 6];
    for (e, (o, n)) in raw
        .chunks_exact(15)
        .zip(normalized.chunks_exact(15))
        .enumerate()
    {
        net.run(o, &mut out).unwrap();
        let mu = learner.actor.forward(n, &mut ws);
        for j in 0..6 {
            let expect = mu[j].tanh();
            assert!(
                (out[j] - expect).abs() <= 1e-5,
                "row {e} output {j}: {} vs {expect}",
                out[j]
            );
        }
    }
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
    let mut s = ppo::setup(&opts).unwrap();
    // A few iterations, so that the Adam moments, log σ and the statistics
    // are the run's own, not a fresh learner's.
    for _ in 0..3 {
        s.ppo.iterate().unwrap();
    }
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
    let (got, had) = (&t.ppo.learner, &s.ppo.learner);
    let fresh = ppo::Learner::new(opts.ppo.clone(), opts.seed, opts.n_envs);
    assert_eq!(got.actor.params(), had.actor.params());
    assert_eq!(got.critic.params(), had.critic.params());
    assert_eq!(got.log_std, had.log_std);
    assert_eq!(got.adam_actor.m(), had.adam_actor.m());
    assert_eq!(got.adam_actor.v(), had.adam_actor.v());
    assert_eq!(got.adam_critic.m(), had.adam_critic.m());
    assert_eq!(got.adam_critic.v(), had.adam_critic.v());
    assert_eq!(got.adam_log_std.m(), had.adam_log_std.m());
    assert_eq!(got.obs_stats, had.obs_stats);
    // …and those are not what a fresh learner has (the check can fail).
    assert_ne!(got.critic.params(), fresh.critic.params());
    assert_ne!(got.adam_critic.v(), fresh.adam_critic.v());
    assert_ne!(got.log_std, fresh.log_std);
    assert_ne!(got.obs_stats, fresh.obs_stats);
    // Counters and curve start fresh.
    assert_eq!((got.iteration, got.env_steps), (0, 0));
    assert!(got.curve.is_empty());
    // A checkpoint of the other observation frame is refused, naming both.
    let mut prov = toml::Table::new();
    prov.insert("observation".into(), "world".into());
    let world = opts.out.join("world_checkpoint");
    checkpoint::save(&world, &s.ppo.learner, None, &prov).unwrap();
    let mut mixed = opts.clone();
    mixed.init_from = Some(world);
    let err = ppo::setup(&mixed)
        .err()
        .expect("a frame mismatch")
        .to_string();
    assert!(
        err.contains("`world` frame") && err.contains("`heading`") && err.contains("--observation"),
        "{err}"
    );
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
    use wrenchpilot::policy::{CONTROLLER_INPUT, CONTROLLER_OUTPUT};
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
    assert_controller_is_policy(&path, learner, s.ppo.env().observations());
    std::fs::remove_dir_all(&opts.out).ok();
}

/// The bundle's controller is the validated best iterate: the candidates
/// are the successive new best `BEST_WINDOW`-iteration windows by mean
/// return (recomputed here from the curve), `validation.csv` has one row per
/// candidate and the last iterate, the exported one is the row with the
/// highest success rate and then the lowest final error, its checkpoint is
/// in `best_checkpoint/` when it is not the last, and `controller.onnx` is
/// that learner's deterministic policy.
#[test]
fn the_bundle_exports_the_validated_best_iterate() {
    use wrenchpilot::policy::{BUNDLE_FILE, BundleMeta};
    let mut opts = options(64, "best");
    opts.max_steps = 64 * 16 * 14;
    let mut s = ppo::setup(&opts).unwrap();
    let outcome = ppo::train(&mut s, &opts, |_| {}).unwrap();
    let curve = &s.ppo.learner.curve;
    assert_eq!(curve.len(), 14);
    // The deterministic success measure is flown every DETERMINISTIC_EVERY
    // iterations and only then, and it is what the evaluator reports for
    // that learner: the same learner flown again gives the same number
    // (fixed episodes, mean action).
    for p in curve {
        let due = p.iteration % ppo::DETERMINISTIC_EVERY == 0;
        assert_eq!(p.det_success.is_finite(), due, "iteration {}", p.iteration);
        if due {
            assert!((0.0..=1.0).contains(&p.det_success));
        }
    }
    let last = curve.last().copied().unwrap();
    let again = s.evaluator.deterministic(&s.ppo.learner).unwrap();
    if last.det_success.is_finite() {
        assert_eq!(again.success_rate, last.det_success);
    }
    let twice = s.evaluator.deterministic(&s.ppo.learner).unwrap();
    assert_eq!(again.success_rate, twice.success_rate);
    assert_eq!(
        again.final_error_mean.to_bits(),
        twice.final_error_mean.to_bits()
    );
    assert_eq!(again.episodes, ppo::DETERMINISTIC_EPISODES);
    let curve = &s.ppo.learner.curve;
    let w = ppo::BEST_WINDOW;
    // Successive new bests of the window mean, as (end iteration, mean).
    let mut bests: Vec<(u64, f64)> = Vec::new();
    for end in w..=curve.len() {
        let mean = curve[end - w..end]
            .iter()
            .map(|p| p.mean_return)
            .sum::<f64>()
            / w as f64;
        if mean.is_finite() && bests.last().is_none_or(|b| mean > b.1) {
            bests.push((end as u64, mean));
        }
    }
    let kept = &bests[bests.len().saturating_sub(ppo::CANDIDATES)..];
    assert!(!kept.is_empty());
    let by_return: Vec<_> = outcome
        .candidates
        .iter()
        .filter(|c| c.kept_for == "return")
        .collect();
    assert_eq!(by_return.len(), kept.len());
    for (c, (end, mean)) in by_return.iter().zip(kept) {
        assert_eq!(c.point.iteration, *end);
        assert_eq!(c.learner.iteration, *end);
        assert!((c.window_return - mean).abs() <= 1e-9 * mean.abs());
    }
    // Kept for the deterministic measure: evaluated iterates, each at
    // least as good as the one before, the last one the best measured.
    let by_det: Vec<_> = outcome
        .candidates
        .iter()
        .filter(|c| c.kept_for == "deterministic")
        .collect();
    assert!(by_det.len() <= ppo::DET_CANDIDATES);
    let best_det = curve
        .iter()
        .map(|p| p.det_success)
        .filter(|x| x.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    for w in by_det.windows(2) {
        assert!(w[0].point.det_success <= w[1].point.det_success);
    }
    for c in &by_det {
        assert_eq!(c.point.iteration % ppo::DETERMINISTIC_EVERY, 0);
        assert_eq!(c.learner.iteration, c.point.iteration);
    }
    // A det candidate at an iterate that is also a return candidate is
    // flown once (kept as the return candidate).
    let best_det_iterate_kept = outcome
        .candidates
        .iter()
        .any(|c| c.point.det_success == best_det);
    assert!(
        best_det_iterate_kept,
        "the best measured iterate is a candidate"
    );
    let mut iterations: Vec<u64> = outcome
        .candidates
        .iter()
        .map(|c| c.learner.iteration)
        .collect();
    let n = iterations.len();
    iterations.dedup();
    assert_eq!(iterations.len(), n, "a candidate twice");

    ppo::write_outputs(&mut s, &opts, &outcome).unwrap();
    let csv = std::fs::read_to_string(opts.out.join("validation.csv")).unwrap();
    let rows: Vec<(u64, f64, f64)> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[2].parse().unwrap(),
                f[3].parse::<f64>().unwrap(),
            )
        })
        .collect();
    let last_it = s.ppo.learner.iteration;
    let expected_rows = outcome.candidates.len()
        + usize::from(outcome.candidates.last().unwrap().learner.iteration != last_it);
    assert_eq!(rows.len(), expected_rows, "{csv}");
    let err = |e: f64| if e.is_finite() { e } else { f64::INFINITY };
    let mut winner = rows[0];
    for r in &rows[1..] {
        if r.1 > winner.1 || (r.1 == winner.1 && err(r.2) < err(winner.2)) {
            winner = *r;
        }
    }
    let meta = BundleMeta::load(&opts.out.join(BUNDLE_FILE)).unwrap();
    assert_eq!(meta.training.exported_iteration, Some(winner.0), "{csv}");
    assert_eq!(
        meta.training.validation_success_rate,
        Some(winner.1),
        "bundle.toml records the exported row's validation success: {csv}"
    );
    let best_dir = opts.out.join(ppo::BEST_CHECKPOINT);
    let exported = match outcome
        .candidates
        .iter()
        .find(|c| c.point.iteration == winner.0 && winner.0 != last_it)
    {
        Some(c) => {
            let (loaded, env) = checkpoint::load(&best_dir, &opts.ppo).unwrap();
            assert!(env.is_none());
            assert_eq!(loaded.actor, c.learner.actor);
            assert_eq!(loaded.iteration, winner.0);
            &c.learner
        }
        None => {
            assert!(!best_dir.exists(), "best_checkpoint/ for the last iterate");
            &s.ppo.learner
        }
    };
    assert_controller_is_policy(
        &opts.out.join("controller.onnx"),
        exported,
        s.ppo.env().observations(),
    );
    std::fs::remove_dir_all(&opts.out).ok();
}

#[test]
fn a_jump_start_flies_the_deterministic_measure_from_the_first_check() {
    // With a success target, a run from scratch waits for its stochastic
    // success to reach half the target before it flies the measure; a run
    // initialized from a checkpoint flies it at the first check
    // (iteration DETERMINISTIC_EVERY), whatever its stochastic success.
    let every = ppo::DETERMINISTIC_EVERY as usize;
    let mut opts = options(32, "gate");
    opts.target_success = Some(0.95);
    opts.max_steps = (every * 32 * opts.ppo.rollout_steps) as u64;
    let mut scratch = ppo::setup(&opts).unwrap();
    ppo::train(&mut scratch, &opts, |_| {}).unwrap();
    let first = |learner: &ppo::Learner| {
        let p = &learner.curve[every - 1];
        assert_eq!(p.iteration as usize, every);
        (p.success_rate, p.det_success)
    };
    let (stochastic, det) = first(&scratch.ppo.learner);
    assert!(
        stochastic < ppo::DETERMINISTIC_GATE * 0.95,
        "a fresh learner succeeded in {stochastic} of its episodes"
    );
    assert!(det.is_nan(), "scratch flew the measure at {stochastic}");
    let dir = opts.out.join("checkpoint");
    checkpoint::save(&dir, &scratch.ppo.learner, None, &toml::Table::new()).unwrap();
    let mut jump = opts.clone();
    jump.init_from = Some(dir);
    let mut init = ppo::setup(&jump).unwrap();
    ppo::train(&mut init, &jump, |_| {}).unwrap();
    let (stochastic, det) = first(&init.ppo.learner);
    assert!(stochastic < ppo::DETERMINISTIC_GATE * 0.95, "{stochastic}");
    assert!(
        (0.0..=1.0).contains(&det),
        "the jump-start's first check: {det}"
    );
    std::fs::remove_dir_all(&opts.out).ok();
}

#[test]
fn past_the_goal_the_run_ends_with_its_best_iterate_from_the_goal_on() {
    // A goal every learner meets (0 % success) is met at the first check
    // of a jump-start; the run then trains three checks further and ends
    // with the weights of the check that scored best from the goal on,
    // under the whole run's counters and curve. A run stopped at that
    // iteration (training is deterministic for a seed) has the same
    // weights, bit for bit.
    let every = ppo::DETERMINISTIC_EVERY;
    let mut opts = options(32, "past-goal");
    let per_iteration = (32 * opts.ppo.rollout_steps) as u64;
    opts.max_steps = every * per_iteration;
    let mut scratch = ppo::setup(&opts).unwrap();
    ppo::train(&mut scratch, &opts, |_| {}).unwrap();
    let dir = opts.out.join("checkpoint");
    checkpoint::save(&dir, &scratch.ppo.learner, None, &toml::Table::new()).unwrap();
    let mut past = opts.clone();
    past.init_from = Some(dir);
    past.target_success = Some(0.0);
    past.past_goal_steps = 3 * every * per_iteration;
    past.max_steps = 100 * every * per_iteration;
    let mut run = ppo::setup(&past).unwrap();
    let outcome = ppo::train(&mut run, &past, |_| {}).unwrap();
    assert_eq!(outcome.stopped, "target success");
    let reached = outcome.reached.expect("the goal is met");
    assert_eq!(reached.iteration, every);
    let learner = &run.ppo.learner;
    assert_eq!(learner.iteration, 4 * every, "three checks past the goal");
    assert_eq!(learner.env_steps, 4 * every * per_iteration);
    assert_eq!(learner.curve.len() as u64, learner.iteration);
    let checks: Vec<_> = learner
        .curve
        .iter()
        .filter(|p| p.iteration >= every && p.det_success.is_finite())
        .collect();
    assert_eq!(checks.len(), 4, "{checks:?}");
    let settled = outcome.settled.expect("a settled iterate");
    assert_eq!(settled.iteration % every, 0);
    let best = checks
        .iter()
        .map(|p| p.det_success)
        .fold(f64::MIN, f64::max);
    assert_eq!(settled.det_success, best);
    let mut stop = past.clone();
    stop.target_success = None;
    stop.past_goal_steps = 0;
    stop.max_steps = settled.env_steps;
    let mut again = ppo::setup(&stop).unwrap();
    ppo::train(&mut again, &stop, |_| {}).unwrap();
    assert_eq!(again.ppo.learner.iteration, settled.iteration);
    assert_eq!(again.ppo.learner.actor.params(), learner.actor.params());
    assert_eq!(again.ppo.learner.critic.params(), learner.critic.params());
    assert_eq!(again.ppo.learner.log_std, learner.log_std);
    std::fs::remove_dir_all(&opts.out).ok();
}

#[test]
fn init_tilt_widens_the_training_starts_and_nothing_else() {
    // `train --init-tilt-deg 75`: the training's episodes start tilted up
    // to 75° in roll and pitch; every other bound of the distribution is
    // the default one.
    let default = ppo::setup(&options(16, "tilt-default")).unwrap();
    let mut o = options(16, "tilt-75");
    o.init_tilt = Some(75f64.to_radians());
    let wide = ppo::setup(&o).unwrap();
    let (d, w) = (
        default.ppo.env().config().init,
        wide.ppo.env().config().init,
    );
    assert!((d.attitude - 60f64.to_radians()).abs() < 1e-12, "{d:?}");
    assert!((w.attitude - 75f64.to_radians()).abs() < 1e-12, "{w:?}");
    assert_eq!(
        (w.position, w.yaw, w.velocity, w.body_rates),
        (d.position, d.yaw, d.velocity, d.body_rates)
    );
    // Drawn from it, starts steeper than 60° about an axis occur.
    use rand::SeedableRng;
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let steepest = (0..2000)
        .map(|_| {
            let (r, p, _) = w.sample(&mut rng).attitude.euler_angles();
            r.abs().max(p.abs())
        })
        .fold(0.0, f64::max);
    assert!(
        steepest > 70f64.to_radians() && steepest <= 75f64.to_radians() + 1e-9,
        "{}",
        steepest.to_degrees()
    );
}
