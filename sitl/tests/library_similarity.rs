//! The similarity measures (issue #13 §3) on cases with known answers, and
//! the selection from a small hand-made library.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use wrenchpilot::Airframe;
use wrenchpilot::policy::{AllocationKind, NetAllocator};
use wrenchpilot_sitl::env::{FrozenAllocation, RewardKind, RewardTable};
use wrenchpilot_sitl::library::{
    Measure, RewardMeasureSettings, acceleration_map, admissible_accelerations,
    augmented_parameters, m_c, m_r, m_wd, rotor_rotation, select,
};
use wrenchpilot_sitl::train::ppo::{PpoConfig, checkpoint};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn airframe(name: &str) -> Airframe {
    Airframe::load(&root().join(format!("params/airframes/{name}.toml"))).unwrap()
}

#[test]
fn rotor_rotations_take_body_z_onto_the_axis() {
    for axis in [
        Vector3::z(),
        -Vector3::z(),
        Vector3::new(0.3, -0.2, 0.93).normalize(),
        Vector3::x(),
    ] {
        let r = rotor_rotation(&axis);
        assert!((r * Vector3::z() - axis).norm() < 1e-12, "{axis:?}");
        assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-12);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }
}

#[test]
fn m_c_is_zero_for_the_same_airframe_and_the_shift_for_a_moved_rotor() {
    let a = airframe("quad_x");
    assert_eq!(m_c(&a, &a).unwrap(), 0.0);
    assert_eq!(augmented_parameters(&a).len(), 4 * 9 + 9);
    let mut b = a.clone();
    let d = Vector3::new(0.01, -0.02, 0.005);
    b.rotors[2].position += d;
    assert!((m_c(&a, &b).unwrap() - d.norm()).abs() < 1e-12);
    // A known inertia change: ΔJ_xx alone.
    let mut c = a.clone();
    c.inertia[(0, 0)] += 1e-3;
    assert!((m_c(&a, &c).unwrap() - 1e-3).abs() < 1e-12);
    // Rotor counts differ: refused, naming both.
    let err = m_c(&a, &airframe("hex_x")).unwrap_err().to_string();
    assert!(err.contains("quad_x") && err.contains("hex_x"), "{err}");
}

#[test]
fn admissible_samples_are_uniform_in_the_set() {
    // Where there are as many rotors as the set has dimensions (quad_x: 4
    // and rank 4; hex_random: 6 and rank 6) the set is a parallelotope and
    // its thrusts are unique: uniform in the set means uniform thrusts in
    // their box. So each thrust, recovered by the pseudo-inverse
    // independently of the sampler's QP, must lie within its bounds and be
    // uniform between them (quartile fractions within 0.06 of 1/4 at 1000
    // samples: about 4 standard deviations).
    for name in ["quad_x", "hex_random"] {
        let af = airframe(name);
        let a = acceleration_map(&af);
        let n = 1000;
        let samples = admissible_accelerations(&af, n, 5).unwrap();
        assert_eq!(samples.len(), n);
        let pinv = a.clone().pseudo_inverse(1e-12).unwrap();
        let mut quartiles = vec![[0usize; 4]; af.rotor_count()];
        for s in &samples {
            let p = nalgebra::DVector::from_column_slice(s.as_slice());
            let u = &pinv * &p;
            assert!(
                (&a * &u - &p).norm() < 1e-9 * p.norm().max(1.0),
                "{name}: off the set's span"
            );
            for (i, r) in af.rotors.iter().enumerate() {
                let f = (u[i] - r.thrust_min) / r.thrust_range();
                // The sampler accepts a residual of 1e-7 of the set's size.
                assert!((-1e-5..=1.0 + 1e-5).contains(&f), "{name} rotor {i}: {f}");
                quartiles[i][((f * 4.0) as usize).min(3)] += 1;
            }
        }
        for (i, q) in quartiles.iter().enumerate() {
            for &c in q {
                let frac = c as f64 / n as f64;
                assert!(
                    (frac - 0.25).abs() < 0.06,
                    "{name} rotor {i}: quartiles {q:?}"
                );
            }
        }
    }
    // hex_x is planar: six rotors, a rank-4 set, so the thrusts are not
    // unique and their images would crowd its middle. Samples must stay in
    // the set's extent and reach out to it along every axis it spans.
    let af = airframe("hex_x");
    let a = acceleration_map(&af);
    let samples = admissible_accelerations(&af, 1000, 5).unwrap();
    for k in 0..6 {
        let (mut lo, mut hi) = (0.0, 0.0);
        for (i, r) in af.rotors.iter().enumerate() {
            let c = a[(k, i)];
            lo += (c * r.thrust_min).min(c * r.thrust_max);
            hi += (c * r.thrust_min).max(c * r.thrust_max);
        }
        let (smin, smax) = samples
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), s| {
                (l.min(s[k]), h.max(s[k]))
            });
        let span = hi - lo;
        if span < 1e-9 {
            assert!(smin.abs() < 1e-9 && smax.abs() < 1e-9, "hex_x axis {k}");
            continue;
        }
        assert!(
            smin >= lo - 1e-9 * span && smax <= hi + 1e-9 * span,
            "hex_x axis {k}"
        );
        assert!(
            (smax - smin) > 0.6 * span,
            "hex_x axis {k}: {} of {span}",
            smax - smin
        );
    }
}

