//! A flight written to MCAP, read back, and replayed through a fresh step
//! to identical setpoints; a tampered record is caught; a record cut short
//! is read up to its last complete chunk; a record is never overwritten;
//! a flight with a model swap replays every tick with the bundle that flew
//! it, and the supervisor re-driven from the record's journal does what
//! the daemon did.

use std::path::PathBuf;

use wrenchpilot::Airframe;
use wrenchpilot::daemon::{
    COMMAND_TOPIC, DaemonConfig, InputRecord, McapRecorder, REFERENCE_TOPIC, STATE_TOPIC,
    SUPERVISOR_TOPIC, TIMING_TOPIC, read_recording, record_file, replay, replay_supervisor,
    replay_with, validate_bundle, validate_bundle_for,
};
use wrenchpilot_sitl::fly::{FlyOptions, Scenario, fly_blocking};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn record(force_qp: bool, scenario: Scenario, name: &str) -> (PathBuf, usize) {
    let dir = std::env::temp_dir().join(format!("wp-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = record_file(&dir.join(name));
    let _ = std::fs::remove_file(&path);
    let mut o = FlyOptions::new(
        &root().join("params/airframes/quad_x.toml"),
        &root().join("models/quad_x"),
        scenario,
    );
    o.duration_s = Some(4.0);
    o.daemon.force_qp = force_qp;
    // Recorded by the flight itself, with the configuration it flew (the
    // trajectory among it: the replay holds the integral action where
    // the supervisor did).
    o.record = Some(path.clone());
    let f = fly_blocking(&o).unwrap();
    (path, f.ticks.len())
}

/// The supervisor re-driven from `rec`'s journal, its steps (the first
/// and each swapped-in bundle) built for `af` as the daemon with the
/// recorded settings builds them.
fn supervisor_replay(
    rec: &wrenchpilot::daemon::Recording,
    af: &Airframe,
) -> Option<wrenchpilot::daemon::SupervisorReplay> {
    let config = rec.meta.daemon.clone().unwrap_or_default();
    let build = |bundle: &std::path::Path| {
        validate_bundle_for(af, bundle, &config)
            .map(|(s, _)| s)
            .map_err(|e| e.to_string())
    };
    let first = build(&root().join("models/quad_x")).unwrap();
    replay_supervisor(rec, first, |bundle| build(std::path::Path::new(bundle)))
}

fn fresh_step() -> wrenchpilot::daemon::ControlStep {
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    validate_bundle(&af, &root().join("models/quad_x"))
        .unwrap()
        .0
}

#[test]
fn a_recorded_flight_replays_to_identical_setpoints() {
    for (force_qp, scenario, name) in [
        (false, Scenario::Lissajous, "liss.mcap"),
        (true, Scenario::Step, "qp.mcap"),
    ] {
        let (path, ticks) = record(force_qp, scenario, name);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89MCAP0\r\n", "not an MCAP file");
        let rec = read_recording(&path).unwrap();
        assert_eq!(rec.ticks.len(), ticks);
        // Every setting of the step survives the file, the height
        // decoupling among them (a record without it reads as off).
        let flown = DaemonConfig {
            force_qp,
            ..DaemonConfig::default()
        }
        .step_settings();
        assert!(flown.height_decoupling);
        assert_eq!(rec.meta.step, flown);
        let r = replay(&rec, &mut fresh_step());
        assert_eq!(r.ticks, ticks);
        assert_eq!(r.mismatches, 0, "{r:?} ({name})");
        assert_eq!(r.max_control_diff, 0.0);
    }
}

#[test]
fn a_tampered_record_does_not_replay() {
    let (path, _) = record(false, Scenario::Hover, "hover.mcap");
    let mut rec = read_recording(&path).unwrap();
    rec.ticks[100].state.position.x += 0.01;
    let r = replay(&rec, &mut fresh_step());
    assert!(r.mismatches >= 1, "{r:?}");
    assert!(r.max_control_diff > 0.0);
    // The channels are the documented ones.
    let bytes = std::fs::read(&path).unwrap();
    let topics: std::collections::BTreeSet<String> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap().channel.topic.clone())
        .collect();
    // Four per tick and the supervisor's journal (no model swap in this
    // flight).
    let expected: std::collections::BTreeSet<String> = [
        STATE_TOPIC,
        REFERENCE_TOPIC,
        COMMAND_TOPIC,
        TIMING_TOPIC,
        SUPERVISOR_TOPIC,
    ]
    .into_iter()
    .map(String::from)
    .collect();
    assert_eq!(topics, expected);
}

#[test]
fn a_record_is_never_overwritten() {
    let (path, _) = record(false, Scenario::Hover, "kept.mcap");
    let before = std::fs::read(&path).unwrap();
    let meta = read_recording(&path).unwrap().meta;
    let e = McapRecorder::create(&path, &meta)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("never overwritten"), "{e}");
    assert_eq!(std::fs::read(&path).unwrap(), before);
}

