//! Shared helpers of the integration tests (included with `mod common;`).
#![allow(dead_code)]

pub mod child;

use leg_driver::app::{AnyBus, RunOptions, SimHandle, TrajectoryKind, prepare_sim_with};
use leg_driver::can::mock::{Faults, MockControl};
use leg_driver::config::Config;
use leg_driver::driver::Driver;
use leg_driver::estimators::EstimatorSet;
use leg_driver::hardware::can::CanHardware;
use leg_driver::mcaplog::LogProducer;
use leg_driver::record::TickRecord;
use leg_driver::sim::FreeJoints;

pub fn opts(duration: f64) -> RunOptions {
    RunOptions {
        config: None,
        sim: true,
        fast: true,
        trajectory: TrajectoryKind::Sine,
        lifted: false,
        duration,
        log: None,
        overwrite: false,
        model: None,
        effects: vec![],
        no_realtime: true,
        observers: vec![],
        stop_socket: None,
    }
}

pub fn sim_config(extra: &str) -> Config {
    let text = format!("{}\n{}", leg_driver::config::SIM_CONFIG, extra);
    let mut c = Config::from_str(&text, "test", None).unwrap();
    c.file.homing.time = leg_driver::units::Seconds::si(0.2);
    c.file.homing.settle = leg_driver::units::Seconds::si(0.1);
    // The robot default, which the watchdog tests check.
    c.file.watchdog.motor_timeout = leg_driver::units::Seconds::si(0.005);
    c
}

/// The built-in simulation config with both motors RMD-X10 1:7 V3 on `protocol = "rmdx_v3"`.
pub fn rmdx_text() -> String {
    let t = leg_driver::config::SIM_CONFIG
        .replace("protocol = \"mit\"", "protocol = \"rmdx_v3\"")
        .replace("model = \"seed\"", "model = \"rmd_x10_v3_7\"");
    assert!(t.contains("protocol = \"rmdx_v3\""));
    assert_eq!(t.matches("model = \"rmd_x10_v3_7\"").count(), 2);
    t
}

/// As [`sim_config`] with both motors on `rmdx_v3` (see [`rmdx_text`]).
pub fn rmdx_sim_config() -> Config {
    let mut c = Config::from_str(&rmdx_text(), "rmdx test", None).unwrap();
    c.file.homing.time = leg_driver::units::Seconds::si(0.2);
    c.file.homing.settle = leg_driver::units::Seconds::si(0.1);
    c.file.watchdog.motor_timeout = leg_driver::units::Seconds::si(0.005);
    c
}

/// A fast simulated driver on the analytic plant, with an in-memory log.
pub fn free_driver(
    cfg: Config,
    duration: f64,
) -> (
    Driver<CanHardware<AnyBus>>,
    SimHandle,
    rtrb::Consumer<TickRecord>,
) {
    free_driver_with(cfg, duration, true)
}

/// As [`free_driver`], real time when `fast` is false.
pub fn free_driver_with(
    cfg: Config,
    duration: f64,
    fast: bool,
) -> (
    Driver<CanHardware<AnyBus>>,
    SimHandle,
    rtrb::Consumer<TickRecord>,
) {
    let h0 = cfg.file.trajectory.h0.get();
    let q = leg_model::kinematics::inverse(&cfg.robot, h0).unwrap();
    let plant = FreeJoints::new(q, cfg.period);
    let (log, rx) = LogProducer::channel(1 << 16);
    let (mut d, sim) = prepare_sim_with(
        cfg,
        &RunOptions {
            fast,
            ..opts(duration)
        },
        Box::new(plant),
        EstimatorSet::empty(),
        Some(log),
    )
    .unwrap();
    d.start().unwrap();
    (d, sim, rx)
}

pub fn drain(rx: &mut rtrb::Consumer<TickRecord>) -> Vec<TickRecord> {
    let mut v = Vec::new();
    while let Ok(r) = rx.pop() {
        v.push(r);
    }
    v
}

/// Occasional bus faults in both directions: dropped, duplicated, corrupted, misaddressed and
/// truncated replies (plus error frames when `error_frames`), dropped and corrupted commands.
pub fn inject_frame_faults(c: &MockControl, error_frames: bool) {
    Faults::set(&c.b_to_a.drop_ppm, 0.05);
    Faults::set(&c.b_to_a.duplicate_ppm, 0.05);
    Faults::set(&c.b_to_a.corrupt_ppm, 0.05);
    Faults::set(&c.b_to_a.wrong_id_ppm, 0.02);
    Faults::set(&c.b_to_a.truncate_ppm, 0.02);
    if error_frames {
        Faults::set(&c.b_to_a.error_frame_ppm, 0.02);
    }
    Faults::set(&c.a_to_b.drop_ppm, 0.02);
    Faults::set(&c.a_to_b.corrupt_ppm, 0.02);
}
