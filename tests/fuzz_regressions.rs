//! Every input the fuzzers (`fuzz/`, `scripts/fuzz.sh`) found to crash, hang
//! or over-allocate, kept as a regression test: each file under
//! `tests/fixtures/fuzz/<target>/` is fed to what that target fuzzes, which
//! must return (an error is fine) without panicking and without asking for
//! more than 64 MiB at once.

use std::path::{Path, PathBuf};

#[global_allocator]
static GLOBAL: wrenchpilot_testutil::CountingAllocator = wrenchpilot_testutil::CountingAllocator;

/// Largest single allocation an input of a few kB may cause, bytes.
const ALLOCATION_LIMIT: usize = 64 << 20;

fn run_target(target: &str, data: &[u8]) {
    let text = std::str::from_utf8(data);
    let origin = Path::new("fuzz-input");
    match target {
        "mcap_record" => {
            let _ = wrenchpilot::daemon::parse_recording(data, origin);
        }
        "airframe_toml" => {
            if let Ok(t) = text {
                let _ = wrenchpilot::Airframe::from_toml_str(t, origin);
            }
        }
        "bundle_toml" => {
            if let Ok(t) = text {
                let _ = wrenchpilot::policy::BundleMeta::parse(t, origin);
            }
        }
        "signing_key" => {
            let _ = wrenchpilot::link::SigningKey::parse(data, origin);
        }
        "thrusts_csv" => {
            if let Ok(t) = text {
                let _ = wrenchpilot_sitl::plant::inputs::parse_thrusts_csv(t, origin, 4, "fuzz");
            }
        }
        "initial_json" => {
            if let Ok(t) = text {
                let _ = wrenchpilot_sitl::plant::inputs::parse_initial_json(t, 4);
            }
        }
        "mavlink_receive" => {
            wrenchpilot::link::decode_datagram(data, None, |_| {});
        }
        other => panic!("tests/fixtures/fuzz/{other}: no such fuzz target"),
    }
}

#[test]
fn inputs_the_fuzzers_found_are_handled() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz");
    let mut seen = 0;
    for dir in std::fs::read_dir(&root).unwrap() {
        let dir = dir.unwrap().path();
        let target = dir.file_name().unwrap().to_string_lossy().into_owned();
        for file in std::fs::read_dir(&dir).unwrap() {
            let file = file.unwrap().path();
            let data = std::fs::read(&file).unwrap();
            wrenchpilot_testutil::reset_largest_allocation();
            run_target(&target, &data);
            let largest = wrenchpilot_testutil::largest_allocation();
            assert!(
                largest <= ALLOCATION_LIMIT,
                "{}: asked for {largest} bytes at once",
                file.display()
            );
            seen += 1;
        }
    }
    assert!(
        seen >= 1,
        "no fuzz regression inputs under {}",
        root.display()
    );
}
