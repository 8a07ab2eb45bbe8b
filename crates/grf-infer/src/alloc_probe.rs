//! Counting allocations on one thread: the check behind "no allocation in the 1 kHz loop".
//!
//! A test or bench binary installs [`CountingAllocator`] as its global allocator and wraps the
//! code under test in [`allocations_in`]. Only the calling thread's allocations count, so the
//! test harness's own threads and other tests running alongside cannot land in the window.
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: grf_infer::alloc_probe::CountingAllocator =
//!     grf_infer::alloc_probe::CountingAllocator;
//!
//! let (allocs, ()) = grf_infer::alloc_probe::allocations_in(|| { /* 100k updates */ });
//! assert_eq!(allocs, 0);
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    /// This thread's allocations while it counts (`Some`), `None` otherwise.
    static ALLOCS: Cell<Option<usize>> = const { Cell::new(None) };
}

fn count() {
    // `try_with`: the allocator may run while a thread's locals are being torn down.
    let _ = ALLOCS.try_with(|c| c.set(c.get().map(|n| n + 1)));
}

/// The system allocator, counting the allocations (and reallocations) of threads inside
/// [`allocations_in`].
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAllocator;

// SAFETY: forwards every call to the system allocator; only counts.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as ours.
        unsafe { System.alloc_zeroed(layout) }
    }
}

/// Run `f` on this thread and return how many allocations it made (0 unless the binary's
/// global allocator is a [`CountingAllocator`]) with its result.
pub fn allocations_in<T>(f: impl FnOnce() -> T) -> (usize, T) {
    ALLOCS.with(|c| c.set(Some(0)));
    let out = f();
    let n = ALLOCS.with(|c| c.replace(None)).unwrap_or(0);
    (n, out)
}
