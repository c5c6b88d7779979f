//! The QP expert: clarabel's two-stage solution, the active-set fast path and
//! the closed forms against each other and against an independent projected
//! gradient solver written here.

mod common;

use nalgebra::{DMatrix, DVector, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::allocation::{
    ActiveSetExpert, AllocationError, AllocationProblem, Allocator, LabelKind, Labeler,
    MinNormAllocator, PinvAllocator, QpExpert, WrenchBox,
};
use wrenchpilot::{Axis, Wrench};

const AIRFRAMES: [&str; 6] = common::TABLE_II;

/// The slack metric of the expert, derived here from its definition: each
/// axis divided by its half-range `½ Σ_i |F_ki| Δu_i`.
fn slack_scale(p: &AllocationProblem) -> Vector6<f64> {
    let f = p.effectiveness();
    Vector6::from_fn(|k, _| {
        let half: f64 = 0.5
            * (0..p.rotor_count())
                .map(|i| f[(k, i)].abs() * p.thrust_range(i))
                .sum::<f64>();
        if half > 0.0 { 1.0 / half } else { 1.0 }
    })
}

fn scaled_miss(p: &AllocationProblem, u: &[f64], w: &Wrench) -> f64 {
    (p.achieved(u).0 - w.0)
        .component_mul(&slack_scale(p))
        .norm()
}

/// Effort ½‖u/σ‖² with σ the largest thrust range.
fn effort(p: &AllocationProblem, u: &[f64]) -> f64 {
    let sigma = (0..p.rotor_count())
        .map(|i| p.thrust_range(i))
        .fold(0.0, f64::max);
    0.5 * u.iter().map(|v| (v / sigma).powi(2)).sum::<f64>()
}

/// Asserts two thrust vectors agree rotor by rotor within `tol(i)`.
fn assert_thrusts_close(label: &str, a: &[f64], b: &[f64], tol: impl Fn(usize) -> f64) {
    for i in 0..a.len() {
        assert!(
            (a[i] - b[i]).abs() <= tol(i),
            "{label}: rotor {i}: {} vs {}",
            a[i],
            b[i]
        );
    }
}

/// Accelerated projected gradient (FISTA) on `½ uᵀQ u + cᵀu` over the thrust box.
fn fista(
    q: &DMatrix<f64>,
    c: &DVector<f64>,
    lo: &DVector<f64>,
    hi: &DVector<f64>,
    iters: usize,
) -> DVector<f64> {
    let l = q.clone().symmetric_eigen().eigenvalues.max();
    let project = |v: DVector<f64>| v.zip_zip_map(lo, hi, |x, a, b| x.clamp(a, b));
    let mut x = project((lo + hi) / 2.0);
    let mut y = x.clone();
    let mut t = 1.0f64;
    for _ in 0..iters {
        let grad = q * &y + c;
        let x_next = project(&y - grad / l);
        let t_next = (1.0 + (1.0 + 4.0 * t * t).sqrt()) / 2.0;
        y = &x_next + (&x_next - &x) * ((t - 1.0) / t_next);
        x = x_next;
        t = t_next;
    }
    x
}

/// Independent reference: least scaled slack by FISTA.
fn reference_least_slack(p: &AllocationProblem, w: &Wrench) -> DVector<f64> {
    let n = p.rotor_count();
    let s = slack_scale(p);
    let f = DMatrix::from_fn(6, n, |k, i| s[k] * p.effectiveness()[(k, i)]);
    let b = DVector::from_fn(6, |k, _| s[k] * w.0[k]);
    fista(
        &(f.transpose() * &f),
        &(-(f.transpose() * b)),
        p.thrust_min(),
        p.thrust_max(),
        40_000,
    )
}

/// Independent reference: least effort with the slack penalised by `m`.
fn reference_penalised(p: &AllocationProblem, w: &Wrench, m: f64) -> DVector<f64> {
    let n = p.rotor_count();
    let s = slack_scale(p);
    let sigma = (0..n).map(|i| p.thrust_range(i)).fold(0.0, f64::max);
    let f = DMatrix::from_fn(6, n, |k, i| s[k] * p.effectiveness()[(k, i)]);
    let b = DVector::from_fn(6, |k, _| s[k] * w.0[k]);
    let q = f.transpose() * &f * m + DMatrix::identity(n, n) / (sigma * sigma);
    fista(
        &q,
        &(-(f.transpose() * b) * m),
        p.thrust_min(),
        p.thrust_max(),
        60_000,
    )
}

/// Random wrenches: feasible ones as F u of random thrusts, infeasible ones
/// beyond the PCA box (plus, for rank-deficient airframes, off its subspace).
fn samples(p: &AllocationProblem, rng: &mut StdRng, count: usize) -> (Vec<Wrench>, Vec<Wrench>) {
    let n = p.rotor_count();
    let b = WrenchBox::of(p).unwrap();
    let feasible = (0..count)
        .map(|_| {
            let u: Vec<f64> = (0..n)
                .map(|i| rng.random_range(p.thrust_min()[i]..p.thrust_max()[i]))
                .collect();
            p.achieved(&u)
        })
        .collect();
    let infeasible = (0..count)
        .map(|_| {
            let c: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.6..1.6));
            let mut w = b.to_wrench(&c);
            w[Axis::Tz] += rng.random_range(-0.05..0.05);
            w[Axis::Fx] += rng.random_range(-0.5..0.5);
            w
        })
        .collect();
    (feasible, infeasible)
}

