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
        // The box's axes are orthonormal.
        let r = b.rotation();
        assert!(
            (r * r.transpose() - nalgebra::Matrix6::identity())
                .abs()
                .max()
                < 1e-12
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
    // A command on the degenerate axes changes nothing, and every command's
    // wrench has no horizontal force (the quad cannot make one).
    let mut c = [0.3, -0.2, 0.5, 0.1, 0.0, 0.0];
    let w0 = b.to_wrench(&c);
    c[4] = 1.0;
    c[5] = -1.0;
    let w1 = b.to_wrench(&c);
    assert_eq!(w0, w1);
    assert!(w0[wrenchpilot::Axis::Fx].abs() < 1e-12 && w0[wrenchpilot::Axis::Fy].abs() < 1e-12);
    // Box of the quad: Fz spans [0, 8] N around the mean 4 N.
    let top = b.to_wrench(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let bottom = b.to_wrench(&[-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let (hi, lo) = (
        top[wrenchpilot::Axis::Fz].max(bottom[wrenchpilot::Axis::Fz]),
        top[wrenchpilot::Axis::Fz].min(bottom[wrenchpilot::Axis::Fz]),
    );
    assert!((hi - 8.0).abs() < 1e-9 && lo.abs() < 1e-9, "{lo}..{hi}");
    assert!(b.to_command(&Wrench::zeros()).iter().all(|c| c.is_finite()));
}
