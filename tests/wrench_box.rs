//! Admissible wrench set and PCA box.

mod common;

use nalgebra::DMatrix;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::Wrench;
use wrenchpilot::allocation::{AllocationProblem, WrenchBox, WrenchSet, zonotope_volume};

#[test]
fn zonotope_volume_of_a_hexagon_by_shoelace() {
    // Generators (1,0), (0,1), (1,1): vertices (0,0) (1,0) (2,1) (2,2) (1,2) (0,1).
    let g = DMatrix::from_column_slice(2, 3, &[1.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    let v = [
        (0.0, 0.0),
        (1.0, 0.0),
        (2.0, 1.0),
        (2.0, 2.0),
        (1.0, 2.0),
        (0.0, 1.0),
    ];
    let shoelace: f64 = (0..6)
        .map(|i| v[i].0 * v[(i + 1) % 6].1 - v[(i + 1) % 6].0 * v[i].1)
        .sum::<f64>()
        / 2.0;
    assert!((zonotope_volume(&g) - shoelace).abs() < 1e-15);
    assert_eq!(shoelace, 3.0);
}

#[test]
fn vertex_counts() {
    // A quad's 4 generators span its 4-D set: a parallelotope, all 16 corners are vertices.
    for name in ["quad_x", "quad_x_tilt10", "quad_random"] {
        let set = WrenchSet::of(&AllocationProblem::from_airframe(&common::shipped(name))).unwrap();
        assert_eq!(set.vertices.len(), 16, "{name}");
    }
    // A fully actuated hex (rank 6, 6 generators): all 64.
    let set = WrenchSet::of(&AllocationProblem::from_airframe(&common::shipped(
        "hex_random",
    )))
    .unwrap();
    assert_eq!(set.vertices.len(), 64);
    // The flat hex is 4-D with 6 generators: some corners map inside.
    let set = WrenchSet::of(&AllocationProblem::from_airframe(&common::shipped("hex_x"))).unwrap();
    assert!(
        set.vertices.len() < 64 && set.vertices.len() >= 16,
        "{}",
        set.vertices.len()
    );
}

#[test]
fn support_points_are_vertices() {
    // Independent of the LP test: the maximiser of dᵀF u over the thrust box is
    // the corner with u_i = u_max where F_iᵀd > 0; it must be a listed vertex.
    let mut rng = StdRng::seed_from_u64(7);
    for name in common::shipped_names() {
        let problem = AllocationProblem::from_airframe(&common::shipped(&name));
        let set = WrenchSet::of(&problem).unwrap();
        let f = problem.effectiveness();
        for _ in 0..2000 {
            let d = nalgebra::Vector6::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let mut corner = 0u32;
            for i in 0..problem.rotor_count() {
                if f.column(i).dot(&d) > 0.0 {
                    corner |= 1 << i;
                }
            }
            assert!(
                set.corners.contains(&corner),
                "{name}: support corner {corner:b} is not a vertex"
            );
        }
    }
}

#[test]
fn box_contains_every_corner_image_and_round_trips() {
    let mut rng = StdRng::seed_from_u64(11);
    for name in common::shipped_names() {
        let problem = AllocationProblem::from_airframe(&common::shipped(&name));
        let set = WrenchSet::of(&problem).unwrap();
        let b = WrenchBox::from_vertices(&set.vertices);
        for w in &set.corner_images {
            assert!(
                b.contains(w, 1e-9),
                "{name}: corner image {w:?} outside the box"
            );
        }
        // Box volume is at least the hull's, and reported.
        let ratio = b.volume() / b.hull_volume(&problem);
        assert!(ratio >= 1.0 - 1e-9, "{name}: box/hull volume {ratio}");
        println!(
            "{name}: {} active axes, box/hull volume ratio {ratio:.3}",
            b.dimension()
        );
        // c → w → c is exact on active axes; inactive ones come back as 0.
        for _ in 0..1000 {
            let c: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let back = b.to_command(&b.to_wrench(&c));
            for k in 0..6 {
                let expected = if b.is_active(k) { c[k] } else { 0.0 };
                assert!(
                    (back[k] - expected).abs() < 1e-12,
                    "{name}: axis {k}: {} vs {expected}",
                    back[k]
                );
            }
        }
        // The frame map is invertible and its inverse is what maps back.
        let a = b.frame();
        assert!(
            (b.frame_inverse() * a - nalgebra::Matrix6::identity())
                .abs()
                .max()
                < 1e-9
        );
    }
}

#[test]
fn quad_box_is_four_dimensional_without_division_by_zero() {
    let problem = AllocationProblem::from_airframe(&common::shipped("quad_x"));
    let b = WrenchBox::of(&problem).unwrap();
    assert_eq!(b.dimension(), 4);
    let zeros = b.half_width.iter().filter(|h| **h == 0.0).count();
    assert_eq!(zeros, 2);
    // A command on the degenerate axes (Fx, Fy: box axes 0 and 1) changes
    // nothing, and every command's wrench has no horizontal force (the
    // quad cannot make one).
    let mut c = [0.0, 0.0, 0.3, -0.2, 0.5, 0.1];
    let w0 = b.to_wrench(&c);
    c[0] = 1.0;
    c[1] = -1.0;
    let w1 = b.to_wrench(&c);
    assert_eq!(w0, w1);
    assert!(w0[wrenchpilot::Axis::Fx].abs() < 1e-12 && w0[wrenchpilot::Axis::Fy].abs() < 1e-12);
    // Box of the quad: Fz (box axis 2) spans [0, 8] N around the mean 4 N.
    let top = b.to_wrench(&[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
    let bottom = b.to_wrench(&[0.0, 0.0, -1.0, 0.0, 0.0, 0.0]);
    assert!((top[wrenchpilot::Axis::Fz] - 8.0).abs() < 1e-9, "{top:?}");
    assert!(bottom[wrenchpilot::Axis::Fz].abs() < 1e-9, "{bottom:?}");
    assert!(b.to_command(&Wrench::zeros()).iter().all(|c| c.is_finite()));
}

/// A copy of `airframe` transformed by the body map `t` (a rotation or a
/// mirror: positions and thrust axes mapped, spins flipped when `t`
/// mirrors), with its rotors in the order `order`.
fn transformed(
    airframe: &wrenchpilot::Airframe,
    t: &nalgebra::Matrix3<f64>,
    order: &[usize],
) -> wrenchpilot::Airframe {
    use wrenchpilot::airframe::Spin;
    let mirror = t.determinant() < 0.0;
    let mut out = airframe.clone();
    out.rotors = order
        .iter()
        .map(|&i| {
            let mut r = airframe.rotors[i].clone();
            r.position = t * r.position;
            r.axis = t * r.axis;
            if mirror {
                r.spin = match r.spin {
                    Spin::Ccw => Spin::Cw,
                    Spin::Cw => Spin::Ccw,
                };
            }
            r
        })
        .collect();
    out
}

/// The wrench map of a body map `t` that sends body axis `e_k` to
/// `sign[k] e_perm[k]`: forces map by `t`, torques (pseudovectors) by
/// `det(t) t`.
fn signed_permutation(t: &nalgebra::Matrix3<f64>) -> ([usize; 6], [f64; 6]) {
    let det = t.determinant().signum();
    let mut perm = [0; 6];
    let mut sign = [0.0; 6];
    for k in 0..3 {
        let col = t.column(k);
        let j = col.iamax();
        assert!(
            (col[j].abs() - 1.0).abs() < 1e-12,
            "not a signed permutation"
        );
        perm[k] = j;
        sign[k] = col[j];
        perm[k + 3] = j + 3;
        sign[k + 3] = det * col[j];
    }
    (perm, sign)
}

#[test]
fn canonical_box_axes_are_the_body_axes_of_symmetric_airframes() {
    // quad_x: Fx and Fy empty, Fz, τx, τy, τz each its own box axis; hex_x
    // alike. The variance order used to make quad_x's axis 1
    // (−τx + τy)/√2 and hex_x's ≈ τy.
    for name in ["quad_x", "hex_x"] {
        let b = WrenchBox::of(&AllocationProblem::from_airframe(&common::shipped(name))).unwrap();
        assert_eq!(b.half_width[0], 0.0, "{name}: Fx carries no command");
        assert_eq!(b.half_width[1], 0.0, "{name}: Fy carries no command");
        for k in 2..6 {
            assert!(b.is_active(k), "{name}: axis {k}");
            // Along body axis k alone (scaled by the whitening).
            assert!(b.axes[k][k] > 0.0, "{name}: axis {k} = {:?}", b.axes[k]);
            for j in (0..6).filter(|&j| j != k) {
                assert!(
                    b.axes[k][j].abs() < 1e-9 * b.axes[k][k],
                    "{name}: axis {k} = {:?}",
                    b.axes[k]
                );
            }
        }
        // Box coordinate k moves body axis k only (and positively).
        let base = b.to_wrench(&[0.0; 6]);
        for k in 2..6 {
            let mut c = [0.0; 6];
            c[k] = 0.5;
            let d = b.to_wrench(&c).0 - base.0;
            assert!(d[k] > 0.0, "{name}: axis {k}: {d:?}");
            for j in (0..6).filter(|&j| j != k) {
                assert!(d[j].abs() < 1e-12, "{name}: axis {k} moves {j}: {d:?}");
            }
        }
    }
}

#[test]
fn canonical_box_is_the_same_frame_for_permuted_rotated_and_mirrored_copies() {
    use nalgebra::Matrix3;
    let mut rng = StdRng::seed_from_u64(23);
    let maps = [
        ("identity", Matrix3::identity()),
        // Yaw +90°: x → y, y → −x.
        (
            "rotated 90°",
            Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        ),
        // Mirror y → −y.
        (
            "mirrored",
            Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0),
        ),
        // Mirror x → −x, then yaw −90°.
        (
            "mirrored and rotated",
            Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        ),
    ];
    for name in common::shipped_names() {
        let original = common::shipped(&name);
        let b = WrenchBox::of(&AllocationProblem::from_airframe(&original)).unwrap();
        let n = original.rotor_count();
        for (what, t) in &maps {
            // Rotor order shuffled as well: the box may not depend on it.
            let mut order: Vec<usize> = (0..n).collect();
            for i in (1..n).rev() {
                order.swap(i, rng.random_range(0..=i));
            }
            let copy = transformed(&original, t, &order);
            let b2 = WrenchBox::of(&AllocationProblem::from_airframe(&copy)).unwrap();
            let (perm, sign) = signed_permutation(t);
            let tag = format!("{name} {what} (rotors {order:?})");
            for k in 0..6 {
                let j = perm[k];
                assert!(
                    (b2.half_width[j] - b.half_width[k]).abs() < 1e-9,
                    "{tag}: half-width {k}→{j}: {} vs {}",
                    b.half_width[k],
                    b2.half_width[j]
                );
                assert!((b2.scale[j] - b.scale[k]).abs() < 1e-9, "{tag}: scale {k}");
                if b.is_active(k) {
                    // Row j of the copy is sign_k · M (row k of the original).
                    for i in 0..6 {
                        let expect = sign[k] * sign[i] * b.axes[k][i];
                        assert!(
                            (b2.axes[j][perm[i]] - expect).abs() < 1e-7,
                            "{tag}: axis {k}→{j}: {:?} vs {:?}",
                            b.axes[k],
                            b2.axes[j]
                        );
                    }
                    assert!(
                        (b2.center[j] - sign[k] * b.center[k]).abs() < 1e-9,
                        "{tag}: centre {k}"
                    );
                }
            }
            // Box coordinate k means the same wrench direction: the mapped
            // command gives the mapped wrench.
            for _ in 0..50 {
                let c: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                let mut c2 = [0.0; 6];
                for k in 0..6 {
                    c2[perm[k]] = sign[k] * c[k];
                }
                let w = b.to_wrench(&c);
                let w2 = b2.to_wrench(&c2);
                for k in 0..6 {
                    assert!(
                        (w2.0[perm[k]] - sign[k] * w.0[k]).abs() < 1e-7,
                        "{tag}: wrench {k}: {w:?} vs {w2:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn canonical_axes_of_a_covariance_with_a_rotated_degenerate_eigenspace() {
    // A covariance whose τx/τy eigenspace is spanned by diagonal vectors
    // (as an eigen-solver may return them) still gives τx and τy, each
    // positive: the rotation inside the eigenspace is chosen, not taken.
    let mut cov = nalgebra::Matrix6::zeros();
    cov[(2, 2)] = 3.0;
    cov[(3, 3)] = 1.0;
    cov[(4, 4)] = 1.0;
    cov[(5, 5)] = 0.25;
    let r = wrenchpilot::allocation::canonical_axes(&cov);
    for k in 0..6 {
        for j in 0..6 {
            let expect = if j == k { 1.0 } else { 0.0 };
            assert!((r[(k, j)] - expect).abs() < 1e-12, "{r}");
        }
    }
    // A rotation of that covariance by 30° in the (τx, τy) plane with
    // distinct variances: the principal axes turn with it, the box frame
    // does not (it is the body-aligned basis of the same span), so a
    // command means the same torque whichever way the variances lie.
    let (s, c) = (30f64.to_radians().sin(), 30f64.to_radians().cos());
    let mut rot = nalgebra::Matrix6::identity();
    rot[(3, 3)] = c;
    rot[(3, 4)] = -s;
    rot[(4, 3)] = s;
    rot[(4, 4)] = c;
    cov[(4, 4)] = 0.5;
    let cov2 = rot * cov * rot.transpose();
    let r = wrenchpilot::allocation::canonical_axes(&cov2);
    for k in 0..6 {
        for j in 0..6 {
            let expect = if j == k { 1.0 } else { 0.0 };
            assert!((r[(k, j)] - expect).abs() < 1e-12, "{r}");
        }
    }
    // A span tilted out of the body axes (a 4-D span mixing Fx into Fz):
    // the span takes τx, τy, τz, Fz (the chart order), and Fz's axis is
    // its projection, normalized, positive along Fz.
    let t = 20f64.to_radians();
    let mut tilt = nalgebra::Matrix6::identity();
    tilt[(0, 0)] = t.cos();
    tilt[(0, 2)] = -t.sin();
    tilt[(2, 0)] = t.sin();
    tilt[(2, 2)] = t.cos();
    let cov3 = tilt * cov * tilt.transpose();
    let r = wrenchpilot::allocation::canonical_axes(&cov3);
    let fz = [-t.sin(), 0.0, t.cos(), 0.0, 0.0, 0.0];
    for j in 0..6 {
        assert!((r[(2, j)] - fz[j]).abs() < 1e-12, "{r}");
        assert!(
            (r[(3, j)] - if j == 3 { 1.0 } else { 0.0 }).abs() < 1e-12,
            "{r}"
        );
    }
}

#[test]
fn the_symmetric_airframes_keep_the_box_their_shipped_nets_were_trained_in() {
    // Version 3 of the box differs from version 2 only where the principal
    // axes are not body axes: on quad_x and hex_x it is the same box, so
    // their shipped nets (box_version 2) mean what a net trained today
    // would.
    use wrenchpilot::policy::{AllocationKind, AllocationMeta};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (model, airframe, kind) in [
        ("quad_x", "quad_x", AllocationKind::Unconstrained),
        ("quad_x_constrained", "quad_x", AllocationKind::Constrained),
        ("hex_x", "hex_x", AllocationKind::Unconstrained),
    ] {
        let meta = AllocationMeta::load(&AllocationMeta::path(
            &root.join("models").join(model),
            kind,
        ))
        .unwrap();
        let af = common::shipped(airframe);
        let b = WrenchBox::of(&AllocationProblem::from_airframe(&af)).unwrap();
        let s = &meta.wrench_box;
        // The same command → wrench map (version 3 stores the axes scaled
        // by the whitening, so the numbers differ, not the map).
        let mut rng = StdRng::seed_from_u64(5);
        for _ in 0..200 {
            let c: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let (w, w2) = (b.to_wrench(&c), s.to_wrench(&c));
            assert!((w.0 - w2.0).abs().max() < 1e-9, "{model}: {w:?} vs {w2:?}");
            let back = s.to_command(&w);
            let mine = b.to_command(&w);
            for k in 0..6 {
                assert!((back[k] - mine[k]).abs() < 1e-9, "{model}: command {k}");
            }
        }
        assert_eq!(b.dimension(), s.dimension(), "{model}");
    }
}

#[test]
fn the_whitened_box_against_the_principal_one_on_every_table_ii_airframe() {
    // What the allocation nets are trained on is the box: the larger it is
    // against the set, the more of its samples the expert can only clip.
    // Version 3's box against the version-2 box each shipped net stores
    // (box volume / hull volume, both in their own frames). Measured: the
    // same on quad_x, quad_x_tilt10 and hex_x (16, 16, 8); looser on
    // hex_x_tilt10 (149 against 129), hex_random (90 against 60) and the
    // hand-drawn quad_random (14.8 against 6.3) before it was sampled again
    // (2026-12-24; its nets are version 3 now, ratio 1): the price of a
    // frame that does not follow the principal axes. Bounded here so it
    // cannot grow unseen.
    use wrenchpilot::policy::{AllocationKind, AllocationMeta};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut worst: f64 = 0.0;
    for name in common::TABLE_II {
        let problem = AllocationProblem::from_airframe(&common::shipped(name));
        let meta = AllocationMeta::load(&AllocationMeta::path(
            &root.join("models").join(name),
            AllocationKind::Unconstrained,
        ))
        .unwrap();
        let old = &meta.wrench_box;
        let new = WrenchBox::of(&problem).unwrap();
        let ratio_old = old.volume() / old.hull_volume(&problem);
        let ratio_new = new.volume() / new.hull_volume(&problem);
        eprintln!("{name}: box/hull version 2 {ratio_old:.2}, version 3 {ratio_new:.2}");
        assert!(ratio_new >= 1.0 - 1e-9, "{name}: the box holds the set");
        worst = worst.max(ratio_new / ratio_old);
    }
    assert!(worst < 2.5, "{worst}");
}

#[test]
fn the_collective_range_is_where_the_command_stays_in_the_box() {
    // For seeded wrenches inside each shipped airframe's box, the range's
    // ends put the largest |c_k| at 1 (to 1e-9), a collective 1 mN past
    // either end leaves the box, and the wrench's own collective is inside.
    let mut rng = StdRng::seed_from_u64(11);
    for name in ["quad_x", "hex_x", "hex_random"] {
        let problem = AllocationProblem::from_airframe(&common::shipped(name));
        let b = WrenchBox::of(&problem).unwrap();
        for _ in 0..100 {
            let c: [f64; 6] = std::array::from_fn(|_| rng.random_range(-0.9..0.9));
            let w = b.to_wrench(&c);
            let (lo, hi) = b.collective_range(&w);
            assert!(lo <= w.0[2] && w.0[2] <= hi, "{name}: {lo} {} {hi}", w.0[2]);
            let worst = |fz: f64| {
                let mut v = w;
                v.0[2] = fz;
                b.to_command(&v).iter().fold(0.0f64, |m, x| m.max(x.abs()))
            };
            assert!((worst(lo) - 1.0).abs() < 1e-9, "{name}: {}", worst(lo));
            assert!((worst(hi) - 1.0).abs() < 1e-9, "{name}: {}", worst(hi));
            assert!(worst(lo - 1e-3) > 1.0 && worst(hi + 1e-3) > 1.0, "{name}");
        }
    }
}