#[test]
fn feasible_wrenches_are_met_exactly_and_fast_path_agrees() {
    let mut rng = StdRng::seed_from_u64(2);
    for name in AIRFRAMES {
        let p = AllocationProblem::from_airframe(&common::shipped(name));
        let n = p.rotor_count();
        let mut clarabel = QpExpert::bounded(p.clone()).unwrap();
        let mut fast = ActiveSetExpert::new(p.clone()).unwrap();
        let (feasible, _) = samples(&p, &mut rng, 60);
        let (mut uc, mut uf) = (vec![0.0; n], vec![0.0; n]);
        for w in &feasible {
            clarabel.allocate_into(w, &mut uc).unwrap();
            fast.allocate_into(w, &mut uf).unwrap();
            assert!(
                scaled_miss(&p, &uc, w) <= 1e-6,
                "{name}: clarabel misses a feasible wrench by {:e}",
                scaled_miss(&p, &uc, w)
            );
            assert!(
                scaled_miss(&p, &uf, w) <= 1e-6,
                "{name}: active set misses a feasible wrench by {:e}",
                scaled_miss(&p, &uf, w)
            );
            assert_thrusts_close(&format!("{name}: clarabel vs active set"), &uc, &uf, |i| {
                1e-5 * p.thrust_range(i)
            });
            // With rank F = n the exact solution is unique (checked above).
            // Otherwise least effort among the exact solutions: no worse than
            // the penalised reference, which relaxes the equality and so may
            // only be slightly lower.
            if p.rank() == n {
                continue;
            }
            let r = reference_penalised(&p, w, 1e5);
            let (ours, theirs) = (effort(&p, &uf), effort(&p, r.as_slice()));
            assert!(
                (ours - theirs).abs() <= 2e-3 * ours.max(1e-3),
                "{name}: effort {ours} vs reference {theirs}"
            );
        }
    }
}