#[test]
fn a_record_cut_short_is_read_up_to_its_last_complete_chunk() {
    let (path, ticks) = record(false, Scenario::Hover, "cut.mcap");
    let bytes = std::fs::read(&path).unwrap();
    assert!(read_recording(&path).unwrap().truncated.is_none());
    for fraction in [0.3, 0.7, 0.95] {
        let cut = path.with_extension(format!("cut{}.mcap", (fraction * 100.0) as u32));
        std::fs::write(&cut, &bytes[..(bytes.len() as f64 * fraction) as usize]).unwrap();
        let rec = read_recording(&cut).unwrap();
        assert!(rec.truncated.is_some(), "{fraction}");
        assert!(
            !rec.ticks.is_empty() && rec.ticks.len() < ticks,
            "{fraction}: {} of {ticks} ticks",
            rec.ticks.len()
        );
        // What was salvaged is the flight's beginning, and replays exactly.
        let r = replay(&rec, &mut fresh_step());
        assert_eq!(
            (r.ticks, r.mismatches),
            (rec.ticks.len(), 0),
            "{fraction}: {r:?}"
        );
        assert!(r.truncated.is_some());
    }
}

#[test]
fn a_flight_with_a_model_swap_replays_every_tick_with_its_bundle() {
    let dir = std::env::temp_dir().join(format!("wp-record-swap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("swap.mcap");
    let _ = std::fs::remove_file(&path);
    let mut o = FlyOptions::new(
        &root().join("params/airframes/quad_x.toml"),
        &root().join("models/quad_x"),
        Scenario::Hover,
    );
    o.duration_s = Some(3600.0);
    o.record = Some(path.clone());
    let other = root().join("models/quad_x_constrained");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let f = rt
        .block_on(async {
            let (stop, shutdown) = tokio::sync::watch::channel(false);
            let (swap, requests) = tokio::sync::mpsc::channel(4);
            let other = other.clone();
            tokio::spawn(async move {
                tokio::time::sleep(std::time::Duration::from_millis(400)).await;
                swap.send(other).await.unwrap();
                // The swap's validation runs at the lowest priority: on a
                // loaded machine it takes seconds.
                tokio::time::sleep(std::time::Duration::from_millis(12_000)).await;
                let _ = stop.send(true);
            });
            wrenchpilot_sitl::fly::fly_with(&o, shutdown, Some(requests)).await
        })
        .unwrap();
    assert_eq!(f.report.daemon.swaps.accepted, 1);
    let rec = read_recording(&path).unwrap();
    assert_eq!(rec.ticks.len(), f.ticks.len(), "every tick recorded");
    assert_eq!(
        rec.models.get(&1).map(String::as_str),
        Some(other.to_str().unwrap())
    );
    let after = rec.ticks.iter().filter(|t| t.model == 1).count();
    assert!(after > 0);
    // Without the swapped-in bundle those ticks are counted, not replayed.
    let r = replay(&rec, &mut fresh_step());
    assert_eq!(r.after_swap, after);
    // With it, every tick replays exactly.
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let r = replay_with(&rec, &mut fresh_step(), |_, bundle| {
        validate_bundle(&af, std::path::Path::new(bundle))
            .map(|(s, _)| s)
            .map_err(|e| e.to_string())
    });
    assert_eq!(
        (r.ticks, r.mismatches, r.after_swap),
        (rec.ticks.len(), 0, 0),
        "{r:?}"
    );
    // The supervisor, re-driven from the journal through the swap, does
    // what the daemon did, input for input, and ends as it ended.
    let sr = supervisor_replay(&rec, &af).expect("a record written live carries the journal");
    assert_eq!((sr.mismatches, &sr.stopped), (0, &None), "{sr:?}");
    assert!(sr.inputs > rec.ticks.len(), "{sr:?}");
    assert_eq!(sr.end, Some(f.report.daemon.end.clone()));
    assert!(
        rec.journal
            .iter()
            .any(|e| matches!(&e.input, InputRecord::Swap { error: None, .. })),
        "the swap is in the journal"
    );
}

#[test]
fn a_record_made_before_the_height_decoupling_replays_as_it_was_flown() {
    // tests/fixtures/records/lissajous-before-height-decoupling.mcap was
    // recorded by commit 5d0d567, before the setting existed:
    // `wrenchpilot-sitl fly --scenario lissajous --duration 0.3 --record
    // FILE` (quad_x, lockstep). It reads as flown without the decoupling,
    // both in the step's settings and in the daemon configuration the
    // supervisor is re-driven with, and replays bit for bit.
    let path = root().join("tests/fixtures/records/lissajous-before-height-decoupling.mcap");
    let rec = read_recording(&path).unwrap();
    assert!(!rec.meta.step.height_decoupling);
    let daemon = rec
        .meta
        .daemon
        .as_ref()
        .expect("the record carries its daemon config");
    assert!(!daemon.height_decoupling);
    assert!(rec.ticks.len() > 50, "{} ticks", rec.ticks.len());
    let r = replay(&rec, &mut fresh_step());
    assert_eq!((r.ticks, r.mismatches), (rec.ticks.len(), 0), "{r:?}");
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let sr = supervisor_replay(&rec, &af).expect("the record carries the journal");
    assert_eq!((sr.mismatches, &sr.stopped), (0, &None), "{sr:?}");
    // Read as flown with the decoupling, the same ticks differ: the rule
    // is what keeps the old record exact.
    let mut on = rec.clone();
    on.meta.step.height_decoupling = true;
    let r = replay(&on, &mut fresh_step());
    assert!(r.mismatches > 0, "{r:?}");
}

#[test]
fn a_lissajous_flown_with_the_periodic_correction_replays_through_the_supervisor() {
    // The correction is learnt when the step is built; the supervisor's
    // replay builds its step as the daemon did (`validate_bundle_for` with
    // the recorded settings) and re-drives every reference exactly.
    let (path, _) = record(false, Scenario::Lissajous, "periodic.mcap");
    let rec = read_recording(&path).unwrap();
    let config = rec
        .meta
        .daemon
        .clone()
        .expect("a live record has its settings");
    assert!(config.periodic_correction && config.wants_periodic_correction());
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let sr = supervisor_replay(&rec, &af).expect("the record carries the journal");
    assert_eq!((sr.mismatches, &sr.stopped), (0, &None), "{sr:?}");
    // A step built without it (what `check` validates) re-drives other
    // references: the replay sees the difference.
    let bare = validate_bundle(&af, &root().join("models/quad_x"))
        .unwrap()
        .0;
    let sr = replay_supervisor(&rec, bare, |_| Err("no swap in this flight".into()))
        .expect("the record carries the journal");
    assert!(sr.mismatches > 0, "{sr:?}");
    let _ = std::fs::remove_file(&path);
}
