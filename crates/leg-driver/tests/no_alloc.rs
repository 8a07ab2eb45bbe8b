//! The loop thread does not allocate after start: a counting global allocator counts
//! allocations made by this test's thread while the simulated run goes.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

static COUNT: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if ARMED.with(|a| a.get()) {
            COUNT.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if ARMED.with(|a| a.get()) {
            COUNT.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Both model-based observers, as `observers = ["smo", "momentum"]` selects them.
fn observers(robot: &leg_model::Robot) -> leg_driver::estimators::EstimatorSet {
    leg_driver::estimators::build_estimators(
        robot,
        None,
        &["smo".into(), "momentum".into()],
        Some(&leg_observers::boxed),
    )
    .unwrap()
}

/// Run the started driver to its end on this thread, counting the allocations it makes.
fn run_counting<B: leg_driver::can::CanBus>(
    d: &mut leg_driver::driver::Driver<B>,
) -> (u64, leg_driver::driver::ExitReason) {
    ARMED.with(|a| a.set(true));
    let before = COUNT.load(Ordering::Relaxed);
    let exit = d.run();
    let after = COUNT.load(Ordering::Relaxed);
    ARMED.with(|a| a.set(false));
    (after - before, exit)
}

#[test]
fn the_loop_thread_allocates_nothing_after_start() {
    // The rapier simulator (it allocates on its own thread, which is not counted) and the
    // analytic plant both; fast and real time.
    for (fast, rapier) in [(true, true), (false, false)] {
        let mut cfg = common::sim_config("");
        // The watchdog is not under test here: the built-in sim config's 50 ms keeps an OS
        // stall of the simulator thread on a busy machine from ending the real-time run.
        cfg.file.watchdog.motor_timeout = leg_driver::units::Seconds::si(0.05);
        let robot = cfg.robot.clone();
        let (mut d, _sim, mut rx) = if rapier {
            let h0 = cfg.file.trajectory.h0.get();
            let plant = leg_driver::sim::LegSimPlant::new(&robot, h0, 1).unwrap();
            let (log, rx) = leg_driver::mcaplog::LogProducer::channel(1 << 16);
            let (mut d, sim) = leg_driver::app::prepare_sim_with(
                cfg,
                &leg_driver::app::RunOptions {
                    fast,
                    ..common::opts(1.0)
                },
                Box::new(plant),
                observers(&robot),
                Some(log),
            )
            .unwrap();
            d.start().unwrap();
            (d, sim, rx)
        } else {
            common::free_driver_with(cfg, 0.5, fast)
        };
        let (allocs, exit) = run_counting(&mut d);
        assert_eq!(allocs, 0, "allocations on the loop thread (fast={fast})");
        assert_eq!(
            exit,
            leg_driver::driver::ExitReason::Finished,
            "fast={fast}"
        );
        let n = common::drain(&mut rx).len();
        assert!(n > 500, "{n}");
    }
    // The RMD-X protocol's encoder and decoder on the same loop.
    let (mut d, _sim, mut rx) = common::free_driver_with(common::rmdx_sim_config(), 0.5, true);
    let (allocs, exit) = run_counting(&mut d);
    assert_eq!(allocs, 0, "allocations on the loop thread (rmdx_v3)");
    assert_eq!(exit, leg_driver::driver::ExitReason::Finished);
    assert!(common::drain(&mut rx).len() > 500);
}