#[test]
fn m_wd_is_zero_for_the_same_airframe_and_grows_with_the_difference() {
    let a = airframe("quad_x");
    assert_eq!(m_wd(&a, &a, 1).unwrap(), 0.0);
    let heavier = |f: f64| {
        let mut b = a.clone();
        b.mass *= f;
        b
    };
    let near = m_wd(&a, &heavier(1.1), 1).unwrap();
    let far = m_wd(&a, &heavier(1.6), 1).unwrap();
    assert!(0.0 < near && near < far, "{near} {far}");
    // Another rotor count is fine for m_wd (the sets live in one space).
    assert!(m_wd(&a, &airframe("hex_x"), 1).unwrap() > near);
}

fn learner(bundle: &str) -> wrenchpilot_sitl::train::ppo::Learner {
    let dir = root()
        .join("models")
        .join(bundle)
        .join("controller_checkpoint");
    checkpoint::load(&dir, &PpoConfig::default()).unwrap().0
}

/// quad_x, its shipped unconstrained allocation net and the library's
/// position-only reward.
fn quad_net_reward() -> (Airframe, NetAllocator, wrenchpilot_sitl::env::RewardWeights) {
    let quad = airframe("quad_x");
    let net = NetAllocator::load(
        &root().join("models/quad_x"),
        AllocationKind::Unconstrained,
        &quad,
    )
    .unwrap();
    let reward = RewardTable::shipped()
        .unwrap()
        .get(RewardKind::PositionOnly)
        .clone();
    (quad, net, reward)
}

#[test]
fn m_r_ranks_the_airframes_own_policy_above_another_airframes() {
    let (quad, net, reward) = quad_net_reward();
    let alloc = FrozenAllocation::from_onnx(net.net()).unwrap();
    let settings = RewardMeasureSettings {
        n_envs: 64,
        ..RewardMeasureSettings::default()
    };
    let own = m_r(
        &learner("quad_x"),
        &quad,
        alloc.clone(),
        reward.clone(),
        &settings,
    )
    .unwrap();
    let other = m_r(&learner("hex_x"), &quad, alloc, reward, &settings).unwrap();
    println!("m_r on quad_x: its own policy {own:?}, hex_x's {other:?}");
    // One episode of 500 steps per environment, a crash ends it early.
    for m in [&own, &other] {
        assert!(m.interactions <= 64 * 500);
        assert_eq!(m.interactions == 64 * 500, m.crashes == 0, "{m:?}");
    }
    assert!(own.mean_return > other.mean_return, "{own:?} vs {other:?}");
}

