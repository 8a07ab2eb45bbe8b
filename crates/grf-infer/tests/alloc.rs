//! Zero heap allocations across 100,000 `update` calls (counting global allocator).

mod common;

use grf_infer::alloc_probe::{CountingAllocator, allocations_in};
use grf_infer::bench::demo_states;
use grf_infer::{
    Activation, BridgeFeatures, BridgeNet, GrfEstimator, JointState, Mlp, TwoStageEstimator,
};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn counter_sees_allocations() {
    let (allocs, v) = allocations_in(|| std::hint::black_box(vec![1u64, 2, 3]));
    assert_eq!(v.len(), 3);
    assert!(
        allocs > 0,
        "the counting allocator must see a Vec allocation"
    );
}

#[test]
fn no_allocation_in_100k_updates() {
    let est = TwoStageEstimator::from_bytes(&common::paper_file()).unwrap();
    no_allocation_in(est);
}

#[test]
fn no_allocation_in_100k_updates_with_an_ensemble_bridge_in_lanes() {
    let mut est = TwoStageEstimator::from_bytes(&common::paper_file()).unwrap();
    // The default bridge's shape: 8 members of 6 x 8 plus the skip's pair, 40 x 5 ms.
    let mlp = Mlp::random_ensemble(40, 8, &[8; 6], 2, Activation::Swish, 3).unwrap();
    if grf_infer::Isa::Avx2Fma.supported() {
        assert_eq!(mlp.lane_members(), 8);
    }
    let features = BridgeFeatures {
        count: 40,
        step: 5,
        period_ms: 1,
    };
    let mut bridge = BridgeNet::new(mlp, features);
    // With the thermal drift correction of the default recipe: its state is one f64.
    bridge.drift = Some(grf_infer::ThermalDrift::new(30.0, 42.0, -0.06, -1.0, 42.0, 1).unwrap());
    est.set_bridge(Some(bridge)).unwrap();
    no_allocation_in(est);
}

fn no_allocation_in(mut est: TwoStageEstimator) {
    let mut states = demo_states(1000);
    // Exercise the bad-input path too.
    states[500].q[0] = f64::NAN;
    states[700].tau[1] = f64::INFINITY;
    states[701] = JointState {
        q: [1e30, 1e30],
        dq: [1e30, -1e30],
        tau: [1e30, 1e30],
    };
    let mut valid = 0usize;
    let mut sum = 0.0f64;
    let (allocs, ()) = allocations_in(|| {
        for i in 0..100_000 {
            let e = est.update(&states[i % states.len()]);
            if e.valid {
                valid += 1;
                sum += e.bridged;
            }
            if i == 50_000 {
                est.reset();
            }
        }
    });
    assert_eq!(allocs, 0, "update allocated {allocs} times");
    assert!(valid > 99_000, "valid estimates: {valid}");
    assert!(sum.is_finite());
}
