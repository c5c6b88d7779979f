//! The thrust CSV of `simulate` on arbitrary text (4 and 6 rotors).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    for n in [4, 6] {
        let _ = wrenchpilot_sitl::plant::inputs::parse_thrusts_csv(
            text,
            std::path::Path::new("fuzz.csv"),
            n,
            "fuzz",
        );
    }
});
