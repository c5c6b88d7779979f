//! `eval --csv`: each episode's start and end. Checked against an
//! independent re-flight of the same episodes (the same seeds, the plant
//! driven directly, the crash rule applied after every step) with a
//! controller whose flight is simple: every rotor off, so each episode
//! falls and breaks a limit.

use nalgebra::{UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::Airframe;
use wrenchpilot::allocation::Flyability;
use wrenchpilot::daemon::{FallbackReason, FallbackWindow, GuardDecision};
use wrenchpilot_sitl::env::{CrashKind, CrashRule, InitDistribution};
use wrenchpilot_sitl::eval::{
    EPISODE_DT_S, EpisodeController, OUTCOME_COLUMNS, fly_episodes, write_outcomes_csv,
};
use wrenchpilot_sitl::plant::{Fidelity, Plant, PlantConfig, VehicleState};

struct RotorsOff;

impl EpisodeController for RotorsOff {
    fn reset(&mut self, _yaw_ref: f64) {}
    fn thrusts(&mut self, _seen: &VehicleState, _t: f64, u: &mut [f64]) -> Result<(), String> {
        u.iter_mut().for_each(|x| *x = 0.0);
        Ok(())
    }
}

fn quad() -> Airframe {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    Airframe::load(&root.join("params/airframes/quad_x.toml")).unwrap()
}

#[test]
fn each_episode_reports_its_start_and_the_limit_it_broke() {
    let af = quad();
    let (episodes, seed, dt) = (6, 11, 0.01);
    let report = fly_episodes(&af, &mut RotorsOff, Fidelity::Low, episodes, 6.0, seed).unwrap();
    assert_eq!(report.outcomes.len(), episodes);
    assert_eq!(report.crashes, episodes);
    assert_eq!(report.success_rate, 0.0);

    // The same episodes, flown here.
    let hover = Flyability::of(&af).unwrap().hover_thrust;
    let rule = CrashRule::default();
    let mut rng = StdRng::seed_from_u64(seed);
    for (ep, o) in report.outcomes.iter().enumerate() {
        let mut start = InitDistribution::default().sample(&mut rng);
        let (roll, pitch, yaw_error) = start.attitude.euler_angles();
        let heading: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading);
        // R = Rz(yaw) Ry(pitch) Rx(roll): body z is tilted by acos(cos r cos p).
        let tilt = (roll.cos() * pitch.cos()).acos();
        start.position = turn * start.position;
        start.velocity = turn * start.velocity;
        start.attitude = turn * start.attitude;
        assert_eq!(o.episode, ep);
        assert!((o.heading_deg - heading.to_degrees()).abs() < 1e-9, "{o:?}");
        assert!((o.start_distance_m - start.position.norm()).abs() < 1e-9);
        assert!((o.start_speed_m_s - start.velocity.norm()).abs() < 1e-9);
        assert!((o.start_body_rate_rad_s - start.body_rates.norm()).abs() < 1e-9);
        assert!((o.start_heading_error_deg - yaw_error.to_degrees()).abs() < 1e-9);
        assert!(
            (o.start_tilt_deg - tilt.to_degrees()).abs() < 1e-6,
            "{o:?}: tilt {}",
            tilt.to_degrees()
        );

        let config = PlantConfig::new(Fidelity::Low, dt).with_seed(seed + ep as u64);
        let mut plant = Plant::new(&af, config).unwrap();
        plant.reset_with_thrusts(start, &hover).unwrap();
        let off = vec![0.0; af.rotor_count()];
        let mut broke = None;
        for k in 0..600 {
            plant.step(&off).unwrap();
            let s = plant.state();
            if let Some(kind) = rule.violation(&s, &s.position) {
                broke = Some((kind, (k + 1) as f64 * dt));
                break;
            }
        }
        let (kind, at) = broke.expect("a vehicle with its rotors off falls out of bounds");
        assert_eq!(o.crash, Some(kind), "{o:?}");
        assert!((o.crash_time_s - at).abs() < 1e-9, "{o:?}: {at}");
        assert!(!o.success && o.final_error_m.is_infinite());
    }

    let mut csv = Vec::new();
    write_outcomes_csv(&mut csv, &report.outcomes).unwrap();
    let text = String::from_utf8(csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], OUTCOME_COLUMNS);
    assert_eq!(lines.len(), episodes + 1);
    let width = OUTCOME_COLUMNS.split(',').count();
    for (line, o) in lines[1..].iter().zip(&report.outcomes) {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), width, "{line}");
        assert_eq!(fields[7], "false");
        assert_eq!(fields[8], o.crash.unwrap().name());
    }
}

