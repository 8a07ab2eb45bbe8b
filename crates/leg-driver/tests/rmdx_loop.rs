//! The 1 kHz loop end to end with both motors on `protocol = "rmdx_v3"` (MyActuator RMD-X, V3
//! driver, torque command 0xA1): the simulated motors decode the same bytes and answer from
//! 0x240 + id, the driver routes and decodes the replies, homes, runs and switches off.

mod common;

use std::process::Command;
use std::sync::atomic::Ordering;

use common::{drain, free_driver, inject_frame_faults, rmdx_sim_config as rmdx_config, rmdx_text};
use leg_driver::app::prepare_sim_with;
use leg_driver::driver::ExitReason;
use leg_driver::estimators::EstimatorSet;
use leg_driver::mcaplog::LogProducer;
use leg_driver::record::{Mode, fault};
use leg_driver::sim::LegSimPlant;

#[test]
fn rmdx_run_on_free_joints_tracks_and_finishes_without_faults() {
    let cfg = rmdx_config();
    assert_eq!(cfg.file.motors.protocol.name(), "rmdx_v3");
    let (mut d, sim, mut rx) = free_driver(cfg, 1.0);
    let exit = d.run();
    assert_eq!(exit, ExitReason::Finished, "{:?}", d.stats().report());
    let recs = drain(&mut rx);
    let running: Vec<_> = recs.iter().filter(|r| r.mode == Mode::Running).collect();
    assert!(running.len() >= 990, "{}", running.len());
    assert!(running.iter().all(|r| r.faults & fault::LATCHING == 0));
    assert!(
        recs.iter()
            .all(|r| r.faults & (fault::BAD_FRAME | fault::WRONG_ID | fault::IMPLAUSIBLE) == 0),
        "every frame decoded"
    );
    assert!(running.iter().all(|r| r.replies == [1, 1]));
    // The 0x92 angle (0.01 deg) replaces the reply's whole degrees (17.5 mrad).
    let worst = running
        .iter()
        .skip(200)
        .map(|r| (r.q[0] - r.q_d[0]).abs().max((r.q[1] - r.q_d[1]).abs()))
        .fold(0.0, f64::max);
    assert!(worst < 0.05, "tracking error {worst}");
    // Positions are multiples of 0.01 deg of the motor output, and not all whole degrees.
    let lsb = 0.01 * std::f64::consts::PI / 180.0;
    let mut fractional = 0;
    for r in running.iter().skip(100) {
        for m in [r.q[0], r.q[0] + r.q[1]] {
            assert!(((m / lsb) - (m / lsb).round()).abs() < 1e-6, "{m}");
            if ((m / lsb).round() as i64) % 100 != 0 {
                fractional += 1;
            }
        }
    }
    assert!(fractional > running.len(), "{fractional} fine angles");
    // The currents went through: the motors were driven (the simulated plant moved).
    assert!(running.iter().any(|r| r.motor_torque[0].abs() > 0.05));
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
    assert_eq!(sim.shared.bad_frames.load(Ordering::Relaxed), 0);
    assert_eq!(d.stats().dropped, 0);
}

#[test]
fn rmdx_run_on_the_leg_simulator_reaches_running_without_faults() {
    let cfg = rmdx_config();
    let robot = cfg.robot.clone();
    let plant = LegSimPlant::new(&robot, cfg.file.trajectory.h0.get(), 1).unwrap();
    let (log, mut rx) = LogProducer::channel(1 << 16);
    let (mut d, sim) = prepare_sim_with(
        cfg,
        &common::opts(1.0),
        Box::new(plant),
        EstimatorSet::empty(),
        Some(log),
    )
    .unwrap();
    d.start().unwrap();
    let exit = d.run();
    assert_eq!(exit, ExitReason::Finished, "{:?}", d.stats().report());
    let recs = drain(&mut rx);
    let running: Vec<_> = recs.iter().filter(|r| r.mode == Mode::Running).collect();
    assert!(running.len() >= 990, "{}", running.len());
    assert!(recs.iter().all(|r| r.faults & fault::LATCHING == 0));
    // Standing on the ground: the simulated load cell sees the robot's weight.
    let mean = running.iter().map(|r| r.grf).sum::<f64>() / running.len() as f64;
    assert!(
        (mean - robot.weight()).abs() < 0.1 * robot.weight(),
        "mean grf {mean} N, weight {} N",
        robot.weight()
    );
    assert_eq!(sim.shared.bad_frames.load(Ordering::Relaxed), 0);
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
}

