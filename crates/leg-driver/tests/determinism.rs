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
use leg_driver::record::TickRecord;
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
