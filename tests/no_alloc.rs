//! The allocation fast paths allocate nothing per call once built: a
//! counting global allocator watches this test binary.

mod common;

use wrenchpilot::Wrench;
use wrenchpilot::allocation::{
    ActiveSetExpert, AllocationProblem, Allocator, MinNormAllocator, PinvAllocator, WrenchBox,
};
use wrenchpilot::policy::{AllocationKind, NetAllocator};
use wrenchpilot_testutil::{CountingAllocator, allocations};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn allocators_do_not_allocate_per_call() {
    for name in ["quad_x", "hex_x_tilt10", "hex_random"] {
        let p = AllocationProblem::from_airframe(&common::shipped(name));
        let b = WrenchBox::of(&p).unwrap();
        let wrenches: Vec<Wrench> = (0..500)
            .map(|k| {
                let c: [f64; 6] =
                    std::array::from_fn(|j| ((k * 7 + j * 13) % 41) as f64 / 20.0 - 1.0);
                b.to_wrench(&c)
            })
            .collect();
        let mut allocators: Vec<Box<dyn Allocator>> = vec![
            Box::new(ActiveSetExpert::new(p.clone()).unwrap()),
            Box::new(MinNormAllocator::new(p.clone())),
            Box::new(PinvAllocator::new(p.clone())),
        ];
        let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models")
            .join(name);
        for kind in [AllocationKind::Unconstrained, AllocationKind::Constrained] {
            let net = NetAllocator::load(&models, kind, &common::shipped(name)).unwrap();
            allocators.push(Box::new(net));
        }
        let mut u = vec![0.0; p.rotor_count()];
        for alloc in allocators.iter_mut() {
            alloc.allocate_into(&wrenches[0], &mut u).unwrap();
            let before = allocations();
            for w in &wrenches {
                alloc.allocate_into(w, &mut u).unwrap();
            }
            let after = allocations();
            assert_eq!(
                after,
                before,
                "{name}: {} allocated {} times in 500 calls",
                alloc.method(),
                after - before
            );
        }
    }
}
