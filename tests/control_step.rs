//! The control step on the shipped bundles and the guard against the QP
//! expert: decisions, bounds, faults, and zero allocations per tick.

mod common;

use std::path::Path;
use std::time::Duration;

use nalgebra::{UnitQuaternion, Vector3};
use wrenchpilot::Wrench;
use wrenchpilot::allocation::{AllocationProblem, Allocator, Flyability, QpExpert, WrenchBox};
use wrenchpilot::daemon::{
    ControlStep, FallbackReason, Guard, GuardDecision, Reference, StepFault,
};
use wrenchpilot::link::VehicleEstimate;
use wrenchpilot::policy::Bundle;
use wrenchpilot_testutil::{CountingAllocator, allocations};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn step_for(name: &str) -> ControlStep {
    let af = common::shipped(name);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(name);
    let bundle = Bundle::load(&dir, &af).unwrap_or_else(|e| panic!("{e}"));
    ControlStep::new(&af, bundle).unwrap()
}

fn at(position: Vector3<f64>) -> VehicleEstimate {
    VehicleEstimate {
        time_usec: 0,
        position,
        velocity: Vector3::zeros(),
        attitude: UnitQuaternion::identity(),
        body_rates: Vector3::zeros(),
    }
}

#[test]
fn hovering_at_the_set_point_asks_for_about_the_weight() {
    for name in ["quad_x", "hex_x"] {
        let af = common::shipped(name);
        let mut step = step_for(name);
        let c = step
            .step(
                &at(Vector3::zeros()),
                &Reference::hold(Vector3::zeros()),
                Duration::ZERO,
            )
            .unwrap();
        assert_eq!(c.decision, GuardDecision::Net, "{name}");
        assert_eq!(c.motors, af.rotor_count());
        for (i, u) in c.active_controls().iter().enumerate() {
            assert!((0.0..=1.0).contains(u), "{name} motor {i}: {u}");
        }
        assert!(c.controls[c.motors..].iter().all(|u| u.is_nan()));
        // Trained policies hover near the set-point: at it, the total thrust
        // is the weight to within 30 % (quad_x asks 24 % more: it settles
        // a few cm off, see the README).
        let total: f64 = c.thrusts[..c.motors].iter().sum();
        let w = af.weight();
        assert!(
            (total - w).abs() < 0.3 * w,
            "{name}: {total} N vs weight {w} N"
        );
    }
}

#[test]
fn a_vehicle_below_its_set_point_pushes_up_harder() {
    let mut step = step_for("quad_x");
    let r = Reference::hold(Vector3::zeros());
    let low = step
        .step(&at(Vector3::new(0.0, 0.0, -1.0)), &r, Duration::ZERO)
        .unwrap();
    let high = step
        .step(&at(Vector3::new(0.0, 0.0, 1.0)), &r, Duration::ZERO)
        .unwrap();
    let sum = |c: &wrenchpilot::daemon::MotorCommand| c.thrusts.iter().sum::<f64>();
    assert!(
        sum(&low) > sum(&high) + 0.5,
        "{} vs {}",
        sum(&low),
        sum(&high)
    );
}

#[test]
fn non_finite_inputs_are_faults_not_commands() {
    let mut step = step_for("quad_x");
    let r = Reference::hold(Vector3::zeros());
    let mut s = at(Vector3::zeros());
    s.velocity.y = f64::NAN;
    assert_eq!(
        step.step(&s, &r, Duration::ZERO).unwrap_err(),
        StepFault::NonFiniteState("velocity")
    );
    let mut s = at(Vector3::zeros());
    s.body_rates.z = f64::INFINITY;
    assert_eq!(
        step.step(&s, &r, Duration::ZERO).unwrap_err(),
        StepFault::NonFiniteState("body_rates")
    );
    let bad = Reference::hold(Vector3::new(f64::NAN, 0.0, 0.0));
    assert_eq!(
        step.step(&at(Vector3::zeros()), &bad, Duration::ZERO)
            .unwrap_err(),
        StepFault::NonFiniteReference("position")
    );
}

#[test]
fn forced_fallback_matches_the_qp_expert() {
    let af = common::shipped("quad_x");
    let mut step = step_for("quad_x");
    step.guard_mut().force_fallback(true);
    let mut qp = QpExpert::bounded(AllocationProblem::from_airframe(&af)).unwrap();
    let r = Reference::hold(Vector3::zeros());
    for k in 0..20 {
        let p = Vector3::new(0.1 * k as f64 - 1.0, 0.3, -0.2 * (k % 3) as f64);
        let c = step.step(&at(p), &r, Duration::ZERO).unwrap();
        assert_eq!(c.decision, GuardDecision::Qp(FallbackReason::Forced));
        let reference = qp.allocate(&c.wrench).unwrap();
        for i in 0..c.motors {
            assert!(
                (c.thrusts[i] - reference.thrusts[i]).abs() < 1e-6,
                "motor {i}: {} vs QP {}",
                c.thrusts[i],
                reference.thrusts[i]
            );
        }
    }
    assert_eq!(step.guard_counts().qp, 20);
}