#[test]
fn the_crash_rule_names_the_limit_a_state_breaks() {
    let rule = CrashRule::default();
    let calm = VehicleState {
        position: Vector3::new(1.0, 0.0, 0.0),
        velocity: Vector3::new(0.0, 2.0, 0.0),
        attitude: UnitQuaternion::identity(),
        body_rates: Vector3::new(0.0, 0.0, 3.0),
    };
    let with = |position: [f64; 3], velocity: [f64; 3], body_rates: [f64; 3]| VehicleState {
        position: position.into(),
        velocity: velocity.into(),
        body_rates: body_rates.into(),
        ..calm
    };
    let cases = [
        (calm, None),
        (
            with([0.0, 0.0, -5.1], [0.0; 3], [0.0; 3]),
            Some(CrashKind::Position),
        ),
        (
            with([1.0, 0.0, 0.0], [9.0, 9.0, 9.0], [0.0; 3]),
            Some(CrashKind::Speed),
        ),
        (
            with([1.0, 0.0, 0.0], [0.0; 3], [30.0, 0.0, 20.0]),
            Some(CrashKind::BodyRate),
        ),
        // Not finite comes first, whatever else it breaks.
        (
            with([f64::NAN, 9.0, 0.0], [99.0, 0.0, 0.0], [0.0; 3]),
            Some(CrashKind::NotFinite),
        ),
    ];
    for (s, kind) in cases {
        assert_eq!(rule.violation(&s, &s.position), kind, "{s:?}");
        assert_eq!(rule.crashed(&s, &s.position), kind.is_some(), "{s:?}");
    }
}

/// Rotors off, with a scripted guard: decision `k` of an episode is
/// `script(k)`, under the daemon's failsafe rule with `window_hz`
/// (windows of `EPISODE_DT_S` ticks per second of that rate).
struct ScriptedGuard {
    script: fn(usize) -> GuardDecision,
    k: usize,
    window: FallbackWindow,
}

impl EpisodeController for ScriptedGuard {
    fn reset(&mut self, _yaw_ref: f64) {
        self.k = 0;
    }
    fn thrusts(&mut self, seen: &VehicleState, t: f64, u: &mut [f64]) -> Result<(), String> {
        self.k = (t / EPISODE_DT_S).round() as usize;
        RotorsOff.thrusts(seen, t, u)
    }
    fn guard_decision(&self) -> Option<GuardDecision> {
        Some((self.script)(self.k))
    }
    fn guard_failsafe(&self) -> Option<FallbackWindow> {
        Some(self.window)
    }
}

#[test]
fn an_episode_the_guard_keeps_replacing_ends_as_the_daemons_failsafe() {
    // Windows of 20 ticks (0.2 s at the episodes' 100 Hz), half may fall
    // back: long before a vehicle with its rotors off leaves the bounds.
    let af = quad();
    let window = FallbackWindow::new(0.2 / EPISODE_DT_S, 0.5);
    let episodes = 4;
    let fly = |script: fn(usize) -> GuardDecision| {
        let mut c = ScriptedGuard {
            script,
            k: 0,
            window,
        };
        fly_episodes(&af, &mut c, Fidelity::Low, episodes, 6.0, 11).unwrap()
    };

    // Every tick replaced: every episode is handed back at the end of the
    // first window, before the 20th tick is flown.
    let r = fly(|_| qp_residual());
    assert_eq!((r.failsafes, r.crashes, r.success_rate), (episodes, 0, 0.0));
    assert_eq!(r.guard_fallback_fraction, 1.0);
    for o in &r.outcomes {
        assert!((o.failsafe_time_s - 0.19).abs() < 1e-9, "{o:?}");
        assert!(o.crash.is_none() && !o.success && o.final_error_m.is_infinite());
    }
    assert!(r.final_error_mean.is_nan() && r.final_error_p95.is_infinite());
    let mut csv = Vec::new();
    write_outcomes_csv(&mut csv, &r.outcomes).unwrap();
    let text = String::from_utf8(csv).unwrap();
    assert!(OUTCOME_COLUMNS.ends_with(",failsafe_time_s"));
    for line in text.lines().skip(1) {
        assert!(line.ends_with(",0.19"), "{line}");
    }

    // Half of every window: the rule holds, the episodes fly on (and
    // crash, the rotors being off); so do forced fallbacks.
    for (script, fraction) in [
        (half as fn(usize) -> GuardDecision, 0.5),
        (|_| GuardDecision::Qp(FallbackReason::Forced), 0.0),
    ] {
        let r = fly(script);
        assert_eq!((r.failsafes, r.crashes), (0, episodes));
        assert!((r.guard_fallback_fraction - fraction).abs() < 0.02, "{r:?}");
        assert!(r.outcomes.iter().all(|o| o.failsafe_time_s.is_nan()));
    }

    // Without a guard nothing is counted (the first test's controller).
    let r = fly_episodes(&af, &mut RotorsOff, Fidelity::Low, 2, 6.0, 11).unwrap();
    assert_eq!((r.failsafes, r.guard_fallback_fraction), (0, 0.0));
}

fn qp_residual() -> GuardDecision {
    GuardDecision::Qp(FallbackReason::Residual)
}

fn half(k: usize) -> GuardDecision {
    if k % 2 == 0 {
        qp_residual()
    } else {
        GuardDecision::Net
    }
}
