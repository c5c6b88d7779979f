//! The airframe loader on arbitrary text, then what `check` derives from an
//! airframe it accepts (effectiveness matrix, hover and authority checks).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(af) = wrenchpilot::Airframe::from_toml_str(text, std::path::Path::new("fuzz.toml")) {
        let _ = af.effectiveness();
    }
});
