//! The loop against simulated motors on the mock bus, with fault injection: every fault has a
//! defined outcome, is recorded in the log, and never panics.

mod common;

use std::sync::atomic::Ordering;

use common::{drain, free_driver, inject_frame_faults, sim_config};
use leg_driver::can::mock::Faults;
use leg_driver::driver::ExitReason;
use leg_driver::record::{Mode, fault};

#[test]
fn clean_run_tracks_the_trajectory_and_finishes() {
    let (mut d, _sim, mut rx) = free_driver(sim_config(""), 1.0);
    let exit = d.run();
    assert_eq!(exit, ExitReason::Finished);
    let recs = drain(&mut rx);
    let running: Vec<_> = recs.iter().filter(|r| r.mode == Mode::Running).collect();
    assert!(running.len() >= 990, "{}", running.len());
    // Tracking: the free joints follow the reference closely after homing.
    let worst = running
        .iter()
        .skip(200)
        .map(|r| (r.q[0] - r.q_d[0]).abs().max((r.q[1] - r.q_d[1]).abs()))
        .fold(0.0, f64::max);
    assert!(worst < 0.05, "tracking error {worst}");
    assert!(running.iter().all(|r| r.faults & fault::LATCHING == 0));
    assert!(running.iter().all(|r| r.replies == [1, 1]));
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
    assert_eq!(d.stats().dropped, 0);
}

#[test]
fn silent_motor_trips_the_watchdog_then_damping_then_off() {
    let (mut d, sim, mut rx) = free_driver(sim_config(""), 5.0);
    assert!(d.run_ticks(400).is_none());
    sim.control.b_to_a.silent.store(true, Ordering::Relaxed);
    let exit = d.run();
    let recs = drain(&mut rx);
    match exit {
        ExitReason::Fault(bits) => assert!(bits & (fault::HIP_TIMEOUT | fault::KNEE_TIMEOUT) != 0),
        other => panic!("{other:?}"),
    }
    let first_timeout = recs
        .iter()
        .position(|r| r.faults & fault::HIP_TIMEOUT != 0)
        .unwrap();
    // Default watchdog 5 ms: within 5..=7 ticks of the last reply.
    assert!((400..=408).contains(&first_timeout), "{first_timeout}");
    assert_eq!(recs[first_timeout].mode, Mode::Damping);
    // Damping for the grace period (500 ms), then off.
    let off = recs.iter().position(|r| r.mode == Mode::Off).unwrap();
    assert!(
        (off - first_timeout) as i64 - 500 <= 2,
        "{}",
        off - first_timeout
    );
}

#[test]
fn dropped_delayed_duplicated_and_corrupted_frames_are_survived_and_logged() {
    let (mut d, sim, mut rx) = free_driver(sim_config(""), 2.0);
    inject_frame_faults(&sim.control, true);
    // Delayed replies, shorter than the watchdog: 2 % held back by 1.5 ms.
    sim.control.b_to_a.delay_us.store(1500, Ordering::Relaxed);
    Faults::set(&sim.control.b_to_a.delay_ppm, 0.02);
    let exit = d.run();
    let recs = drain(&mut rx);
    // Occasional single losses never reach the 5 ms watchdog: the run finishes.
    assert_eq!(exit, ExitReason::Finished, "{:?}", d.stats().report());
    let c = &sim.control.b_to_a;
    for (what, n) in [
        ("delayed", &c.delayed),
        ("duplicated", &c.duplicated),
        ("corrupted", &c.corrupted),
    ] {
        assert!(n.load(Ordering::Relaxed) > 10, "{what} injected");
    }
    let any = |bit: u32| recs.iter().any(|r| r.faults & bit != 0);
    assert!(any(fault::EXTRA_REPLY), "duplicates recorded");
    assert!(any(fault::WRONG_ID), "wrong ids recorded");
    assert!(any(fault::BAD_FRAME), "truncated frames recorded");
    assert!(any(fault::CAN_ERROR_FRAME), "error frames recorded");
    assert!(
        recs.iter().any(|r| r.replies[0] == 0 || r.replies[1] == 0),
        "drops seen"
    );
    assert!(
        recs.iter()
            .all(|r| r.tau.iter().all(|t| t.abs() <= 13.0 + 1e-9))
    );
}