#[test]
fn infeasible_wrenches_are_missed_by_the_least_possible() {
    let mut rng = StdRng::seed_from_u64(3);
    for name in AIRFRAMES {
        let p = AllocationProblem::from_airframe(&common::shipped(name));
        let n = p.rotor_count();
        let mut clarabel = QpExpert::bounded(p.clone()).unwrap();
        let mut fast = ActiveSetExpert::new(p.clone()).unwrap();
        let (_, infeasible) = samples(&p, &mut rng, 40);
        let (mut uc, mut uf) = (vec![0.0; n], vec![0.0; n]);
        for w in &infeasible {
            clarabel.allocate_into(w, &mut uc).unwrap();
            fast.allocate_into(w, &mut uf).unwrap();
            let reference = reference_least_slack(&p, w);
            let best = scaled_miss(&p, reference.as_slice(), w);
            for (solver, u) in [("clarabel", &uc), ("active set", &uf)] {
                let miss = scaled_miss(&p, u, w);
                assert!(
                    miss <= best + 1e-7,
                    "{name}: {solver} misses by {miss}, the reference by {best}"
                );
                assert!(
                    miss >= best - 1e-4,
                    "{name}: reference did not converge: {best} vs {miss}"
                );
            }
            // Same achieved wrench (the least-slack point is unique) and thrusts.
            let (ac, af) = (p.achieved(&uc), p.achieved(&uf));
            assert!(
                (ac.0 - af.0).component_mul(&slack_scale(&p)).norm() <= 1e-6,
                "{name}: achieved {ac:?} vs {af:?}"
            );
            assert_thrusts_close(&format!("{name}: clarabel vs active set"), &uc, &uf, |i| {
                1e-5 * p.thrust_range(i)
            });
        }
    }
}

#[test]
fn unbounded_variants_agree_with_the_pseudo_inverse() {
    let mut rng = StdRng::seed_from_u64(4);
    for name in AIRFRAMES {
        let p = AllocationProblem::from_airframe(&common::shipped(name));
        let n = p.rotor_count();
        let mut clarabel = QpExpert::unbounded(p.clone()).unwrap();
        let mut closed = MinNormAllocator::new(p.clone());
        let f = DMatrix::from_iterator(6, n, p.effectiveness().iter().copied());
        let f_pinv = f.clone().pseudo_inverse(1e-12).unwrap();
        let (feasible, _) = samples(&p, &mut rng, 50);
        let (mut uc, mut um) = (vec![0.0; n], vec![0.0; n]);
        for w in &feasible {
            // Scale up so some thrusts leave the bounds: no effect without them.
            let w = Wrench(w.0 * 1.7);
            clarabel.allocate_into(&w, &mut uc).unwrap();
            closed.allocate_into(&w, &mut um).unwrap();
            let pinv = &f_pinv * DVector::from_column_slice(w.0.as_slice());
            for i in 0..n {
                assert!(
                    (uc[i] - pinv[i]).abs() <= 1e-6,
                    "{name}: clarabel {} vs pinv {}",
                    uc[i],
                    pinv[i]
                );
                assert!(
                    (um[i] - pinv[i]).abs() <= 1e-9,
                    "{name}: closed form {} vs pinv {}",
                    um[i],
                    pinv[i]
                );
            }
        }
    }
}

#[test]
fn bounded_equals_unbounded_when_bounds_do_not_bind() {
    let mut rng = StdRng::seed_from_u64(5);
    for name in AIRFRAMES {
        let p = AllocationProblem::from_airframe(&common::shipped(name));
        let n = p.rotor_count();
        let mut fast = ActiveSetExpert::new(p.clone()).unwrap();
        let mut closed = MinNormAllocator::new(p.clone());
        let (mut uf, mut um) = (vec![0.0; n], vec![0.0; n]);
        let mut checked = 0;
        let (feasible, _) = samples(&p, &mut rng, 200);
        for w in &feasible {
            closed.allocate_into(w, &mut um).unwrap();
            if (0..n).any(|i| um[i] < p.thrust_min()[i] + 1e-3 || um[i] > p.thrust_max()[i] - 1e-3)
            {
                continue;
            }
            fast.allocate_into(w, &mut uf).unwrap();
            assert_thrusts_close(
                &format!("{name}: active set vs closed form"),
                &uf,
                &um,
                |i| 1e-6 * p.thrust_range(i),
            );
            checked += 1;
        }
        assert!(checked >= 20, "{name}: only {checked} interior samples");
    }
}

