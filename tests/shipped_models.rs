//! Every shipped allocation net loads for its airframe (names, widths and
//! both checksums match) and reproduces its expert on fresh samples to the
//! accuracy its metadata claims.

mod common;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::allocation::{ActiveSetExpert, AllocationProblem, Allocator, MinNormAllocator};
use wrenchpilot::policy::{AllocationKind, Engine, NetAllocator};

#[test]
fn shipped_nets_load_and_match_their_expert() {
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let mut rng = StdRng::seed_from_u64(9);
    for name in common::shipped_names() {
        let af = common::shipped(&name);
        let problem = AllocationProblem::from_airframe(&af);
        for kind in [AllocationKind::Unconstrained, AllocationKind::Constrained] {
            let mut net = NetAllocator::load(&models.join(&name), kind, &af)
                .unwrap_or_else(|e| panic!("{e}"));
            // Shipped nets run on the allocation-free dense engine.
            assert_eq!(net.net().engine(), Engine::Dense, "{name} {kind:?}");
            let claimed = net.meta().accuracy;
            let mut expert: Box<dyn Allocator> = match kind {
                AllocationKind::Unconstrained => Box::new(MinNormAllocator::new(problem.clone())),
                AllocationKind::Constrained => {
                    Box::new(ActiveSetExpert::new(problem.clone()).unwrap())
                }
            };
            let b = net.meta().wrench_box.clone();
            let n = problem.rotor_count();
            let (mut sum, mut count, mut max) = (0.0, 0, 0.0f64);
            for _ in 0..500 {
                let c: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
                let w = b.to_wrench(&c);
                let (a, e) = (net.allocate(&w).unwrap(), expert.allocate(&w).unwrap());
                for i in 0..n {
                    let err = (a.thrusts[i] - e.thrusts[i]).abs() / problem.thrust_range(i);
                    sum += err;
                    max = max.max(err);
                    count += 1;
                }
            }
            let mean = sum / count as f64;
            // 500 samples: the mean within a factor 2 of the claimed one (plus
            // float noise); the max within 1.5× the claimed max (that is a
            // sample maximum over 1e5 other draws, not a bound: the
            // canonical-box quad_x constrained net met 3.69e-3 here against
            // a claimed 3.60e-3).
            assert!(
                mean <= 2.0 * claimed.mean_abs + 1e-7,
                "{name} {kind}: mean {mean:e}, claimed {:e}",
                claimed.mean_abs
            );
            assert!(
                max <= 1.5 * claimed.max_abs + 1e-6,
                "{name} {kind}: max {max:e}, claimed {:e}",
                claimed.max_abs
            );
        }
    }
}

#[test]
fn files_of_the_old_box_are_refused_with_what_to_do() {
    // A format-1 bundle or allocation net (the PCA box ordered by variance)
    // is refused before its fields are read, saying why and how to
    // regenerate; a newer one is refused too.
    use wrenchpilot::policy::{AllocationMeta, BundleMeta};
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/quad_x");
    let dir = std::env::temp_dir().join(format!("wp-old-box-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (file, needle) in [
        ("bundle.toml", "wrenchpilot-sitl train"),
        ("allocation.toml", "wrenchpilot-sitl train-alloc"),
    ] {
        let text = std::fs::read_to_string(models.join(file)).unwrap();
        // The old layout: version 1 and no `scale` in the box.
        let old: String = text
            .lines()
            .filter(|l| !l.starts_with("scale"))
            .map(|l| {
                if l.starts_with("format_version") {
                    "format_version = 1".to_string()
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        let path = dir.join(file);
        std::fs::write(&path, &old).unwrap();
        let err = if file == "bundle.toml" {
            BundleMeta::load(&path).unwrap_err().to_string()
        } else {
            AllocationMeta::load(&path).unwrap_err().to_string()
        };
        assert!(
            err.contains(file) && err.contains("format_version 1 is older") && err.contains(needle),
            "{err}"
        );
        std::fs::write(
            &path,
            text.replace("format_version = 2", "format_version = 3"),
        )
        .unwrap();
        let err = if file == "bundle.toml" {
            BundleMeta::load(&path).unwrap_err().to_string()
        } else {
            AllocationMeta::load(&path).unwrap_err().to_string()
        };
        assert!(err.contains("newer"), "{err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