#[test]
fn the_guard_replaces_bad_net_outputs_and_passes_good_ones() {
    let af = common::shipped("quad_x");
    let p = AllocationProblem::from_airframe(&af);
    let bound = 0.05;
    let mut guard = Guard::new(p.clone(), bound).unwrap();
    let mut qp = QpExpert::bounded(p.clone()).unwrap();
    let hover = Flyability::of(&af).unwrap().hover_thrust;
    let w = p.achieved(&hover);
    let n = p.rotor_count();

    // Exact thrusts pass untouched.
    let mut u = hover.clone();
    assert_eq!(guard.check(&w, &mut u, true), GuardDecision::Net);
    assert_eq!(u, hover);

    let expect_qp = |u: &[f64], qp: &mut QpExpert| {
        let r = qp.allocate(&w).unwrap();
        for i in 0..n {
            assert!(
                (u[i] - r.thrusts[i]).abs() < 1e-6,
                "{u:?} vs {:?}",
                r.thrusts
            );
        }
    };
    let mut u = hover.clone();
    u[2] = f64::NAN;
    assert_eq!(
        guard.check(&w, &mut u, true),
        GuardDecision::Qp(FallbackReason::NonFinite)
    );
    expect_qp(&u, &mut qp);

    let mut u = hover.clone();
    u[1] = p.thrust_max()[1] + 0.2 * p.thrust_range(1);
    assert_eq!(
        guard.check(&w, &mut u, true),
        GuardDecision::Qp(FallbackReason::OutOfBounds)
    );
    expect_qp(&u, &mut qp);

    // Within the bound tolerance: clipped, then judged on the residual.
    let mut u = hover.clone();
    u[0] += 0.5;
    assert_eq!(
        guard.check(&w, &mut u, true),
        GuardDecision::Qp(FallbackReason::Residual)
    );
    expect_qp(&u, &mut qp);

    let mut u = hover.clone();
    assert_eq!(
        guard.check(&w, &mut u, false),
        GuardDecision::Qp(FallbackReason::NonFinite)
    );
    let c = guard.counts();
    assert_eq!((c.net, c.qp, c.pinv, c.fallbacks()), (1, 4, 0, 4));

    assert!(Guard::new(p, f64::NAN).is_err());
}

#[test]
fn an_infeasible_request_still_yields_bounded_thrusts() {
    let af = common::shipped("quad_x");
    let p = AllocationProblem::from_airframe(&af);
    let b = WrenchBox::of(&p).unwrap();
    let mut guard = Guard::new(p.clone(), 1e-3).unwrap();
    let w: Wrench = b.to_wrench(&[1.0, -1.0, 1.0, 1.0, 1.0, -1.0]);
    let w = Wrench(w.0 * 3.0);
    let mut u = vec![f64::NAN; p.rotor_count()];
    let d = guard.check(&w, &mut u, true);
    assert!(d.is_fallback());
    for i in 0..u.len() {
        assert!(u[i].is_finite() && u[i] >= p.thrust_min()[i] && u[i] <= p.thrust_max()[i]);
    }
}

#[test]
fn a_tick_on_the_net_allocates_nothing() {
    let mut step = step_for("quad_x");
    let r = Reference::hold(Vector3::new(0.2, -0.1, 0.3));
    let states: Vec<VehicleEstimate> = (0..200)
        .map(|k| at(Vector3::new(0.01 * k as f64, -0.005 * k as f64, 0.1)))
        .collect();
    step.step(&states[0], &r, Duration::ZERO).unwrap();
    let before = step.guard_counts();
    let start = allocations();
    for s in &states {
        std::hint::black_box(step.step(s, &r, Duration::ZERO).unwrap());
    }
    let n = allocations() - start;
    let after = step.guard_counts();
    assert_eq!(after.fallbacks(), before.fallbacks(), "the guard fell back");
    assert_eq!(n, 0, "{n} allocations in 200 ticks");
}

#[test]
fn a_far_set_point_is_seen_at_the_trained_distance_in_its_direction() {
    use wrenchpilot::daemon::MAX_OBSERVED_ERROR_M;
    let mut step = step_for("quad_x");
    let s = at(Vector3::zeros());
    let dir = Vector3::new(1.0, -2.0, 0.5).normalize();
    let near = step
        .step(
            &s,
            &Reference::hold(dir * MAX_OBSERVED_ERROR_M),
            Duration::ZERO,
        )
        .unwrap();
    for far in [10.0, 1e6, 1e300] {
        let c = step
            .step(&s, &Reference::hold(dir * far), Duration::ZERO)
            .unwrap();
        assert_eq!(c.observation, near.observation, "{far} m");
        assert_eq!(c.active_controls(), near.active_controls(), "{far} m");
    }
    // Huge rates are shown at the bound.
    let mut spin = s;
    spin.body_rates = Vector3::new(3e38, 0.0, 0.0);
    let c = step
        .step(&spin, &Reference::hold(Vector3::zeros()), Duration::ZERO)
        .unwrap();
    assert!(
        c.observation
            .iter()
            .all(|x| x.is_finite() && x.abs() <= 35.0)
    );
}

