//! Zero heap allocations across 100,000 observer updates (counting global allocator), bad
//! inputs and a reset included.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use grf_infer::bench::demo_states;
use grf_infer::{GrfEstimator, JointState};
use leg_model::Robot;
use leg_observers::Observer;

struct Counting;

thread_local! {
    /// Allocations of this thread while it counts (`Some`): per thread, since the test
    /// harness's main thread and the other tests allocate meanwhile (a process-wide counter
    /// made this test fail about one run in six).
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
