//! ONNX bytes through the net loader (our checks, then tract, whose panics
//! the loader catches and reports), at the controller's shapes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use wrenchpilot::policy::{NetSpec, OnnxNet};

fuzz_target!(|data: &[u8]| {
    // libFuzzer's panic hook aborts even inside the loader's catch_unwind;
    // a panic that escapes the loader still aborts (libfuzzer-sys catches
    // it at the boundary).
    static QUIET: std::sync::Once = std::sync::Once::new();
    QUIET.call_once(|| std::panic::set_hook(Box::new(|_| {})));
    let spec = NetSpec {
        input_name: None,
        output_name: None,
        inputs: 18,
        outputs: 6,
    };
    if let Ok(mut net) = OnnxNet::from_bytes(std::path::Path::new("fuzz.onnx"), data, &spec, 1) {
        let x = [0.1f32; 18];
        let mut y = [0f32; 6];
        let _ = net.run(&x, &mut y);
    }
});
