//! The loop thread does not allocate after start: a counting global allocator counts
//! allocations made by this test's thread while the simulated run goes.

mod common;

use grf_infer::alloc_probe::{CountingAllocator, allocations_in};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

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
fn run_counting<H: leg_driver::hardware::HardwareInterface>(
    d: &mut leg_driver::driver::Driver<H>,
) -> (u64, leg_driver::driver::ExitReason) {
    let (n, exit) = allocations_in(|| d.run());
    (n as u64, exit)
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
