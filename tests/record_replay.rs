//! A flight written to MCAP, read back, and replayed through a fresh step
//! to identical setpoints; a tampered record is caught.

use std::path::PathBuf;

use wrenchpilot::Airframe;
use wrenchpilot::daemon::{
    COMMAND_TOPIC, RecordMeta, read_recording, replay, validate_bundle, write_recording,
};
use wrenchpilot_sitl::fly::{FlyOptions, Scenario, fly};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn record(force_qp: bool, scenario: Scenario, name: &str) -> (PathBuf, usize) {
    let mut o = FlyOptions::new(
        &root().join("params/airframes/quad_x.toml"),
        &root().join("models/quad_x"),
        scenario,
    );
    o.duration_s = Some(4.0);
    o.daemon.force_qp = force_qp;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let f = rt.block_on(fly(&o)).unwrap();
    let dir = std::env::temp_dir().join(format!("wp-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    let meta = RecordMeta {
        airframe: "quad_x".into(),
        bundle: "models/quad_x".into(),
        feedforward: o.daemon.feedforward,
        integral: o.daemon.integral(),
        force_qp,
    };
    let n = write_recording(&path, &meta, &f.ticks).unwrap();
    assert_eq!(n as usize, f.ticks.len());
    (path, f.ticks.len())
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
        assert_eq!(rec.meta.force_qp, force_qp);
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
    assert!(
        topics.contains(COMMAND_TOPIC) && topics.len() == 4,
        "{topics:?}"
    );
}
