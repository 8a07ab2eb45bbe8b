//! A fast simulated run is a function of its configuration: on the logical clock the loop waits
//! for the simulated motors, and the simulator's ground truth is read as a sensor right after
//! the hardware read, so it belongs to the step whose replies the tick decoded (it was read
//! after the write before, and then raced the simulated motors' next step).

mod common;

use common::{drain, rmdx_sim_config, sim_config};
use leg_driver::app::prepare_sim_with;
use leg_driver::config::Config;
use leg_driver::driver::ExitReason;
use leg_driver::estimators::EstimatorSet;
use leg_driver::mcaplog::LogProducer;
use leg_driver::record::{Mode, TickRecord};
use leg_driver::sim::LegSimPlant;

fn run(cfg: Config) -> Vec<TickRecord> {
    let plant = LegSimPlant::new(&cfg.robot, cfg.file.trajectory.h0.get(), 1).unwrap();
    let (log, mut rx) = LogProducer::channel(1 << 14);
    let (mut d, _sim) = prepare_sim_with(
        cfg,
        &common::opts(0.5),
        Box::new(plant),
        EstimatorSet::empty(),
        Some(log),
    )
    .unwrap();
    d.start().unwrap();
    assert_eq!(d.run(), ExitReason::Finished);
    drain(&mut rx)
}

#[test]
fn fast_simulated_runs_repeat_exactly_with_the_truth_of_the_state_read() {
    for cfg in [sim_config(""), rmdx_sim_config()] {
        let a = run(cfg.clone());
        let b = run(cfg);
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.tick, y.tick);
            assert_eq!((x.q, x.dq, x.tau), (y.q, y.dq, y.tau), "tick {}", x.tick);
            assert_eq!(x.grf.to_bits(), y.grf.to_bits(), "tick {}", x.tick);
            assert_eq!(x.sim_grf.to_bits(), y.sim_grf.to_bits(), "tick {}", x.tick);
            assert_eq!(x.mode, y.mode);
        }
        // The built-in simulated load cell is ideal: it reads the truth of the same step.
        assert!(a.iter().skip(1).all(|r| r.grf == r.sim_grf));
    }
}

/// A driver over the in-thread simulator backend ([`SimBus`]) on the analytic plant.
fn in_thread(cfg: Config, duration: f64) -> Vec<TickRecord> {
    use leg_driver::hardware::can::CanHardware;
    use leg_driver::hardware::sim::SimBus;
    use leg_driver::sim::{FreeJoints, SimMotorsSetup, SimShared};
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;

    let (host, far, _control) = leg_driver::can::mock::mock_pair(256, 3);
    let clock = leg_driver::clock::Clock::logical();
    let shared = Arc::new(SimShared::default());
    let kind = cfg.file.motors.protocol;
    let q = leg_model::kinematics::inverse(&cfg.robot, cfg.file.trajectory.h0.get()).unwrap();
    let setup = SimMotorsSetup {
        bus: far,
        protocols: [kind.build(cfg.hip_ranges), kind.build(cfg.knee_ranges)],
        ids: [cfg.file.motors.hip.id, cfg.file.motors.knee.id],
        transmission: cfg.file.transmission,
        plant: Box::new(FreeJoints::new(q, cfg.period)),
        period: cfg.period,
        logical_clock: clock.shared(),
        realtime_priority: None,
        motor_torque: [0.0; 2],
    };
    let bus = SimBus::connect(host, setup, shared.clone());
    let (log, mut rx) = LogProducer::channel(1 << 14);
    let mut d = leg_driver::driver::Driver::new(leg_driver::driver::DriverParts {
        hardware: CanHardware::new(
            bus,
            [kind.build(cfg.hip_ranges), kind.build(cfg.knee_ranges)],
            &cfg,
            &clock,
        ),
        trajectory: leg_driver::app::build_trajectory(
            &cfg,
            common::opts(duration).trajectory,
            duration,
        )
        .into(),
        duration,
        estimators: EstimatorSet::empty(),
        sensors: leg_driver::sensors::Sensors {
            loadcell: Some(shared.loadcell.clone()),
            truth: Some(shared.truth.clone()),
        },
        log: Some(log),
        clock,
        stop: Arc::new(AtomicBool::new(false)),
        config: cfg,
    });
    d.start().unwrap();
    assert_eq!(d.run(), ExitReason::Finished);
    drain(&mut rx)
}

#[test]
fn the_in_thread_simulator_backend_gives_the_threaded_simulator_s_run() {
    for cfg in [sim_config(""), rmdx_sim_config()] {
        let (mut d, _sim, mut rx) = common::free_driver(cfg.clone(), 0.5);
        assert_eq!(d.run(), ExitReason::Finished);
        let threaded = drain(&mut rx);
        let direct = in_thread(cfg, 0.5);
        assert_eq!(threaded.len(), direct.len());
        for (x, y) in threaded.iter().zip(&direct) {
            assert_eq!((x.tick, x.mode), (y.tick, y.mode));
            if x.mode == Mode::Off {
                // Disable expects no reply: the threaded motors' echo may come a tick later.
                continue;
            }
            assert_eq!((x.q, x.dq, x.tau), (y.q, y.dq, y.tau), "tick {}", x.tick);
            assert_eq!(x.replies, y.replies, "tick {}", x.tick);
            assert_eq!(x.faults, y.faults, "tick {}", x.tick);
        }
    }
}
