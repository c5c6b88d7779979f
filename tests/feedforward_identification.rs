//! The control step's additions to the net against analytic values, on a
//! controller net built by hand as a known linear law (PD in height, a tilt
//! law whose quasi-static tilt gives a known horizontal gain, PD attitude
//! loop): the feed-forward's identification must find exactly those gains
//! and lags, the tracking preview must invert the closed loop the law
//! makes with the rigid body and the motors, and the integral action must
//! remove a known steady offset.

use std::path::{Path, PathBuf};

use std::f64::consts::TAU;

use nalgebra::{Complex, SVector, Vector2, Vector3, Vector6};
use wrenchpilot::Airframe;
use wrenchpilot::airframe::GRAVITY;
use wrenchpilot::daemon::{ControlStep, PREVIEW_BANDWIDTH_HZ};
use wrenchpilot::policy::{
    BUNDLE_FILE, Bundle, BundleMeta, CONTROLLER_INPUT, CONTROLLER_OUTPUT, OBSERVATION_WIDTH,
    sha256_file,
};
use wrenchpilot::wrench::{Axis, Wrench};
use wrenchpilot_sitl::onnx::{DenseLayerWeights, ExportSpec, write};

const KZ: f64 = 10.0;
/// Height damping, 1/s (ζ ≈ 0.95 with KZ).
const DZ: f64 = 6.0;
const KPX: f64 = 3.0;
const KPY: f64 = 5.0;
/// Horizontal velocity damping of the tilt law, 1/s.
const KDX: f64 = 3.0;
const KDY: f64 = 4.0;
const KTHETA: f64 = 400.0;
const KOMEGA: f64 = 40.0;
/// Forward error into collective, 1/s²: the law asks `m·C·e_x` more
/// thrust when the vehicle is `e_x` ahead of its set-point (the kind of
/// cross-coupling trained nets have).
const C_FZ_X: f64 = 2.0;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The law as a body wrench, linear in the observation: W o + b.
fn law(
    af: &Airframe,
    fz_bias: f64,
    coupling: f64,
) -> (Vec<SVector<f64, OBSERVATION_WIDTH>>, Vector6<f64>) {
    let j = af.inertia;
    let jyy = (j * Vector3::y()).dot(&Vector3::y());
    let jxx = (j * Vector3::x()).dot(&Vector3::x());
    // Rows of W per wrench axis, observation layout pe 0-2, v 3-5,
    // r11 r21 r31 6-8, r12 r22 r32 9-11, w 12-14.
    let mut w = vec![SVector::<f64, OBSERVATION_WIDTH>::zeros(); 6];
    let mut b = Vector6::zeros();
    // Height: Fz = m (g − k_z e_z − d_z v_z).
    w[Axis::Fz.index()][2] = -af.mass * KZ;
    w[Axis::Fz.index()][5] = -af.mass * DZ;
    w[Axis::Fz.index()][0] = af.mass * coupling;
    b[Axis::Fz.index()] = af.mass * GRAVITY + fz_bias;
    // Pitch (tilt about +y pushes towards +x; r31 = −sin θ):
    // τ_y = −J k_θ (sin θ + (k_px e_x + k_dx v_x) / g) − J k_ω ω_y.
    w[Axis::Ty.index()][8] = jyy * KTHETA;
    w[Axis::Ty.index()][0] = -jyy * KTHETA * KPX / GRAVITY;
    w[Axis::Ty.index()][3] = -jyy * KTHETA * KDX / GRAVITY;
    w[Axis::Ty.index()][13] = -jyy * KOMEGA;
    // Roll (tilt about −x pushes towards +y; r32 = sin φ about +x):
    // τ_x = −J k_θ r32 + J k_θ (k_py e_y + k_dy v_y) / g − J k_ω ω_x.
    w[Axis::Tx.index()][11] = -jxx * KTHETA;
    w[Axis::Tx.index()][1] = jxx * KTHETA * KPY / GRAVITY;
    w[Axis::Tx.index()][4] = jxx * KTHETA * KDY / GRAVITY;
    w[Axis::Tx.index()][12] = -jxx * KOMEGA;
    (w, b)
}

