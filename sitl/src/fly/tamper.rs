//! Broken copies of a shipped bundle, for the reliability benchmark and the
//! tests of bundle validation: the controller rewritten with an edit of its
//! layers (or its bytes patched), the checksum in `bundle.toml` updated so
//! that only the net itself is wrong.

use std::path::{Path, PathBuf};

use wrenchpilot::policy::onnx_export::{ExportSpec, to_bytes};
use wrenchpilot::policy::{
    CONTROLLER_INPUT, CONTROLLER_OUTPUT, DenseLayerWeights, NetSpec, OBSERVATION_WIDTH, OnnxNet,
    sha256_hex,
};

/// The dense layers of the controller in `bundle`.
pub fn controller_layers(bundle: &Path) -> Result<Vec<DenseLayerWeights>, String> {
    let spec = NetSpec::named(CONTROLLER_INPUT, CONTROLLER_OUTPUT, OBSERVATION_WIDTH, 6);
    let net = OnnxNet::load(&bundle.join("controller.onnx"), &spec).map_err(|e| e.to_string())?;
    net.dense_layers()
        .map(<[DenseLayerWeights]>::to_vec)
        .ok_or_else(|| "the controller is not a dense chain".to_string())
}

/// The ONNX bytes of a controller with `layers`.
pub fn controller_bytes(layers: Vec<DenseLayerWeights>) -> Result<Vec<u8>, String> {
    to_bytes(&ExportSpec::new(
        CONTROLLER_INPUT,
        CONTROLLER_OUTPUT,
        layers,
    ))
    .map_err(|e| e.to_string())
}

/// The bytes of `bundle`'s controller with bias 3 of its first layer NaN
/// (the writer refuses non-finite values: a marker is written and its bytes
/// patched, as a corrupted or hand-edited file would be).
pub fn nan_bias_controller(bundle: &Path) -> Result<Vec<u8>, String> {
    let marker = 1234.5f32;
    let mut layers = controller_layers(bundle)?;
    layers[0].bias[3] = marker;
    let mut bytes = controller_bytes(layers)?;
    let m = marker.to_le_bytes();
    let at = bytes
        .windows(4)
        .position(|w| w == m)
        .ok_or("marker not found")?;
    bytes[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    Ok(bytes)
}

/// A copy of `bundle` in `dir` (created) whose controller is `bytes`, with
/// `bundle.toml`'s checksum updated.
pub fn bundle_with_controller(bundle: &Path, dir: &Path, bytes: &[u8]) -> Result<PathBuf, String> {
    let io = |e: std::io::Error| e.to_string();
    std::fs::create_dir_all(dir).map_err(io)?;
    for f in ["allocation.toml", "allocation.onnx"] {
        std::fs::copy(bundle.join(f), dir.join(f)).map_err(io)?;
    }
    let old = std::fs::read(bundle.join("controller.onnx")).map_err(io)?;
    let toml = std::fs::read_to_string(bundle.join("bundle.toml"))
        .map_err(io)?
        .replace(&sha256_hex(&old), &sha256_hex(bytes));
    std::fs::write(dir.join("bundle.toml"), toml).map_err(io)?;
    std::fs::write(dir.join("controller.onnx"), bytes).map_err(io)?;
    Ok(dir.to_path_buf())
}
