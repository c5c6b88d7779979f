//! Signing key files on arbitrary bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = wrenchpilot::link::SigningKey::parse(data, std::path::Path::new("fuzz.key"));
});