#[test]
fn replies_delayed_beyond_the_watchdog_time_stop_the_motors() {
    // Real time: replies that arrive late leave the motors unheard for longer than the watchdog.
    // A 30 ms watchdog and 100 ms delays keep OS stalls of a busy test machine out of it.
    let mut cfg = sim_config("");
    cfg.file.watchdog.motor_timeout = leg_driver::units::Seconds::si(0.03);
    let (mut d, sim, mut rx) = common::free_driver_with(cfg, 3.0, false);
    assert!(d.run_ticks(300).is_none());
    sim.control
        .b_to_a
        .delay_us
        .store(100_000, Ordering::Relaxed);
    Faults::set(&sim.control.b_to_a.delay_ppm, 1.0);
    let exit = d.run();
    assert!(
        matches!(exit, ExitReason::Fault(b) if b & (fault::HIP_TIMEOUT | fault::KNEE_TIMEOUT) != 0)
    );
    let recs = drain(&mut rx);
    assert!(recs.iter().any(|r| r.mode == Mode::Damping));
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
}

#[test]
fn bus_off_is_recorded_and_ends_in_a_safe_stop() {
    let (mut d, sim, mut rx) = free_driver(sim_config(""), 3.0);
    assert!(d.run_ticks(300).is_none());
    sim.control.shared.bus_off.store(true, Ordering::Relaxed);
    assert!(d.run_ticks(20).is_none());
    sim.control.shared.bus_off.store(false, Ordering::Relaxed);
    let exit = d.run();
    match exit {
        ExitReason::Fault(bits) => assert!(bits & fault::BUS_OFF != 0, "{bits:#x}"),
        other => panic!("{other:?}"),
    }
    let recs = drain(&mut rx);
    assert!(recs.iter().any(|r| r.faults & fault::BUS_OFF != 0));
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
}

#[test]
fn motor_fault_code_latches_damping() {
    let (mut d, sim, mut rx) = free_driver(sim_config(""), 3.0);
    assert!(d.run_ticks(300).is_none());
    sim.shared.inject_fault[1].store(true, Ordering::Relaxed);
    let exit = d.run();
    assert!(matches!(exit, ExitReason::Fault(b) if b & fault::MOTOR_FAULT != 0));
    let recs = drain(&mut rx);
    let i = recs
        .iter()
        .position(|r| r.faults & fault::MOTOR_FAULT != 0)
        .unwrap();
    assert!(i <= 302, "{i}");
    assert_eq!(recs[i].mode, Mode::Damping);
}

#[test]
fn nan_load_cell_is_flagged_not_fatal_and_stale_can_be_made_fatal() {
    let (mut d, sim, mut rx) = free_driver(sim_config(""), 1.0);
    assert!(d.run_ticks(300).is_none());
    sim.shared.inject_nan.store(true, Ordering::Relaxed);
    let exit = d.run();
    assert_eq!(exit, ExitReason::Finished);
    let recs = drain(&mut rx);
    let late: Vec<_> = recs
        .iter()
        .skip(310)
        .filter(|r| r.mode == Mode::Running)
        .collect();
    assert!(!late.is_empty());
    assert!(
        late.iter()
            .all(|r| r.grf.is_nan() && r.faults & fault::LOADCELL_STALE != 0)
    );

    let cfg = sim_config("");
    let mut cfg = cfg;
    cfg.file.watchdog.on_stale_loadcell = leg_driver::config::StaleAction::Damp;
    let (mut d, sim, _rx) = free_driver(cfg, 1.0);
    assert!(d.run_ticks(300).is_none());
    sim.shared.inject_nan.store(true, Ordering::Relaxed);
    assert!(matches!(d.run(), ExitReason::Fault(b) if b & fault::LOADCELL_STALE != 0));
}

#[test]
fn stop_request_damps_then_switches_off() {
    let (mut d, _sim, mut rx) = free_driver(sim_config(""), 5.0);
    assert!(d.run_ticks(500).is_none());
    d.request_stop();
    let exit = d.run();
    assert_eq!(exit, ExitReason::Stopped);
    let recs = drain(&mut rx);
    assert!(recs.len() < 1200);
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
}
