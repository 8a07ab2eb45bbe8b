//! The driver checked on the wire: the simulated motors decode every frame as a motor does and
//! record the joint torques their law applies; these tests hold those against the joint limits
//! in host-side and motor-side PD, with built-in and custom motor models, and drive joints past
//! their position and velocity limits and feed NaN state, each ending latched in damping.

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use common::{drain, free_driver, sim_config};
use leg_driver::can::CanFrame;
use leg_driver::can::mock::mock_pair;
use leg_driver::clock::Clock;
use leg_driver::config::Config;
use leg_driver::driver::{Driver, DriverParts, ExitReason};
use leg_driver::estimators::EstimatorSet;
use leg_driver::hardware::can::CanHardware;
use leg_driver::mcaplog::LogProducer;
use leg_driver::protocol::mit::MitProtocol;
use leg_driver::protocol::{
    DecodeError, MotorCommand, MotorProtocol, MotorRanges, MotorReply, Special,
};
use leg_driver::record::{Mode, TickRecord, fault};
use leg_driver::sensors::Sensors;
use leg_driver::sim::{FreeJoints, SimMotorsSetup, SimShared, spawn_sim_motors};
use leg_driver::units::{Metres, Radians};

const LIMIT: f64 = 13.0;

/// Wait (with a deadline) until both simulated motors report `enabled`.
fn motors_enabled_become(shared: &SimShared, enabled: bool) {
    let end = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while shared
        .enabled
        .iter()
        .any(|e| e.load(Ordering::Relaxed) != enabled)
    {
        assert!(
            std::time::Instant::now() < end,
            "the simulated motors never became enabled = {enabled}"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// The largest joint torque the motors applied stays within the limit (floating-point slack
/// only, no quantisation slack).
fn assert_applied_within(shared: &SimShared, limit: [f64; 2], what: &str) {
    let a = shared.max_applied();
    assert!(
        shared.commands.load(Ordering::Relaxed) > 100,
        "{what}: no commands"
    );
    for i in 0..2 {
        assert!(
            a[i] <= limit[i] * (1.0 + 1e-9),
            "{what}: joint {i} applied {} N m against the limit {} N m",
            a[i],
            limit[i]
        );
    }
}

fn motor_pd(extra: &str) -> Config {
    let mut c = sim_config(extra);
    c.file.motors.control = leg_driver::config::ControlMode::MotorPd;
    c
}

const CUSTOM: &str = "[motor_models.mine]\np_min = -15.0\np_max = 15.0\nv_min = -40.0\nv_max = 40.0\nt_min = -24.0\nt_max = 24.0\nkp_max = 300.0\nkd_max = 4.0\n";

fn with_model(mut c: Config, name: &str) -> Config {
    c.file.motors.hip.model = name.into();
    c.file.motors.knee.model = name.into();
    let r = c.file.motor_models[name];
    c.hip_ranges = r;
    c.knee_ranges = r;
    c
}

#[test]
fn applied_torques_stay_within_the_limits_in_host_and_motor_pd() {
    for (what, cfg) in [
        ("host_pd seed", sim_config("")),
        ("motor_pd seed", motor_pd("")),
        ("host_pd custom", with_model(sim_config(CUSTOM), "mine")),
        ("motor_pd custom", with_model(motor_pd(CUSTOM), "mine")),
    ] {
        // A clean run first: it finishes, the guard never acts.
        let (mut d, sim, mut rx) = free_driver(cfg.clone(), 1.0);
        assert_eq!(d.run(), ExitReason::Finished, "{what}");
        let recs = drain(&mut rx);
        assert!(
            recs.iter().all(|r| r.faults & fault::OUTPUT_LIMIT == 0),
            "{what}"
        );
        assert_applied_within(&sim.shared, [LIMIT; 2], what);
        // Then a push the PD cannot hold: the commands saturate at the limit, the joints run
        // away into the velocity limit and the loop damps; the motors never apply more.
        let (mut d, sim, _rx) = free_driver(cfg, 3.0);
        assert!(d.run_ticks(300).is_none());
        sim.shared.set_disturbance([30.0, -30.0]);
        let _ = d.run_ticks(40);
        sim.shared.set_disturbance([0.0, 0.0]);
        let exit = d.run();
        assert!(matches!(exit, ExitReason::Fault(_)), "{what}: {exit:?}");
        assert_applied_within(&sim.shared, [LIMIT; 2], what);
    }
}

#[test]
fn huge_gains_and_a_torque_range_in_millinewton_metres_never_reach_the_motors() {
    // What `check` refuses, forced past it: kp = kd = 1e9 with motor-side PD.
    let mut cfg = motor_pd("");
    cfg.pd.kp = 1e9;
    cfg.pd.kd = 1e9;
    let (mut d, sim, _rx) = free_driver(cfg, 1.0);
    let _ = d.run();
    assert_applied_within(&sim.shared, [LIMIT; 2], "kp = kd = 1e9");

    // A model written in mN m: one torque step is 22 N m and the zero command decodes to
    // -11 N m on each motor (-22 N m at the hip through the coupling). No command fits, so
    // the guard sends Disable: the motors apply nothing, and the fault latches.
    let mut cfg = sim_config("");
    let coarse = MotorRanges {
        t_min: -45000.0,
        t_max: 45000.0,
        ..cfg.hip_ranges
    };
    cfg.hip_ranges = coarse;
    cfg.knee_ranges = coarse;
    let (mut d, sim, mut rx) = free_driver(cfg, 1.0);
    let exit = d.run();
    assert!(
        matches!(exit, ExitReason::Fault(b) if b & fault::OUTPUT_LIMIT != 0),
        "{exit:?}"
    );
    let recs = drain(&mut rx);
    assert!(recs[0].faults & fault::OUTPUT_LIMIT != 0);
    assert_eq!(recs[1].mode, Mode::Damping);
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
    assert_eq!(sim.shared.max_applied(), [0.0, 0.0]);
}

/// A run holding `h0` (zero amplitude) with `edit` applied to the config.
fn hold(edit: impl FnOnce(&mut Config)) -> Config {
    let mut c = sim_config("");
    c.file.trajectory.amplitude = Metres::si(0.0);
    edit(&mut c);
    c
}

fn first_with(recs: &[TickRecord], bit: u32) -> usize {
    recs.iter()
        .position(|r| r.faults & bit != 0)
        .unwrap_or_else(|| panic!("no tick with {}", fault::describe(bit)))
}

#[test]
fn a_joint_pushed_past_its_position_limit_latches_damping() {
    let cfg = sim_config("");
    let q0 = leg_model::kinematics::inverse(&cfg.robot, cfg.file.trajectory.h0.get()).unwrap();
    let cfg = hold(|c| c.file.limits.hip.upper = Radians::si(q0[0] + 0.1));
    let (mut d, sim, mut rx) = free_driver(cfg, 3.0);
    assert!(d.run_ticks(400).is_none());
    // More than the PD's 13 N m, slowly enough to stay under the velocity limit.
    sim.shared.set_disturbance([20.0, 0.0]);
    let _ = d.run_ticks(100);
    sim.shared.set_disturbance([0.0, 0.0]);
    let exit = d.run();
    let recs = drain(&mut rx);
    assert!(
        matches!(exit, ExitReason::Fault(b) if b & fault::POSITION_LIMIT != 0),
        "{exit:?}"
    );
    let i = first_with(&recs, fault::POSITION_LIMIT);
    assert!(
        recs[..i]
            .iter()
            .all(|r| r.faults & fault::VELOCITY_LIMIT == 0)
    );
    assert!(recs[i].q[0] > q0[0] + 0.1);
    assert_eq!(recs[i].mode, Mode::Damping);
    assert!(
        recs[i..]
            .iter()
            .all(|r| matches!(r.mode, Mode::Damping | Mode::Off))
    );
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
    assert_applied_within(&sim.shared, [LIMIT; 2], "position limit");
}

#[test]
fn a_joint_pushed_past_its_velocity_limit_latches_damping() {
    let (mut d, sim, mut rx) = free_driver(hold(|_| {}), 3.0);
    assert!(d.run_ticks(400).is_none());
    sim.shared.set_disturbance([0.0, 60.0]);
    assert!(d.run_ticks(40).is_none());
    sim.shared.set_disturbance([0.0, 0.0]);
    let exit = d.run();
    let recs = drain(&mut rx);
    assert!(
        matches!(exit, ExitReason::Fault(b) if b & fault::VELOCITY_LIMIT != 0),
        "{exit:?}"
    );
    let i = first_with(&recs, fault::VELOCITY_LIMIT);
    assert!(recs[i].dq[1].abs() > 30.0);
    assert_eq!(recs[i].mode, Mode::Damping);
    assert!(
        recs[i..]
            .iter()
            .all(|r| matches!(r.mode, Mode::Damping | Mode::Off))
    );
    assert_eq!(recs.last().unwrap().mode, Mode::Off);
    assert_applied_within(&sim.shared, [LIMIT; 2], "velocity limit");
}

/// MIT on the wire, but the hip's decoded position becomes NaN once `nan` is set (a broken
/// decoder or encoder): the driver must not act on it.
struct NanHip {
    inner: MitProtocol,
    nan: Arc<AtomicBool>,
}

impl MotorProtocol for NanHip {
    fn name(&self) -> &'static str {
        "mit-nan"
    }
    fn encode_command(&self, id: u8, cmd: &MotorCommand) -> CanFrame {
        self.inner.encode_command(id, cmd)
    }
    fn encode_special(&self, id: u8, s: Special) -> CanFrame {
        self.inner.encode_special(id, s)
    }
    fn decode_reply(&self, f: &CanFrame) -> Result<MotorReply, DecodeError> {
        let mut r = self.inner.decode_reply(f)?;
        if self.nan.load(Ordering::Relaxed) {
            r.position = f64::NAN;
        }
        Ok(r)
    }
    fn decode_command(&self, f: &CanFrame) -> Option<(u8, MotorCommand)> {
        self.inner.decode_command(f)
    }
    fn decode_special(&self, f: &CanFrame) -> Option<(u8, Special)> {
        self.inner.decode_special(f)
    }
    fn encode_reply(&self, r: &MotorReply) -> CanFrame {
        self.inner.encode_reply(r)
    }
    fn command_target(&self, f: &CanFrame) -> Option<u8> {
        self.inner.command_target(f)
    }
    fn reply_source(&self, f: &CanFrame) -> Option<u8> {
        self.inner.reply_source(f)
    }
    fn motor_side_gains(&self) -> bool {
        true
    }
    fn ranges(&self) -> &MotorRanges {
        self.inner.ranges()
    }
}

/// A fast driver on the analytic plant whose hip protocol is `hip` (MIT on the simulated
/// motors' side), started, with its log queue.
fn driver_with_hip(
    cfg: Config,
    hip: Box<dyn MotorProtocol>,
) -> (
    Driver<CanHardware<leg_driver::app::AnyBus>>,
    Arc<SimShared>,
    rtrb::Consumer<TickRecord>,
) {
    let (host, motors, _control) = mock_pair(256, 3);
    host.bind_current_thread();
    let shared = Arc::new(SimShared::default());
    let clock = Clock::logical();
    let q = leg_model::kinematics::inverse(&cfg.robot, cfg.file.trajectory.h0.get()).unwrap();
    let mit = |r| Box::new(MitProtocol::new(r)) as Box<dyn MotorProtocol>;
    // The thread ends when the test sets `shared.stop`, or with the process.
    let _thread = spawn_sim_motors(
        SimMotorsSetup {
            bus: motors,
            protocols: [mit(cfg.hip_ranges), mit(cfg.knee_ranges)],
            ids: [1, 2],
            transmission: cfg.file.transmission,
            plant: Box::new(FreeJoints::new(q, cfg.period)),
            period: cfg.period,
            logical_clock: clock.shared(),
            realtime_priority: None,
            motor_torque: [0.0; 2],
        },
        shared.clone(),
    )
    .unwrap();
    let (log, rx) = LogProducer::channel(1 << 14);
    let opts = common::opts(3.0);
    let mut d = Driver::new(DriverParts {
        hardware: CanHardware::new(
            leg_driver::app::AnyBus::Mock(host),
            [hip, mit(cfg.knee_ranges)],
            &cfg,
            &clock,
        ),
        trajectory: leg_driver::app::build_trajectory(&cfg, opts.trajectory, 3.0).into(),
        duration: 3.0,
        estimators: EstimatorSet::empty(),
        sensors: Sensors::none(),
        log: Some(log),
        clock,
        stop: Arc::new(AtomicBool::new(false)),
        config: cfg,
    });
    d.start().unwrap();
    (d, shared, rx)
}

#[test]
fn nan_state_latches_damping_in_host_and_motor_pd() {
    for cfg in [hold(|_| {}), {
        let mut c = hold(|_| {});
        c.file.motors.control = leg_driver::config::ControlMode::MotorPd;
        c
    }] {
        let control = cfg.file.motors.control;
        let nan = Arc::new(AtomicBool::new(false));
        let hip = Box::new(NanHip {
            inner: MitProtocol::new(cfg.hip_ranges),
            nan: nan.clone(),
        });
        let (mut d, shared, mut rx) = driver_with_hip(cfg, hip);
        assert!(d.run_ticks(400).is_none());
        nan.store(true, Ordering::Relaxed);
        let exit = d.run();
        shared.stop.store(true, Ordering::Relaxed);
        let recs = drain(&mut rx);
        assert!(
            matches!(exit, ExitReason::Fault(b) if b & fault::NAN_INPUT != 0),
            "{control:?}: {exit:?}"
        );
        let i = first_with(&recs, fault::NAN_INPUT);
        // Three NaN ticks (watchdog.nan_ticks), then damping.
        assert!(i <= 402, "{i}");
        assert!(recs[i..i + 2].iter().all(|r| r.mode == Mode::Running));
        assert_eq!(recs[i + 2].mode, Mode::Damping);
        assert!(
            recs[i..]
                .iter()
                .all(|r| r.tau.iter().all(|t| t.is_finite()))
        );
        assert_eq!(recs.last().unwrap().mode, Mode::Off);
        assert_applied_within(&shared, [LIMIT; 2], "nan state");
    }
}

#[test]
fn a_panic_in_the_loop_is_caught_and_ends_in_a_safe_stop() {
    let cfg = hold(|_| {});
    let panic = Arc::new(AtomicBool::new(false));
    let hip = Box::new(PanicHip {
        inner: MitProtocol::new(cfg.hip_ranges),
        panic: panic.clone(),
    });
    let (mut d, shared, _rx) = driver_with_hip(cfg, hip);
    assert!(d.run_ticks(400).is_none());
    assert_eq!(
        shared.enabled.each_ref().map(|e| e.load(Ordering::Relaxed)),
        [true, true]
    );
    let before = shared.commands.load(Ordering::Relaxed);
    panic.store(true, Ordering::Relaxed);
    assert_eq!(d.run_guarded(), ExitReason::Panic);
    // Damping commands went out for the grace time, then Disable.
    let damped = shared.commands.load(Ordering::Relaxed) - before;
    assert!(damped >= 400, "{damped} commands after the panic");
    motors_enabled_become(&shared, false);
    assert_eq!(d.stats().final_mode, Some(Mode::Off));
    assert!(d.stats().report().contains("final mode: off"));
    shared.stop.store(true, Ordering::Relaxed);
    assert_applied_within(&shared, [LIMIT; 2], "panic");
}

#[test]
fn a_failed_or_stopped_start_disables_the_motors_and_leaves_no_log() {
    use leg_driver::app::{RunOptions, execute, prepare};
    // Motors that never answer: the start times out after Enable went out.
    let dir = tempfile::Builder::new()
        .prefix("leg-driver-start-")
        .tempdir()
        .expect("temporary directory");
    let log = dir.path().join("run.mcap");
    let opts = RunOptions {
        log: Some(log.clone()),
        ..common::opts(1.0)
    };
    let p = prepare(&opts, None).unwrap();
    assert!(log.exists());
    let sim = p.sim.as_ref().unwrap();
    let shared = sim.shared.clone();
    sim.control.b_to_a.silent.store(true, Ordering::Relaxed);
    let err = execute(p, &mut |_| {}).expect_err("the start must fail");
    assert!(err.to_string().contains("did not answer"), "{err}");
    assert!(!log.exists(), "a failed start left its log");
    assert_eq!(
        shared.enabled.each_ref().map(|e| e.load(Ordering::Relaxed)),
        [false, false]
    );
    // The same command again is not blocked by a file left behind, and a stop requested
    // before the motors answer disables them too.
    let mut p = prepare(&opts, None).unwrap();
    let shared = p.sim.as_ref().unwrap().shared.clone();
    p.sim
        .as_ref()
        .unwrap()
        .control
        .b_to_a
        .silent
        .store(true, Ordering::Relaxed);
    p.driver.request_stop();
    let err = p.driver.start().expect_err("stopped start");
    assert!(err.to_string().contains("stop requested"), "{err}");
    motors_enabled_become(&shared, false);
}

/// MIT whose reply decoder panics once `panic` is set.
struct PanicHip {
    inner: MitProtocol,
    panic: Arc<AtomicBool>,
}

impl MotorProtocol for PanicHip {
    fn name(&self) -> &'static str {
        "mit-panic"
    }
    fn encode_command(&self, id: u8, cmd: &MotorCommand) -> CanFrame {
        self.inner.encode_command(id, cmd)
    }
    fn encode_special(&self, id: u8, s: Special) -> CanFrame {
        self.inner.encode_special(id, s)
    }
    fn decode_reply(&self, f: &CanFrame) -> Result<MotorReply, DecodeError> {
        assert!(!self.panic.load(Ordering::Relaxed), "decoder bug (test)");
        self.inner.decode_reply(f)
    }
    fn decode_command(&self, f: &CanFrame) -> Option<(u8, MotorCommand)> {
        self.inner.decode_command(f)
    }
    fn decode_special(&self, f: &CanFrame) -> Option<(u8, Special)> {
        self.inner.decode_special(f)
    }
    fn encode_reply(&self, r: &MotorReply) -> CanFrame {
        self.inner.encode_reply(r)
    }
    fn command_target(&self, f: &CanFrame) -> Option<u8> {
        self.inner.command_target(f)
    }
    fn reply_source(&self, f: &CanFrame) -> Option<u8> {
        self.inner.reply_source(f)
    }
    fn motor_side_gains(&self) -> bool {
        true
    }
    fn ranges(&self) -> &MotorRanges {
        self.inner.ranges()
    }
}

#[test]
fn the_soft_start_holds_the_start_pose_while_the_gains_ramp_from_zero() {
    let cfg = hold(|_| {});
    let soft = (cfg.file.homing.soft_start.get() / cfg.period).round() as usize;
    assert!(soft >= 50, "{soft}");
    let (kp, kd) = (cfg.pd.kp, cfg.pd.kd);
    let (mut d, sim, mut rx) = free_driver(cfg, 1.0);
    // A push the ramping gains have to answer.
    sim.shared.set_disturbance([2.0, -2.0]);
    assert!(d.run_ticks(soft as u64 + 1).is_none());
    let recs = drain(&mut rx);
    let q0 = recs[0].q;
    for (k, r) in recs[..soft].iter().enumerate() {
        assert_eq!(r.mode, Mode::Homing);
        assert_eq!(r.q_d, q0, "tick {k}: the reference holds the start pose");
        let g = k as f64 / soft as f64;
        for i in 0..2 {
            let want = g * (kp * (r.q_d[i] - r.q[i]) + kd * (r.dq_d[i] - r.dq[i]));
            assert!(
                (r.tau[i] - want).abs() < 1e-9,
                "tick {k}: {} vs {want}",
                r.tau[i]
            );
        }
    }
    assert!(
        recs[soft - 1].tau[0].abs() > 0.1,
        "the gains answered the push"
    );
}

#[test]
fn a_start_pose_outside_the_joint_limits_is_refused_and_the_motors_disabled() {
    use leg_driver::app::{RunOptions, execute, prepare};
    let dir = tempfile::Builder::new()
        .prefix("leg-driver-pose-")
        .tempdir()
        .expect("temporary directory");
    let cfg = dir.path().join("narrow.toml");
    // The simulated leg starts with the hip near 46 deg: a 10 deg upper limit excludes it.
    let text =
        leg_driver::config::SIM_CONFIG.replacen("upper = \"170 deg\"", "upper = \"10 deg\"", 1);
    std::fs::write(&cfg, text).expect("write config");
    let opts = RunOptions {
        config: Some(cfg),
        ..common::opts(1.0)
    };
    let p = prepare(&opts, None).unwrap();
    let shared = p.sim.as_ref().unwrap().shared.clone();
    let err = execute(p, &mut |_| {}).expect_err("the start must be refused");
    let m = err.to_string();
    assert!(
        m.contains("hip joint") && m.contains("outside its limits"),
        "{m}"
    );
    assert_eq!(
        shared.enabled.each_ref().map(|e| e.load(Ordering::Relaxed)),
        [false, false]
    );
}