#[test]
fn hover_and_yaw_requests_are_not_shrunk() {
    // With equal weights on ‖u‖ and ‖s‖ a hover request comes out ~20 % short,
    // and a small yaw request is lost even with a large slack weight: the
    // lexicographic expert meets both exactly.
    let af = common::shipped("quad_x");
    let p = AllocationProblem::from_airframe(&af);
    for method in ["clarabel", "active set"] {
        let mut alloc: Box<dyn Allocator> = if method == "clarabel" {
            Box::new(QpExpert::bounded(p.clone()).unwrap())
        } else {
            Box::new(ActiveSetExpert::new(p.clone()).unwrap())
        };
        for w in [
            Wrench::from_array([0.0, 0.0, af.weight(), 0.0, 0.0, 0.0]),
            Wrench::from_array([0.0, 0.0, af.weight(), 0.0, 0.0, 0.01]),
            Wrench::from_array([0.0, 0.0, 5.0, 0.03, -0.03, 0.01]),
        ] {
            let a = alloc.allocate(&w).unwrap();
            for axis in Axis::ALL {
                assert!(
                    a.unallocated[axis].abs() <= 1e-7,
                    "{method}: {axis} missed by {} for {w:?}",
                    a.unallocated[axis]
                );
            }
        }
    }
}

#[test]
fn pinv_clips_to_the_bounds() {
    let p = AllocationProblem::from_airframe(&common::shipped("quad_x"));
    let mut pinv = PinvAllocator::new(p.clone());
    let a = pinv
        .allocate(&Wrench::from_array([0.0, 0.0, 20.0, 0.0, 0.0, 0.0]))
        .unwrap();
    assert!(a.thrusts.iter().all(|u| *u == 2.0), "{:?}", a.thrusts);
    assert!((a.unallocated[Axis::Fz] + 12.0).abs() < 1e-12);
}

#[test]
fn batch_labels_equal_single_solves_on_any_thread_count() {
    let p = AllocationProblem::from_airframe(&common::shipped("hex_x_tilt10"));
    let n = p.rotor_count();
    let mut rng = StdRng::seed_from_u64(6);
    let (feasible, infeasible) = samples(&p, &mut rng, 700);
    let wrenches: Vec<Wrench> = feasible.into_iter().chain(infeasible).collect();
    for kind in [LabelKind::Bounded, LabelKind::Unbounded] {
        let labeler = Labeler::new(p.clone(), kind).unwrap();
        let mut out1 = vec![0.0; wrenches.len() * n];
        let pool1 = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let report = pool1
            .install(|| labeler.label(&wrenches, &mut out1))
            .unwrap();
        assert_eq!(report.samples, wrenches.len());
        let mut out2 = vec![0.0; wrenches.len() * n];
        let pool2 = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool2
            .install(|| labeler.label(&wrenches, &mut out2))
            .unwrap();
        assert_eq!(out1, out2, "{kind:?}: labels depend on the thread count");
        let mut reference: Box<dyn Allocator> = match kind {
            LabelKind::Bounded => Box::new(QpExpert::bounded(p.clone()).unwrap()),
            LabelKind::Unbounded => Box::new(MinNormAllocator::new(p.clone())),
        };
        let mut u = vec![0.0; n];
        for (k, w) in wrenches.iter().enumerate().step_by(37) {
            reference.allocate_into(w, &mut u).unwrap();
            for i in 0..n {
                assert!(
                    (out1[k * n + i] - u[i]).abs() <= 1e-5 * p.thrust_range(i),
                    "{kind:?} sample {k} rotor {i}"
                );
            }
        }
    }
}

#[test]
fn bad_requests_are_typed_errors() {
    let p = AllocationProblem::from_airframe(&common::shipped("quad_x"));
    let mut fast = ActiveSetExpert::new(p.clone()).unwrap();
    let mut qp = QpExpert::bounded(p.clone()).unwrap();
    let nan = Wrench::from_array([0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0]);
    let mut u = vec![0.0; 4];
    for alloc in [&mut fast as &mut dyn Allocator, &mut qp] {
        assert!(matches!(
            alloc.allocate_into(&nan, &mut u),
            Err(AllocationError::NonFiniteWrench { axis: "Fz", .. })
        ));
        let mut short = vec![0.0; 3];
        assert!(matches!(
            alloc.allocate_into(&Wrench::zeros(), &mut short),
            Err(AllocationError::Dimension {
                expected: 4,
                found: 3,
                ..
            })
        ));
    }
    assert!(
        u.iter().all(|v| *v == 0.0),
        "a refused request wrote thrusts"
    );
}
