//! One library entry (issue #13 §2): trained end to end on a small budget,
//! recorded whole, and not trained again when asked twice.

use std::path::{Path, PathBuf};

use wrenchpilot_sitl::library::{ENTRY_FILE, EntryRecord, EntrySettings, SEED_FILE, train_entry};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn an_entry_is_trained_recorded_and_resumed_without_retraining() {
    let dir = std::env::temp_dir().join(format!("wp-entry-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let settings = EntrySettings {
        seeds: vec![0, 1],
        max_steps: 40_000,
        target_success: 0.95,
        past_goal_steps: 0,
        n_envs: 16,
        alloc_samples: 2_000,
    };
    let quad = root().join("params/airframes/quad_x.toml");
    let record = train_entry(&quad, &dir, &settings, |_| {}).unwrap();
    assert_eq!(record.airframe, "quad_x");
    assert_eq!(record.seeds.len(), 2);
    // 40 k interactions do not reach 95 %: recorded as discarded, not lost.
    assert_eq!(record.status, "discarded", "{record:?}");
    assert!(record.seeds.iter().all(|s| s.interactions_to_goal.is_none()
        && s.interactions >= 40_000
        && s.stopped == "max steps"));
    assert!(record.allocation_max_error < 1e-6, "{record:?}");
    for f in [
        "airframe.toml",
        "alloc/allocation.onnx",
        "seed-0/controller_checkpoint/actor.safetensors",
        "seed-0/controller_checkpoint/ppo.toml",
        "seed-1/learning_curve.csv",
        "seed-1/bundle.toml",
    ] {
        assert!(dir.join(f).is_file(), "missing {f}");
    }
    let on_disk: EntryRecord =
        toml::from_str(&std::fs::read_to_string(dir.join(ENTRY_FILE)).unwrap()).unwrap();
    assert_eq!(on_disk, record);

    // Asked again: the same record, nothing trained (the seeds' files are
    // untouched).
    let stamp = |f: &str| std::fs::metadata(dir.join(f)).unwrap().modified().unwrap();
    let before = stamp(&format!("seed-0/{SEED_FILE}"));
    let curve = stamp("seed-1/learning_curve.csv");
    let again = train_entry(&quad, &dir, &settings, |_| {}).unwrap();
    assert_eq!(again, record);
    assert_eq!(stamp(&format!("seed-0/{SEED_FILE}")), before);
    // A third seed after an interruption: only it is trained.
    let more = EntrySettings {
        seeds: vec![0, 1, 2],
        ..settings.clone()
    };
    let grown = train_entry(&quad, &dir, &more, |_| {}).unwrap();
    assert_eq!(grown.seeds.len(), 3);
    assert_eq!(grown.seeds[..2], record.seeds[..]);
    assert_eq!(stamp("seed-1/learning_curve.csv"), curve);
    // Another airframe in the same directory is refused.
    let hex = root().join("params/airframes/hex_x.toml");
    let e = train_entry(&hex, &dir, &settings, |_| {}).unwrap_err();
    assert!(e.to_string().contains("another airframe"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_small_library_builds_and_a_second_run_trains_nothing() {
    use wrenchpilot_sitl::library::{BuildSettings, LIBRARY_FILE, SamplingConfig, build_library};
    let dir = std::env::temp_dir().join(format!("wp-library-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = SamplingConfig::load(&root().join("params/sampling.toml"), &root()).unwrap();
    let settings = BuildSettings {
        families: vec!["quad".into(), "hex".into()],
        count: 1,
        neighbours: 1,
        sampling_seed: 1,
        entry: EntrySettings {
            seeds: vec![0],
            max_steps: 20_000,
            target_success: 0.95,
            past_goal_steps: 0,
            n_envs: 16,
            alloc_samples: 2_000,
        },
    };
    let mut started = Vec::new();
    let index = build_library(&config, &settings, &dir, |p| {
        if let wrenchpilot_sitl::library::BuildProgress::Entry(_, _, name) = p {
            started.push(name.to_string());
        }
    })
    .unwrap();
    let names: Vec<&str> = index.entries.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "quad_s1_000",
            "quad_s1_000_n0",
            "hex_s1_000",
            "hex_s1_000_n0"
        ]
    );
    assert_eq!(started.len(), 4);
    assert!(index.entries.iter().all(|e| e.status == "discarded"));
    assert_eq!(index.entries[2].rotors, 6);
    assert_eq!(index.entries[1].neighbour, Some(0));
    let on_disk: wrenchpilot_sitl::library::LibraryIndex =
        toml::from_str(&std::fs::read_to_string(dir.join(LIBRARY_FILE)).unwrap()).unwrap();
    assert_eq!(on_disk, index);
    let stamp = std::fs::metadata(dir.join("entries/hex_s1_000/entry.toml"))
        .unwrap()
        .modified()
        .unwrap();
    let again = build_library(&config, &settings, &dir, |_| {}).unwrap();
    assert_eq!(again, index);
    assert_eq!(
        std::fs::metadata(dir.join("entries/hex_s1_000/entry.toml"))
            .unwrap()
            .modified()
            .unwrap(),
        stamp
    );
    let _ = std::fs::remove_dir_all(&dir);
}