fn synthetic_bundle(dir: &Path, af: &Airframe, fz_bias: f64, coupling: f64) {
    std::fs::create_dir_all(dir).unwrap();
    let src = root().join("models/quad_x");
    for f in ["bundle.toml", "allocation.toml", "allocation.onnx"] {
        std::fs::copy(src.join(f), dir.join(f)).unwrap();
    }
    let mut meta = BundleMeta::load(&dir.join(BUNDLE_FILE)).unwrap();
    let bx = meta.wrench_box.clone();
    let (rows, b) = law(af, fz_bias, coupling);
    // The box command is affine in the wrench, so in the observation too.
    let to_c = |wv: Vector6<f64>| bx.to_command(&Wrench(wv));
    let c0 = to_c(b);
    let mut weight = vec![0f32; 6 * OBSERVATION_WIDTH];
    for i in 0..OBSERVATION_WIDTH {
        let col = Vector6::from_fn(|k, _| rows[k][i]);
        let ci = to_c(b + col);
        for k in 0..6 {
            weight[k * OBSERVATION_WIDTH + i] = (ci[k] - c0[k]) as f32;
        }
    }
    let layer = DenseLayerWeights {
        inputs: OBSERVATION_WIDTH,
        outputs: 6,
        weight,
        bias: c0.iter().map(|&x| x as f32).collect(),
        activation: wrenchpilot::policy::DenseActivation::Identity,
    };
    let path = dir.join("controller.onnx");
    write(
        &ExportSpec::new(CONTROLLER_INPUT, CONTROLLER_OUTPUT, vec![layer]),
        &path,
    )
    .unwrap();
    meta.controller_sha256 = sha256_file(&path).unwrap();
    meta.save(&dir.join(BUNDLE_FILE)).unwrap();
}

