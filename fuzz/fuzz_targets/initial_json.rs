//! `--initial` JSON of `simulate` on arbitrary text.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = wrenchpilot_sitl::plant::inputs::parse_initial_json(text, 4);
});
