//! `bundle.toml` on arbitrary text.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = wrenchpilot::policy::BundleMeta::parse(text, std::path::Path::new("bundle.toml"));
});
