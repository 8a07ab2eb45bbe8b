//! Zero heap allocations across 100,000 observer updates (counting global allocator), bad
//! inputs and a reset included.

use grf_infer::alloc_probe::{CountingAllocator, allocations_in};
use grf_infer::bench::demo_states;
use grf_infer::{GrfEstimator, JointState};
use leg_model::Robot;
use leg_observers::Observer;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn no_allocation_in_100k_updates() {
    let robot = Robot::seed();
    let mut states = demo_states(1000);
    states[500].q[0] = f64::NAN;
    states[700].tau[1] = f64::INFINITY;
    states[701] = JointState {
        q: [1e30, 1e30],
        dq: [1e30, -1e30],
        tau: [1e30, 1e30],
    };
    for kind in ["smo", "momentum"] {
        let mut obs = Observer::new(kind, &robot, &[]).unwrap();
        let mut valid = 0usize;
        let (allocs, ()) = allocations_in(|| {
            for i in 0..100_000 {
                let e = obs.update(&states[i % states.len()]);
                valid += usize::from(e.valid);
                if i == 50_000 {
                    obs.reset();
                }
            }
        });
        assert_eq!(allocs, 0, "{kind}: allocations in update");
        assert!(valid > 90_000, "{kind}: only {valid} valid");
    }
}

#[test]
fn counter_sees_this_threads_allocations() {
    let (allocs, v) = allocations_in(|| std::hint::black_box(vec![1u64, 2, 3]));
    assert_eq!(v.len(), 3);
    assert!(allocs > 0, "the counting allocator missed an allocation");
}
