//! Every shipped model bundle (`models/*/bundle.toml`) loads for its
//! airframe with all checks, and flies: from the training's random initial
//! states over the full yaw circle, in the high-fidelity plant, through the
//! daemon's control step with its default settings.

use std::path::Path;

use wrenchpilot::Airframe;
use wrenchpilot::policy::{BUNDLE_FILE, Bundle, BundleMeta};
use wrenchpilot_sitl::eval::evaluate;
use wrenchpilot_sitl::plant::Fidelity;

#[test]
fn shipped_bundles_load_and_hover() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut found = Vec::new();
    for entry in std::fs::read_dir(root.join("models")).unwrap() {
        let dir = entry.unwrap().path();
        if !dir.join(BUNDLE_FILE).is_file() {
            continue;
        }
        let meta = BundleMeta::load(&dir.join(BUNDLE_FILE)).unwrap();
        let af =
            Airframe::load(&root.join(format!("params/airframes/{}.toml", meta.airframe))).unwrap();
        let bundle = Bundle::load(&dir, &af).unwrap_or_else(|e| panic!("{e}"));
        let config = wrenchpilot::daemon::DaemonConfig::default();
        let r = evaluate(&af, bundle, &config, Fidelity::High, 20, 8.0, 5).unwrap();
        println!(
            "{}: success {:.0}%, final error {:.3} m, settling {:.2} s",
            dir.display(),
            100.0 * r.success_rate,
            r.final_error_mean,
            r.settling_time_mean
        );
        // Measured at shipping over 200 episodes: 100 % success and final
        // errors of 4–5 cm. Bounds loose enough for 20 episodes, tight
        // enough that a sign error or a swapped net fails.
        assert!(r.success_rate >= 0.9, "{}: {r:?}", dir.display());
        assert!(r.final_error_mean <= 0.08, "{}: {r:?}", dir.display());
        found.push(dir);
    }
    assert!(!found.is_empty(), "no shipped bundle under models/");
}
