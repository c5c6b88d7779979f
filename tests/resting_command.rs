//! `wrenchpilot check --models` reports what a bundle commands resting
//! level on its set-point (issue #11: the collective against the hover
//! thrust, and the heading the net settles at). Checked on controllers
//! whose answer is known: the shipped quad_x controller with its last
//! layer replaced by a constant command, the box image of a chosen wrench.

use std::path::PathBuf;

use nalgebra::Vector3;
use wrenchpilot::airframe::GRAVITY;
use wrenchpilot::allocation::Flyability;
use wrenchpilot::daemon::{ControlStep, resting_command};
use wrenchpilot::policy::Bundle;
use wrenchpilot::{Airframe, Wrench};
use wrenchpilot_sitl::fly::tamper;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A copy of the shipped quad_x bundle whose controller always commands
/// `wrench` (last layer: no weights, bias `atanh` of the box command).
fn constant_controller(tag: &str, af: &Airframe, wrench: &Wrench) -> ControlStep {
    let shipped = root().join("models/quad_x");
    let meta = Bundle::load(&shipped, af).unwrap().meta;
    let c = meta.wrench_box.to_command(wrench);
    let mut layers = tamper::controller_layers(&shipped).unwrap();
    let last = layers.last_mut().unwrap();
    last.weight.iter_mut().for_each(|w| *w = 0.0);
    for (b, c) in last.bias.iter_mut().zip(c) {
        assert!(c.abs() < 0.99, "command {c} too close to the box edge");
        *b = c.atanh() as f32;
    }
    let dir = std::env::temp_dir().join(format!("wp-resting-{tag}-{}", std::process::id()));
    let bytes = tamper::controller_bytes(layers).unwrap();
    let dir = tamper::bundle_with_controller(&shipped, &dir, &bytes).unwrap();
    ControlStep::new(af, Bundle::load(&dir, af).unwrap()).unwrap()
}

#[test]
fn a_constant_command_is_reported_as_its_share_of_hover() {
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let hover: f64 = Flyability::of(&af).unwrap().hover_thrust.iter().sum();
    let weight = af.mass * GRAVITY;
    // Within 1e-3 of hover: the shipped unconstrained net is an exact
    // least-squares fit inside the box (residual bound 1e-3 N).
    for (tag, share, tz) in [("hover", 1.0, 0.0), ("over", 1.1, 0.0), ("yaw", 0.9, 2e-3)] {
        let w = Wrench::from_parts(
            Vector3::new(0.0, 0.0, share * weight),
            Vector3::new(0.0, 0.0, tz),
        );
        let mut step = constant_controller(tag, &af, &w);
        let r = resting_command(&af, &mut step).unwrap();
        assert!(
            (r.hover_n - hover).abs() < 1e-9,
            "{tag}: hover {}",
            r.hover_n
        );
        assert!(
            (r.collective_ratio - share * weight / hover).abs() < 1e-3,
            "{tag}: collective {} of hover, asked {}",
            r.collective_ratio,
            share * weight / hover
        );
        assert!(
            (r.force_n[2] - share * weight).abs() < 1e-3,
            "{tag}: {:?}",
            r.force_n
        );
        assert!(
            (r.torque_nm[2] - tz).abs() < 1e-4,
            "{tag}: {:?}",
            r.torque_nm
        );
    }
}

#[test]
fn the_shipped_bundles_settle_near_the_heading_they_are_told_to_hold() {
    // Trained with the narrow heading kernels of params/reward.toml; the
    // bundles before them settled 20–50° off. The offset is what `fly`
    // measures as `heading_offset_deg` on a flown hover (README, shipped
    // bundles; within 2.5° of it).
    let mut misses = Vec::new();
    for (bundle, frame) in [
        ("quad_x", "quad_x"),
        ("quad_x_constrained", "quad_x"),
        ("hex_x", "hex_x"),
        ("hex_random", "hex_random"),
    ] {
        let af = Airframe::load(&root().join(format!("params/airframes/{frame}.toml"))).unwrap();
        let dir = root().join("models").join(bundle);
        let (mut step, check) = wrenchpilot::daemon::validate_bundle(&af, &dir).unwrap();
        let again = resting_command(&af, &mut step).unwrap();
        assert_eq!(check.resting.collective_n, again.collective_n, "{bundle}");
        // The check reports the vertical law the height decoupling flies:
        // the step's own, a climb for a deficit and a damped climb, with
        // the weight inside the force range.
        let law = check
            .vertical_law
            .unwrap_or_else(|| panic!("{bundle}: no vertical law"));
        assert_eq!(Some(&law), step.vertical_law(), "{bundle}");
        let weight = af.mass * wrenchpilot::airframe::GRAVITY;
        assert!(law.k_p > 0.0 && law.k_d > 0.0, "{bundle}: {law:?}");
        assert!(
            law.force_min < weight && weight < law.force_max,
            "{bundle}: {law:?}"
        );
        // Every shipped bundle's closed loop gives a tracking preview: it
        // asks about the trajectory's acceleration at low frequency and
        // more where the loop falls behind (README, `fly`).
        assert!(check.tracking_preview, "{bundle}: no tracking preview");
        assert!(step.tracking_preview().is_identified(), "{bundle}");
        let [slow, _, fast] = check.tracking_preview_gain;
        assert!((0.8..1.5).contains(&slow), "{bundle}: {slow} at 0.25 Hz");
        assert!(fast >= slow && fast < 5.0, "{bundle}: {fast} at 1 Hz");
        let offset = check.resting.heading_offset_deg;
        if offset.abs() > 8.0 {
            misses.push(format!("{bundle}: heading offset {offset:.1}°"));
        }
    }
    assert!(misses.is_empty(), "{}", misses.join("\n"));
}