#[test]
fn a_heading_error_beyond_the_trained_one_is_seen_at_its_edge() {
    use wrenchpilot::daemon::MAX_OBSERVED_HEADING_ERROR;
    let mut step = step_for("quad_x");
    let s = at(Vector3::zeros());
    let edge = MAX_OBSERVED_HEADING_ERROR;
    let seen = |step: &mut ControlStep, yaw: f64| {
        step.step(
            &s,
            &Reference::hold(Vector3::zeros()).with_yaw(yaw),
            Duration::ZERO,
        )
        .unwrap()
        .observation
    };
    let (plus, minus) = (seen(&mut step, edge), seen(&mut step, -edge));
    assert_ne!(plus, minus);
    for deg in [61.0, 90.0, 179.0, 181.0, 300.0] {
        let yaw = f64::to_radians(deg);
        let want = if yaw.sin() > 0.0 { plus } else { minus };
        assert_eq!(seen(&mut step, yaw), want, "{deg}°");
    }
    // Within the trained range the error is shown as it is.
    assert_ne!(seen(&mut step, 0.9 * edge), plus);
}

#[test]
fn a_tick_with_the_feed_forward_allocates_nothing() {
    let mut step = step_for("quad_x");
    step.set_feedforward(true);
    assert!(step.feedforward().has_map());
    let refs: Vec<Reference> = (0..200)
        .map(|k| {
            let mut r = Reference::hold(Vector3::new(0.2, -0.1, 0.3));
            r.acceleration = Vector3::new(0.02 * k as f64 - 2.0, 1.0 - 0.01 * k as f64, 0.1);
            r
        })
        .collect();
    let s = at(Vector3::new(0.1, 0.0, 0.2));
    step.step(&s, &refs[0], Duration::ZERO).unwrap();
    let start = allocations();
    for r in &refs {
        std::hint::black_box(step.step(&s, r, Duration::ZERO).unwrap());
    }
    let n = allocations() - start;
    assert_eq!(n, 0, "{n} allocations in 200 ticks");
}

#[test]
fn the_height_decoupling_never_makes_the_guard_replace_the_net() {
    // Seeded states inside the decoupling's reach (within 0.8 m of the
    // set-point, tilted up to 35°, up to 2 m/s and 3 rad/s, any heading):
    // a tick the guard replaces with the decoupling on, it replaces
    // without it too. Before the decoupling yielded, the guard replaced
    // hex_random's net (fully actuated, braking with lateral force) on the
    // decoupled collective often enough for the daemon's failsafe to end
    // 2 % of `eval`'s episodes (20 of 1000, 2026-12-24; 20–25 % with a
    // candidate trained for a resampled hex_random).
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};
    for name in ["quad_x", "hex_x", "hex_random"] {
        let mut plain = step_for(name);
        let mut decoupled = step_for(name);
        decoupled.set_height_decoupling(true);
        assert!(decoupled.vertical_law().is_some(), "{name}: no law");
        let mut rng = StdRng::seed_from_u64(24);
        let mut sym = |a: f64| rng.random_range(-a..a);
        let (mut changed, mut replaced) = (0, 0);
        for k in 0..2000 {
            let tilt = Vector3::new(sym(1.0), sym(1.0), 0.0);
            let angle = 35f64.to_radians() * sym(1.0).abs();
            let yaw =
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), sym(std::f64::consts::PI));
            let axis = nalgebra::Unit::new_normalize(tilt + Vector3::new(1e-9, 0.0, 0.0));
            let p = Vector3::new(sym(0.46), sym(0.46), sym(0.46));
            let state = VehicleEstimate {
                time_usec: k,
                position: p,
                velocity: Vector3::new(sym(1.15), sym(1.15), sym(1.15)),
                attitude: yaw * UnitQuaternion::from_axis_angle(&axis, angle),
                body_rates: Vector3::new(sym(1.7), sym(1.7), sym(1.7)),
            };
            plain.reset();
            decoupled.reset();
            let hold = Reference::hold(Vector3::zeros());
            let a = plain.step(&state, &hold, Duration::ZERO).unwrap();
            let b = decoupled.step(&state, &hold, Duration::ZERO).unwrap();
            if b.decision.is_fallback() {
                replaced += 1;
                assert!(
                    a.decision.is_fallback(),
                    "{name}, state {k}: replaced only when decoupled ({state:?})"
                );
            }
            changed += usize::from(b.wrench.0[2] != a.wrench.0[2]);
        }
        println!("{name}: decoupled collective on {changed} of 2000, replaced on {replaced}");
        // The decoupling did act on a good share of them.
        assert!(changed > 500, "{name}: {changed}");
    }
}