/// A library made by hand from the shipped checkpoints: `own` (quad_x),
/// `hex` (hex_x) and `dropped` (no seed reached the goal).
fn hand_made_library(dir: &Path) {
    hand_made_library_of(
        dir,
        &[
            ("own", "quad_x", "quad_x", true),
            ("hex", "hex_x", "hex_x", true),
            ("dropped", "quad_x", "quad_x", false),
        ],
    );
}

/// A library of entries (name, airframe, the bundle whose controller
/// checkpoint it holds, learned or discarded); each holds its airframe's
/// shipped unconstrained allocation net.
fn hand_made_library_of(dir: &Path, entries: &[(&str, &str, &str, bool)]) {
    use wrenchpilot_sitl::library::{
        BuildSettings, ENTRY_FILE, ENTRY_FORMAT_VERSION, EntryRecord, EntrySettings, IndexRow,
        LIBRARY_FILE, LIBRARY_FORMAT_VERSION, LibraryIndex, SeedRecord,
    };
    let _ = std::fs::remove_dir_all(dir);
    let settings = EntrySettings::library();
    let mut rows = Vec::new();
    for &(name, frame, bundle, learned) in entries {
        let e = dir.join("entries").join(name);
        let ck = e.join("seed-0/controller_checkpoint");
        std::fs::create_dir_all(&ck).unwrap();
        std::fs::copy(
            root().join(format!("params/airframes/{frame}.toml")),
            e.join("airframe.toml"),
        )
        .unwrap();
        // The entry's allocation net (only its metadata is read: the box
        // version the policy commands in).
        std::fs::create_dir_all(e.join("alloc")).unwrap();
        for f in ["allocation.toml", "allocation.onnx"] {
            std::fs::copy(
                root().join("models").join(frame).join(f),
                e.join("alloc").join(f),
            )
            .unwrap();
        }
        let src = root()
            .join("models")
            .join(bundle)
            .join("controller_checkpoint");
        for f in std::fs::read_dir(&src).unwrap() {
            let f = f.unwrap();
            std::fs::copy(f.path(), ck.join(f.file_name())).unwrap();
        }
        let record = EntryRecord {
            format_version: ENTRY_FORMAT_VERSION,
            airframe: frame.into(),
            airframe_sha256: String::new(),
            status: if learned { "learned" } else { "discarded" }.into(),
            settings: settings.clone(),
            seeds: vec![SeedRecord {
                format_version: ENTRY_FORMAT_VERSION,
                seed: 0,
                interactions_to_goal: learned.then_some(1_000_000),
                interactions: 1_000_000,
                stopped: "target".into(),
                wall_s: 1.0,
                best_det_success: Some(0.96),
            }],
            allocation_max_error: 0.0,
            provenance: "test".into(),
        };
        std::fs::write(e.join(ENTRY_FILE), toml::to_string(&record).unwrap()).unwrap();
        rows.push(IndexRow {
            name: name.into(),
            family: frame.into(),
            rotors: airframe(frame).rotor_count(),
            base: rows.len(),
            neighbour: None,
            status: record.status.clone(),
            median_interactions: record.median_interactions(),
        });
    }
    let index = LibraryIndex {
        format_version: LIBRARY_FORMAT_VERSION,
        settings: BuildSettings {
            families: vec!["quad".into(), "hex".into()],
            count: 1,
            neighbours: 0,
            sampling_seed: 1,
            entry: settings,
        },
        entries: rows,
        rejected: Default::default(),
    };
    std::fs::write(dir.join(LIBRARY_FILE), toml::to_string(&index).unwrap()).unwrap();
}

