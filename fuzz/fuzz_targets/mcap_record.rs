//! The flight-record reader of `replay` on arbitrary bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = wrenchpilot::daemon::parse_recording(data, std::path::Path::new("fuzz.mcap"));
});
