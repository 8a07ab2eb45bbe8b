//! The emulator's bridge: a driver on one end of a bus, `emulate_on` with the simulated motors
//! on the other, the loop homes, runs and switches off over it (the vcan form is in `cli.rs`).

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use common::{drain, sim_config};
use leg_driver::app::{AnyBus, TrajectoryKind, build_trajectory};
use leg_driver::can::mock::mock_pair;
use leg_driver::clock::Clock;
use leg_driver::driver::{Driver, DriverParts, ExitReason};
use leg_driver::estimators::EstimatorSet;
use leg_driver::hardware::can::CanHardware;
use leg_driver::mcaplog::LogProducer;
use leg_driver::record::{Mode, fault};
use leg_driver::sensors::Sensors;

#[test]
fn a_driver_runs_against_the_emulated_motors_over_a_bus() {
    let mut cfg = sim_config("");
    // Real time on a shared machine: keep OS stalls out of the watchdog.
    cfg.file.watchdog.motor_timeout = leg_driver::units::Seconds::si(0.05);
    let (host, outer, _c) = mock_pair(256, 3);
    host.bind_current_thread();
    let stop = Arc::new(AtomicBool::new(false));
    let emu = {
        let (cfg, stop) = (cfg.clone(), stop.clone());
        std::thread::spawn(move || {
            outer.bind_current_thread();
            leg_driver::emulate::emulate_on(&cfg, outer, "mock", &stop)
        })
    };
    let kind = cfg.file.motors.protocol;
    let (log, mut rx) = LogProducer::channel(1 << 16);
    let clock = Clock::Real;
    let parts = DriverParts {
        hardware: CanHardware::new(
            AnyBus::Mock(host),
            [kind.build(cfg.hip_ranges), kind.build(cfg.knee_ranges)],
            &cfg,
            &clock,
        ),
        trajectory: build_trajectory(&cfg, TrajectoryKind::Sine, 1.0).into(),
        duration: 1.0,
        estimators: EstimatorSet::empty(),
        sensors: Sensors::none(),
        log: Some(log),
        clock,
        stop: Arc::new(AtomicBool::new(false)),
        config: cfg,
    };
    let mut d = Driver::new(parts);
    d.start()
        .expect("the emulated motors answer the enable request");
    let exit = d.run();
    stop.store(true, Ordering::Relaxed);
    let st = emu.join().unwrap().unwrap();
    assert_eq!(exit, ExitReason::Finished, "{}", d.stats().report());
    let recs = drain(&mut rx);
    // Real time: a loaded machine makes the loop skip ticks it missed (deadline misses).
    let running = recs.iter().filter(|r| r.mode == Mode::Running).count();
    assert!(running >= 500, "{running}");
    assert!(recs.iter().all(|r| r.faults & fault::LATCHING == 0));
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
    assert!(st.to_motors >= 2 * recs.len() as u64, "{st:?}");
    assert!(st.to_bus >= st.to_motors - 10, "{st:?}");
    assert!(st.steps as usize >= recs.len() - 10, "{st:?}");
}