#[test]
fn rmdx_error_flags_read_with_0x9a_latch_a_motor_fault() {
    let (mut d, sim, mut rx) = free_driver(rmdx_config(), 5.0);
    assert!(d.run_ticks(400).is_none());
    let recs = drain(&mut rx);
    assert!(recs.iter().all(|r| r.faults & fault::MOTOR_FAULT == 0));
    // The knee motor reports an error flag from now on (in its 0x9A reply only).
    sim.shared.inject_fault[1].store(true, Ordering::Relaxed);
    let exit = d.run();
    assert!(
        matches!(exit, ExitReason::Fault(b) if b & fault::MOTOR_FAULT != 0),
        "{exit:?}"
    );
    let recs = drain(&mut rx);
    let first = recs
        .iter()
        .position(|r| r.faults & fault::MOTOR_FAULT != 0)
        .expect("motor fault recorded");
    // Read every ERROR_POLL_TICKS ticks and confirmed by a second read on the next tick.
    assert!(
        first as u64 <= leg_driver::protocol::rmdx::ERROR_POLL_TICKS + 3,
        "{first}"
    );
    assert_eq!(recs[first].mode, Mode::Damping);
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
}

#[test]
fn rmdx_silent_motor_is_damped_on_the_host_then_switched_off() {
    let (mut d, sim, mut rx) = free_driver(rmdx_config(), 5.0);
    assert!(d.run_ticks(400).is_none());
    sim.control.b_to_a.silent.store(true, Ordering::Relaxed);
    let exit = d.run();
    assert!(
        matches!(exit, ExitReason::Fault(b) if b & (fault::HIP_TIMEOUT | fault::KNEE_TIMEOUT) != 0),
        "{exit:?}"
    );
    let recs = drain(&mut rx);
    let damping: Vec<_> = recs.iter().filter(|r| r.mode == Mode::Damping).collect();
    assert!(damping.len() >= 450, "{}", damping.len());
    // Both motors are silent: the host sends no damping torque to a motor it cannot hear.
    assert!(
        damping
            .iter()
            .skip(2)
            .all(|r| r.tau.iter().all(|t| *t == 0.0))
    );
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
}

#[test]
fn rmdx_stop_request_damps_on_the_host() {
    let (mut d, _sim, mut rx) = free_driver(rmdx_config(), 5.0);
    assert!(d.run_ticks(600).is_none());
    d.request_stop();
    assert_eq!(d.run(), ExitReason::Stopped);
    let recs = drain(&mut rx);
    let damping: Vec<_> = recs.iter().filter(|r| r.mode == Mode::Damping).collect();
    assert!(!damping.is_empty());
    // tau = -kd v from the replies (joint torques of the motor law), within the limits.
    assert!(damping.iter().any(|r| r.tau.iter().any(|t| *t != 0.0)));
    assert!(
        damping
            .iter()
            .all(|r| r.tau.iter().all(|t| t.abs() <= 13.0 + 1e-9))
    );
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
}

#[test]
fn binary_runs_the_rmdx_config_fast() {
    let tmp = tempfile::Builder::new()
        .prefix("leg-driver-rmdx-")
        .tempdir()
        .unwrap();
    let dir = tmp.path().to_path_buf();
    let cfg = dir.join("rmdx.toml");
    std::fs::write(&cfg, rmdx_text()).unwrap();
    let log = dir.join("rmdx.mcap");
    let _ = std::fs::remove_file(&log);
    let out = Command::new(env!("CARGO_BIN_EXE_leg-driver"))
        .args(["run", "--sim", "--fast", "--duration", "1", "--config"])
        .arg(&cfg)
        .arg("--log")
        .arg(&log)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("deadline misses"), "{stdout}");
    let c = leg_driver::mcaplog::read_log(&log).unwrap();
    assert!(c.complete);
    let running = c.ticks.iter().filter(|r| r.mode == Mode::Running).count();
    assert!(running >= 990, "{running}");
    assert!(c.ticks.iter().all(|r| r.faults & fault::LATCHING == 0));

    // Motor-side PD is refused at start, naming the field.
    let bad = dir.join("rmdx_motor_pd.toml");
    std::fs::write(
        &bad,
        rmdx_text().replace("control = \"host_pd\"", "control = \"motor_pd\""),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_leg-driver"))
        .args(["run", "--sim", "--fast", "--duration", "1", "--config"])
        .arg(&bad)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("motors.control"), "{stderr}");
}

#[test]
fn rmdx_dropped_duplicated_corrupted_and_misaddressed_frames_are_survived() {
    let (mut d, sim, mut rx) = free_driver(rmdx_config(), 2.0);
    inject_frame_faults(&sim.control, false);
    let exit = d.run();
    let recs = drain(&mut rx);
    assert_eq!(exit, ExitReason::Finished, "{:?}", d.stats().report());
    let any = |bit: u32| recs.iter().any(|r| r.faults & bit != 0);
    assert!(any(fault::EXTRA_REPLY), "duplicates recorded");
    assert!(any(fault::WRONG_ID), "wrong ids recorded");
    assert!(
        any(fault::BAD_FRAME),
        "truncated frames and bad command bytes recorded"
    );
    assert!(
        recs.iter()
            .all(|r| r.tau.iter().all(|t| t.abs() <= 13.0 + 1e-9))
    );
    // Corrupted commands reach the simulated motors as undecodable or misaddressed frames.
    assert!(sim.shared.bad_frames.load(Ordering::Relaxed) > 0);
}