#[test]
fn identified_gains_and_lags_match_the_known_law() {
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let dir = std::env::temp_dir().join(format!("wp-ff-{}", std::process::id()));
    synthetic_bundle(&dir, &af, 0.0, 0.0);
    let step = ControlStep::new(&af, Bundle::load(&dir, &af).unwrap()).unwrap();
    let k = step.position_gain();
    // f32 weights and the quasi-static tan ≈ sin of a 1° tilt: 0.5 %.
    for (got, want, axis) in [(k.x, KPX, "x"), (k.y, KPY, "y"), (k.z, KZ, "z")] {
        assert!(
            (got - want).abs() < 5e-3 * want,
            "k_p {axis}: {got} vs {want}"
        );
    }
    let tau = af.rotors.iter().map(|r| r.time_constant).sum::<f64>() / af.rotor_count() as f64;
    let lead = step.feedforward_lead();
    let want = KOMEGA / KTHETA + tau;
    for (got, axis) in [(lead.x, "x"), (lead.y, "y")] {
        assert!(
            (got - want).abs() < 5e-3 * want,
            "lead {axis}: {got} vs {want}"
        );
    }
    assert!((lead.z - tau).abs() < 1e-12);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_tracking_preview_inverts_the_known_closed_loop() {
    // Small tilts: the law asks the acceleration a_cmd = −k_p e − k_d v
    // (+ the feed-forward's c, which the shift adds to it exactly), its
    // attitude loop θ̈ = −k_θ (θ − a_cmd / g) − k_ω θ̇ acts through motors
    // lagging by τ, and a = g θ. From c to a: L(s) = k_θ / ((1 + τ s) s² +
    // k_ω s + k_θ); the error vanishes when the delivered acceleration is the
    // reference's, so the filter must be 1 / L per axis, with no coupling
    // (under its window: I + w(f) (1/L − I)).
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let dir = std::env::temp_dir().join(format!("wp-preview-{}", std::process::id()));
    synthetic_bundle(&dir, &af, 0.0, 0.0);
    let mut step = ControlStep::new(&af, Bundle::load(&dir, &af).unwrap()).unwrap();
    assert!(!step.tracking_preview().is_identified());
    assert!(step.identify_tracking_preview(&af));
    let preview = step.tracking_preview();
    assert!(preview.is_identified());
    let tau = af.rotors.iter().map(|r| r.time_constant).sum::<f64>() / af.rotor_count() as f64;
    for hz in [0.1f64, 0.3, 0.6, 1.0] {
        let s = Complex::new(0.0, TAU * hz);
        let one = Complex::new(1.0, 0.0);
        let inverse = ((one + s * tau) * s * s + s * KOMEGA + KTHETA) / KTHETA;
        let window = (-0.5 * (hz / PREVIEW_BANDWIDTH_HZ).powi(2)).exp();
        let want = one + (inverse - one) * window;
        let g = preview.frequency_response(TAU * hz);
        println!(
            "{hz} Hz: filter {:.4} {:.4} / {:.4} {:.4}, analytic {want:.4}",
            g[(0, 0)],
            g[(1, 1)],
            g[(0, 1)],
            g[(1, 0)]
        );
        // The allocation net is learned (its thrusts are off the QP's by
        // up to a few per cent) and the body is integrated at 250 Hz: 3 %.
        for k in 0..2 {
            assert!(
                (g[(k, k)] - want).norm() < 0.03 * want.norm(),
                "{hz} Hz axis {k}: {} vs {want}",
                g[(k, k)]
            );
        }
        for (i, j) in [(0, 1), (1, 0)] {
            assert!(g[(i, j)].norm() < 0.03, "{hz} Hz ({i}, {j}): {}", g[(i, j)]);
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The law's quasi-static answer to a forward error `e` (level error
/// otherwise 0, at rest): the pitch at which its torque vanishes,
/// `sin θ = −k_px e / g`, and the acceleration the thrust
/// `m (g + C e)` gives there (forward, up), m/s².
fn law_answer(e: f64) -> (f64, f64) {
    let s = -KPX * e / GRAVITY;
    let f = GRAVITY + C_FZ_X * e;
    (f * s, f * (1.0 - s * s).sqrt() - GRAVITY)
}

#[test]
fn quasi_static_map_matches_the_known_law_and_inverts_it() {
    // A law whose collective rises with the forward error: the map must
    // give its analytic quasi-static answer, the vertical cancel must be
    // a_z / k_z, and the feed-forward's error for an acceleration must be
    // the one whose answer is that acceleration.
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let dir = std::env::temp_dir().join(format!("wp-ffmap-{}", std::process::id()));
    synthetic_bundle(&dir, &af, 0.0, C_FZ_X);
    let step = ControlStep::new(&af, Bundle::load(&dir, &af).unwrap()).unwrap();
    let ff = step.feedforward();
    assert!(ff.has_map());
    assert!(ff.heading_offset().abs() < 1e-9, "{}", ff.heading_offset());
    // Grid nodes (0.1 m apart) and points between them; bilinear
    // interpolation of a smooth answer: 2 mm/s² between nodes.
    for e in [-0.8, -0.45, -0.2, -0.05, 0.0, 0.1, 0.33, 0.7] {
        let (_, az) = law_answer(e);
        let got = ff.vertical_cancel(Vector2::new(e, 0.0)).unwrap();
        assert!(
            (got * KZ - az).abs() < 5e-3,
            "e {e}: cancel {got} m, want a_z/k_z = {}",
            az / KZ
        );
    }
    for ax in [-2.0, -1.0, -0.3, 0.4, 1.5, 2.0] {
        let e = ff.error_for(&Vector3::new(ax, 0.0, 0.0));
        let (got, _) = law_answer(e.x);
        assert!(
            (got - ax).abs() < 5e-3 && e.y.abs() < 1e-6 && e.z.abs() < 1e-12,
            "a_x {ax}: error {e:?} gives a_x {got}"
        );
    }
    // A law that asks too much at rest (5 % of the weight, plus the
    // coupling): with nothing to feed forward and no horizontal error the
    // feed-forward moves nothing (it works on differences from the answer
    // at no error; it is not an integral action).
    let biased = dir.join("biased");
    synthetic_bundle(&biased, &af, 0.05 * af.mass * GRAVITY, C_FZ_X);
    let step_b = ControlStep::new(&af, Bundle::load(&biased, &af).unwrap()).unwrap();
    let fb = step_b.feedforward();
    assert!(fb.error_for(&Vector3::zeros()).norm() < 1e-9);
    assert!(fb.vertical_cancel(Vector2::zeros()).unwrap().abs() < 1e-9);
    // Outside the map (2 m), per axis.
    let e = ff.error_for(&Vector3::new(2.0 * KPX * 1.5, 0.0, 0.0));
    assert!((e.x + 3.0).abs() < 1e-2, "{e:?}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Flies the step from rest on the set-point for `seconds` in the
/// low-fidelity plant; the final position error, m.
fn settle(step: ControlStep, af: &Airframe, seconds: f64) -> Vector3<f64> {
    use wrenchpilot_sitl::eval::{EpisodeController, StepController};
    use wrenchpilot_sitl::plant::{Fidelity, Plant, PlantConfig, VehicleState};
    let dt = 0.01;
    let mut plant = Plant::new(af, PlantConfig::new(Fidelity::Low, dt)).unwrap();
    let hover = wrenchpilot::allocation::Flyability::of(af)
        .unwrap()
        .hover_thrust;
    plant
        .reset_with_thrusts(VehicleState::at_rest(Vector3::zeros()), &hover)
        .unwrap();
    let failsafe =
        wrenchpilot_sitl::eval::guard_failsafe_of(&wrenchpilot::daemon::DaemonConfig::default());
    let mut c = StepController::new(step, failsafe);
    c.reset(0.0);
    let mut u = vec![0.0; af.rotor_count()];
    for k in 0..(seconds / dt) as usize {
        c.thrusts(&plant.measured_state(), k as f64 * dt, &mut u)
            .unwrap();
        plant.step(&u).unwrap();
    }
    plant.state().position
}

#[test]
fn integral_action_removes_a_known_offset() {
    // A law that asks 5 % of the weight too much settles where the height
    // PD cancels it: e_z = ΔF / (m k_z) = 0.05 g / k_z (4.9 cm). The
    // integral action (the daemon's defaults) must bring it to the
    // set-point.
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let dir = std::env::temp_dir().join(format!("wp-integral-{}", std::process::id()));
    let bias = 0.05 * af.mass * GRAVITY;
    synthetic_bundle(&dir, &af, bias, 0.0);
    let expected = bias / (af.mass * KZ);
    let step = ControlStep::new(&af, Bundle::load(&dir, &af).unwrap()).unwrap();
    let off = settle(step, &af, 20.0);
    assert!(
        (off.z - expected).abs() < 0.02 * expected && off.xy().norm() < 1e-4,
        "without integral action: {off:?}, expected z {expected}"
    );
    let mut step = ControlStep::new(&af, Bundle::load(&dir, &af).unwrap()).unwrap();
    step.set_integral(wrenchpilot::daemon::DaemonConfig::default().integral());
    let on = settle(step, &af, 20.0);
    // 20 s at gain 0.5/s is ten time constants: e^-10 of 4.9 cm.
    assert!(on.norm() < 1e-3, "with integral action: {on:?}");
    // Held (as the supervisor holds it at a trajectory's start), it
    // integrates nothing: the offset is the one without it.
    let mut step = ControlStep::new(&af, Bundle::load(&dir, &af).unwrap()).unwrap();
    step.set_integral(wrenchpilot::daemon::DaemonConfig::default().integral());
    step.hold_integral(true);
    let held = settle(step, &af, 20.0);
    assert!(
        (held - off).norm() < 1e-9,
        "held: {held:?}, without: {off:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
