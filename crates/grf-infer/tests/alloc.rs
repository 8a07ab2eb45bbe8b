//! Zero heap allocations across 100,000 `update` calls (counting global allocator).

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use grf_infer::bench::demo_states;
use grf_infer::{GrfEstimator, JointState, TwoStageEstimator};

struct Counting;

thread_local! {
    /// Allocations of this thread while it counts (`Some`): per thread, since the test
    /// harness's threads and the other test allocate meanwhile (with a process-wide counter the
    /// other test's allocation could land in this one's window, about one run in forty).
    static ALLOCS: Cell<Option<usize>> = const { Cell::new(None) };
}

fn count() {
    // `try_with`: the allocator may run while a thread's locals are being torn down.
    let _ = ALLOCS.try_with(|c| c.set(c.get().map(|n| n + 1)));
}

/// This thread's allocations while `f` runs.
fn allocations_in<T>(f: impl FnOnce() -> T) -> (usize, T) {
    ALLOCS.with(|c| c.set(Some(0)));
    let out = f();
    let n = ALLOCS.with(|c| c.replace(None)).unwrap_or(0);
    (n, out)
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    let mut est = TwoStageEstimator::from_bytes(&common::paper_file()).unwrap();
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