#[test]
fn select_ranks_a_hand_made_library_by_each_measure() {
    let dir = std::env::temp_dir().join(format!("wp-select-{}", std::process::id()));
    hand_made_library(&dir);
    let quad = airframe("quad_x");
    let alloc = root().join("models/quad_x");
    for measure in [Measure::R, Measure::Wd, Measure::C] {
        let s = select(&dir, &quad, &alloc, measure).unwrap();
        let names: Vec<&str> = s.ranking.iter().map(|r| r.entry.as_str()).collect();
        assert_eq!(names[0], "own", "{measure:?}: {names:?}");
        assert!(s.skipped.iter().any(|(n, _)| n == "dropped"), "{measure:?}");
        assert!(
            s.ranking[0]
                .checkpoint
                .ends_with("seed-0/controller_checkpoint")
        );
        match measure {
            Measure::R => {
                assert_eq!(names, ["own", "hex"]);
                assert!(s.interactions > 0);
            }
            Measure::Wd => {
                assert_eq!(s.ranking[0].score, 0.0);
                assert_eq!(s.interactions, 0);
            }
            Measure::C => {
                // hex_x has six rotors: not comparable by m_c.
                assert_eq!(names, ["own"]);
                assert!(
                    s.skipped
                        .iter()
                        .any(|(n, why)| n == "hex" && why.contains("rotor"))
                );
            }
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn m_r_screening_flies_the_best_few_in_full_and_ranks_as_the_full_measure_does() {
    use wrenchpilot_sitl::library::{RankingSettings, RewardMeasureSettings, select_among};
    let dir = std::env::temp_dir().join(format!("wp-select-screen-{}", std::process::id()));
    // Six learned entries: three policies of quad_x (two of them the same
    // checkpoint), two of hex_x, one of hex_random.
    hand_made_library_of(
        &dir,
        &[
            ("own", "quad_x", "quad_x", true),
            ("own_copy", "quad_x", "quad_x", true),
            ("constrained", "quad_x", "quad_x_constrained", true),
            ("hex", "hex_x", "hex_x", true),
            ("hex_copy", "hex_x", "hex_x", true),
            ("hex_random", "hex_random", "hex_random", true),
        ],
    );
    let quad = airframe("quad_x");
    let alloc = root().join("models/quad_x");
    let m_r = RewardMeasureSettings {
        n_envs: 16,
        steps: 200,
        ..RewardMeasureSettings::default()
    };
    let full = select_among(
        &dir,
        &quad,
        &alloc,
        Measure::R,
        &RankingSettings::unscreened(m_r),
        &|_| true,
    )
    .unwrap();
    assert!(full.ranking.iter().all(|r| r.envs == Some(16)));
    let screened_settings = RankingSettings {
        m_r,
        screen_envs: 4,
        finalists: 3,
    };
    // 6·4 + 3·16 = 72 episodes against 6·16 = 96.
    assert!(screened_settings.screens(6));
    let screened = select_among(&dir, &quad, &alloc, Measure::R, &screened_settings, &|_| {
        true
    })
    .unwrap();
    let envs: Vec<_> = screened.ranking.iter().map(|r| r.envs).collect();
    assert_eq!(
        envs,
        [Some(16), Some(16), Some(16), Some(4), Some(4), Some(4)]
    );
    assert_eq!(screened.screen_envs, Some(4));
    assert_eq!(full.screen_envs, None);
    // The finalists are flown anew in full (their scores are the
    // unscreened ones), the others keep their screening's.
    for r in &screened.ranking[..3] {
        let f = full.ranking.iter().find(|f| f.entry == r.entry).unwrap();
        assert_eq!(r.score, f.score, "{}", r.entry);
    }
    let cheap = select_among(
        &dir,
        &quad,
        &alloc,
        Measure::R,
        &RankingSettings::unscreened(RewardMeasureSettings { n_envs: 4, ..m_r }),
        &|_| true,
    )
    .unwrap();
    for r in &screened.ranking[3..] {
        let c = cheap.ranking.iter().find(|c| c.entry == r.entry).unwrap();
        assert_eq!(r.score, c.score, "{}", r.entry);
    }
    // The finalists are quad_x's three policies, and the choice is the
    // full measure's, for less.
    let mut finalists: Vec<&str> = screened.ranking[..3]
        .iter()
        .map(|r| r.entry.as_str())
        .collect();
    finalists.sort();
    assert_eq!(finalists, ["constrained", "own", "own_copy"]);
    assert_eq!(screened.ranking[0].entry, full.ranking[0].entry);
    assert!(
        screened.interactions < full.interactions,
        "{} against {}",
        screened.interactions,
        full.interactions
    );
    // One finalist: the screening's best, flown in full, then the rest.
    let one = select_among(
        &dir,
        &quad,
        &alloc,
        Measure::R,
        &RankingSettings {
            finalists: 1,
            ..screened_settings
        },
        &|_| true,
    )
    .unwrap();
    let envs: Vec<_> = one.ranking.iter().map(|r| r.envs).collect();
    assert_eq!(envs[..2], [Some(16), Some(4)]);
    // As many finalists as entries: no screening, every entry in full.
    let all = select_among(
        &dir,
        &quad,
        &alloc,
        Measure::R,
        &RankingSettings {
            finalists: 6,
            ..screened_settings
        },
        &|_| true,
    )
    .unwrap();
    assert_eq!(all.screen_envs, None);
    assert_eq!(all.interactions, full.interactions);
    // Where screening would not fly fewer episodes it is skipped: the
    // defaults (8 environments, 4 finalists of 64) screen five entries,
    // not four.
    assert!(!screened_settings.screens(3));
    assert!(!RankingSettings::unscreened(m_r).screens(1000));
    let defaults = RankingSettings::default();
    assert!(defaults.screens(5) && !defaults.screens(4));
    assert!(
        !RankingSettings {
            screen_envs: 64,
            ..defaults
        }
        .screens(100)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn m_r_s_first_environments_start_where_a_smaller_flight_s_do() {
    // Screening in 8 environments flies the first 8 initial states of the
    // full measure's 64 (README, library select).
    use wrenchpilot::policy::ObservationFrame;
    use wrenchpilot_sitl::env::{EnvConfig, InitDistribution, VecEnv};
    use wrenchpilot_sitl::library::M_R_SEED;
    use wrenchpilot_sitl::plant::Fidelity;
    let (quad, net, reward) = quad_net_reward();
    let observations = |n: usize| {
        let mut cfg = EnvConfig::new(n, Fidelity::Low, reward.clone(), M_R_SEED);
        cfg.stagger = false;
        cfg.observation = ObservationFrame::Heading;
        cfg.init = InitDistribution::for_frame(ObservationFrame::Heading);
        let env = VecEnv::new(&quad, FrozenAllocation::from_onnx(net.net()).unwrap(), cfg).unwrap();
        env.observations().to_vec()
    };
    let (small, large) = (observations(8), observations(64));
    assert_eq!(small[..], large[..small.len()]);
    assert_ne!(large[..small.len()], large[small.len()..2 * small.len()]);
}

#[test]
fn a_library_jump_start_scores_every_rotor_count_unless_told_otherwise() {
    use wrenchpilot_sitl::train::ppo::{self, TrainOptions};
    let dir = std::env::temp_dir().join(format!("wp-jump-rotors-{}", std::process::id()));
    hand_made_library_of(
        &dir,
        &[
            ("hex", "hex_x", "hex_x", true),
            ("dropped", "quad_x", "quad_x", false),
        ],
    );
    let mut opts = TrainOptions::new(root().join("params/airframes/quad_x.toml"), dir.join("run"));
    opts.n_envs = 16;
    opts.reward = RewardKind::PositionOnly;
    opts.library = Some(dir.clone());
    // By default the quad is jump-started from the hexarotor entry.
    let s = ppo::setup(&opts).unwrap();
    let sel = s.selection.expect("a selection");
    assert_eq!(sel.entry, "hex");
    assert_eq!((sel.rotors, sel.m_r_envs), (None, Some(64)));
    // Told to keep to its rotor count, it finds no learned quad entry.
    opts.library_same_rotor_count = true;
    let err = ppo::setup(&opts).err().expect("no quad entry").to_string();
    assert!(
        err.contains("only the entries with 4 rotors")
            && err.contains("--library-same-rotor-count")
            && err.contains("dropped: discarded"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Marks entry `name`'s allocation net as built with box version `v`.
fn mark_box_version(dir: &Path, name: &str, v: u32) {
    let meta = dir.join("entries").join(name).join("alloc/allocation.toml");
    let text = std::fs::read_to_string(&meta).unwrap();
    let text = text.replacen("rotors = ", &format!("box_version = {v}\nrotors = "), 1);
    std::fs::write(&meta, text).unwrap();
}

#[test]
fn m_r_skips_an_entry_whose_policy_commands_in_another_box_version() {
    let dir = std::env::temp_dir().join(format!("wp-select-box-{}", std::process::id()));
    hand_made_library(&dir);
    // The hex entry's net says it was built with box version 3; the new
    // airframe's net (models/quad_x, written before the field) is version 2.
    mark_box_version(&dir, "hex", 3);
    let s = select(
        &dir,
        &airframe("quad_x"),
        &root().join("models/quad_x"),
        Measure::R,
    )
    .unwrap();
    let names: Vec<&str> = s.ranking.iter().map(|r| r.entry.as_str()).collect();
    assert_eq!(names, ["own"]);
    let (_, why) = s
        .skipped
        .iter()
        .find(|(n, _)| n == "hex")
        .expect("hex skipped");
    assert!(
        why.contains("box version 3") && why.contains("version 2"),
        "{why}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_library_jump_start_initializes_from_the_best_entry_and_counts_its_cost() {
    use wrenchpilot_sitl::train::ppo::{self, TrainOptions};
    let dir = std::env::temp_dir().join(format!("wp-jump-{}", std::process::id()));
    hand_made_library(&dir);
    let mut opts = TrainOptions::new(root().join("params/airframes/quad_x.toml"), dir.join("run"));
    opts.n_envs = 16;
    opts.reward = RewardKind::PositionOnly;
    opts.library = Some(dir.clone());
    let s = ppo::setup(&opts).unwrap();
    let sel = s.selection.clone().expect("a selection");
    assert_eq!(sel.entry, "own");
    assert_eq!(sel.measure, "r");
    assert!(sel.interactions > 0);
    // The learner is the entry's, and the run's interactions start at what
    // the selection cost.
    let own = learner("quad_x");
    assert_eq!(s.ppo.learner.actor.params(), own.actor.params());
    assert_eq!(s.ppo.learner.adam_critic.v(), own.adam_critic.v());
    assert_eq!(s.ppo.learner.env_steps, sel.interactions);
    assert!(
        s.init_from
            .as_ref()
            .unwrap()
            .ends_with("entries/own/seed-0/controller_checkpoint")
    );
    // With --init-from as well it is refused.
    let mut both = opts.clone();
    both.init_from = Some(dir.join("entries/hex/seed-0/controller_checkpoint"));
    let err = ppo::setup(&both).err().expect("refused").to_string();
    assert!(err.contains("--library"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// One seed of 20 k interactions on 16 environments: the savings tests' runs.
fn tiny_training() -> wrenchpilot_sitl::library::EntrySettings {
    wrenchpilot_sitl::library::EntrySettings {
        seeds: vec![0],
        max_steps: 20_000,
        target_success: 0.95,
        past_goal_steps: 0,
        n_envs: 16,
        alloc_samples: 2_000,
    }
}

#[test]
fn the_savings_experiment_runs_end_to_end_on_a_tiny_budget() {
    use wrenchpilot_sitl::library::{SavingsSettings, Variant, savings, summarize, write_savings};
    let dir = std::env::temp_dir().join(format!("wp-savings-{}", std::process::id()));
    hand_made_library(&dir);
    // The experiment fits the held-out airframe's net today (box version
    // 3); the entries' shipped nets predate the field (version 2) but on
    // quad_x and hex_x both versions are the same command → wrench map
    // (tests/wrench_box.rs), so they are marked as version 3.
    for name in ["own", "hex", "dropped"] {
        mark_box_version(&dir, name, 3);
    }
    let settings = SavingsSettings {
        airframes: vec![root().join("params/airframes/quad_x.toml")],
        variants: vec![Variant::Full, Variant::Cross, Variant::Random],
        training: tiny_training(),
    };
    let out = dir.join("out");
    let runs = savings(&dir, &settings, &out, |_| {}).unwrap();
    let kinds: Vec<(&str, &str)> = runs.iter().map(|r| (r.variant, r.entry.as_str())).collect();
    // m_r over the quads of the library picks quad_x's own policy; over
    // the other rotor count the hex; the random pick is among the learned
    // quads, of which there is one.
    assert_eq!(kinds[0], ("scratch", ""));
    assert_eq!(kinds[1], ("full", "own"));
    assert_eq!(kinds[2], ("cross", "hex"));
    assert_eq!(kinds[3], ("random", "own"));
    // Scoring is counted: a jump-started run starts at its cost (here more
    // than the 20 k budget: it ends where it starts, without the goal).
    assert!(runs[1].scoring_interactions > 20_000, "{:?}", runs[1]);
    assert_eq!(runs[1].interactions, runs[1].scoring_interactions);
    assert!(runs[1].interactions_to_goal.is_none());
    // Scratch uses its budget; the random pick uses its budget or reaches
    // the goal (quad_x's own policy may meet it at once).
    let spent = |r: &wrenchpilot_sitl::library::SavingsRun| {
        r.interactions >= 20_000 || r.interactions_to_goal == Some(r.interactions)
    };
    assert!(
        runs[0].interactions >= 20_000 && spent(&runs[3]),
        "{runs:?}"
    );
    assert_eq!(runs[3].scoring_interactions, 0);
    let rows = summarize(&runs, settings.training.max_steps);
    let written = write_savings(&out, &runs, &rows).unwrap();
    let csv = std::fs::read_to_string(&written[1]).unwrap();
    assert!(
        csv.starts_with("rotors,variant,savings_median,savings_p25,savings_p75\n"),
        "{csv}"
    );
    assert_eq!(csv.lines().count(), 1 + rows.len());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_variant_without_an_entry_to_start_from_is_skipped_not_fatal() {
    // A small library can lose the only entry a variant may start from
    // (`library paper --quick` lost its one hexarotor base airframe): the
    // experiment says so and goes on with the other runs.
    use wrenchpilot_sitl::library::{
        ENTRY_FILE, LIBRARY_FILE, SavingsProgress, SavingsSettings, Variant, savings,
    };
    let dir = std::env::temp_dir().join(format!("wp-savings-skip-{}", std::process::id()));
    hand_made_library(&dir);
    for name in ["own", "hex", "dropped"] {
        mark_box_version(&dir, name, 3);
    }
    let index = dir.join(LIBRARY_FILE);
    let text = std::fs::read_to_string(&index).unwrap();
    let mut table: toml::Table = toml::from_str(&text).unwrap();
    for row in table["entries"].as_array_mut().unwrap() {
        if row["name"].as_str() == Some("hex") {
            row.as_table_mut()
                .unwrap()
                .insert("status".into(), "discarded".into());
        }
    }
    std::fs::write(&index, toml::to_string(&table).unwrap()).unwrap();
    let record = dir.join("entries/hex").join(ENTRY_FILE);
    let mut entry: toml::Table =
        toml::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    entry.insert("status".into(), "discarded".into());
    for seed in entry["seeds"].as_array_mut().unwrap() {
        seed.as_table_mut().unwrap().remove("interactions_to_goal");
    }
    std::fs::write(&record, toml::to_string(&entry).unwrap()).unwrap();
    let settings = SavingsSettings {
        airframes: vec![root().join("params/airframes/quad_x.toml")],
        variants: vec![Variant::Cross, Variant::Full],
        training: tiny_training(),
    };
    let mut skipped = Vec::new();
    let runs = savings(&dir, &settings, &dir.join("out"), |p| {
        if let SavingsProgress::Skipped(name, variant, seed, why) = p {
            skipped.push(format!("{name} {variant} {seed}: {why}"));
        }
    })
    .unwrap();
    let kinds: Vec<&str> = runs.iter().map(|r| r.variant).collect();
    assert_eq!(kinds, ["scratch", "full"]);
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert!(
        skipped[0].starts_with("quad_x cross 0: ") && skipped[0].contains("discarded"),
        "{skipped:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn correlate_runs_end_to_end_on_a_tiny_budget() {
    use wrenchpilot_sitl::library::{
        CorrelateProgress, GOALS, correlate_runs, correlation_rows, write_correlation,
    };
    let dir = std::env::temp_dir().join(format!("wp-correlate-{}", std::process::id()));
    hand_made_library(&dir);
    // A second quad entry (quad_x again, its own copy) so that each quad
    // has a source; every entry gets a scratch curve that reaches 50 % and
    // 70 % at 1 M and 2 M interactions.
    let own = dir.join("entries/own");
    let twin = dir.join("entries/twin");
    std::fs::create_dir_all(&twin).unwrap();
    let status = std::process::Command::new("cp")
        .arg("-r")
        .arg(own.join("."))
        .arg(&twin)
        .status()
        .unwrap();
    assert!(status.success());
    let index_path = dir.join("library.toml");
    let mut index: wrenchpilot_sitl::library::LibraryIndex =
        toml::from_str(&std::fs::read_to_string(&index_path).unwrap()).unwrap();
    let mut row = index.entries[0].clone();
    row.name = "twin".into();
    index.entries.push(row);
    std::fs::write(&index_path, toml::to_string(&index).unwrap()).unwrap();
    for e in ["own", "twin", "hex"] {
        std::fs::write(
            dir.join("entries")
                .join(e)
                .join("seed-0/learning_curve.csv"),
            "iteration,env_steps,det_success\n1,1000000,0.55\n2,2000000,0.75\n",
        )
        .unwrap();
    }
    let mut done = Vec::new();
    let runs = correlate_runs(&dir, 3, 1, Some(20_000), &dir.join("pairs"), |p| {
        if let CorrelateProgress::Done(r) = p {
            done.push(format!("{}<-{}", r.target, r.source));
        }
    })
    .unwrap();
    // Quads pair with each other only; the lone hex has no partner; the
    // discarded entry takes no part.
    done.sort();
    assert_eq!(done, ["own<-twin", "twin<-own"]);
    for r in &runs {
        assert_eq!(r.rotors, 4);
        assert_eq!(r.m_c, 0.0, "the same airframe");
        assert_eq!(r.m_wd, 0.0);
        assert!(r.m_r > 0.0);
        // 20 k interactions reach nothing: censored at the budget, so the
        // saving is the scratch run's interactions less the budget.
        assert_eq!(r.saved.len(), GOALS.len());
        assert_eq!(r.saved[0], 1_000_000.0 - 20_000.0, "{r:?}");
        assert_eq!(r.saved[1], 2_000_000.0 - 20_000.0);
        assert!(r.saved[2].is_nan() && r.saved[3].is_nan());
    }
    // Two pairs are too few for a correlation: no rows, but the files.
    let rows = correlation_rows(&runs);
    assert!(rows.is_empty());
    let written = write_correlation(&dir.join("out"), &runs, &rows).unwrap();
    assert_eq!(written.len(), 2);
    std::fs::remove_dir_all(&dir).ok();
}
