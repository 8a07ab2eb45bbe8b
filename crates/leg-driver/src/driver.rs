//! The 1 kHz loop: read replies, update the state, watchdogs and limits, reference (soft start
//! at the pose read back at start with the gains ramping up from zero, homing, then the
//! trajectory), PD, the output guard, send, estimators, log. After [`Driver::start`] nothing on the loop thread
//! allocates, locks or does I/O other than the CAN bus itself (tested with a counting
//! allocator).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use leg_model::{JointState, Robot};
use thiserror::Error;

use crate::can::{CanBus, CanError, CanFrame};
use crate::config::{Config, ControlMode, StaleAction};
use crate::control::{
    Limits, check_state, clamp_reference, damping_command, host_pd, limit_torques, motor_gains,
    motor_pd_commands, torque_command,
};
use crate::estimators::EstimatorSet;
use crate::latest::Latest;
use crate::mcaplog::LogProducer;
use crate::protocol::{DecodeError, MotorCommand, MotorProtocol, PollReply, Special};
use crate::record::{Mode, TickRecord, fault};
use crate::reference::Reference;
use crate::rt::{now_ns, sleep_until_ns};
use crate::safety::{GuardContext, Seen, Steps, Verdict, Window, guard_commands};
use crate::signals;
use crate::stats::Histogram;
use crate::transmission::Transmission;

/// Errors before the loop runs.
#[derive(Debug, Error)]
pub enum DriverError {
    /// A motor did not answer the enable request.
    #[error("motor {name} (CAN id {id}) did not answer within {timeout_ms} ms")]
    NoAnswer {
        /// hip or knee.
        name: &'static str,
        /// CAN id.
        id: u8,
        /// Time waited, ms.
        timeout_ms: u64,
    },
    /// The bus failed while starting.
    #[error("CAN bus: {0}")]
    Bus(#[from] CanError),
    /// The trajectory's first pose is unreachable.
    #[error("trajectory: {0}")]
    Trajectory(#[from] leg_model::ModelError),
    /// A joint angle read back at start is outside the joint limits (encoder zero or
    /// transmission wrong); the motors were sent Disable.
    #[error(
        "{name} joint at {q:.4} rad ({:.1} deg) is outside its limits [{lower:.4}, {upper:.4}] rad (if the leg is not there: encoder zero or [transmission] wrong? see `leg-driver bringup --set-zero`)",
        q.to_degrees()
    )]
    Implausible {
        /// hip or knee.
        name: &'static str,
        /// The angle read back, rad.
        q: f64,
        /// Lower limit, rad.
        lower: f64,
        /// Upper limit, rad.
        upper: f64,
    },
    /// A stop was requested (signal or flag) while starting; the motors were sent Disable.
    #[error("stop requested while starting: the motors were sent Disable")]
    StoppedDuringStart,
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitReason {
    /// The trajectory finished.
    Finished,
    /// A stop was requested (signal or flag).
    Stopped,
    /// A latched fault (the bits that latched).
    Fault(u32),
    /// The loop panicked; it was caught at the loop's boundary and the motors were stopped
    /// safely (damping, then Disable).
    Panic,
}

/// Inputs of a driver.
pub struct DriverParts<B: CanBus> {
    /// The bus to the motors.
    pub bus: B,
    /// Protocols of hip and knee motors.
    pub protocols: [Box<dyn MotorProtocol>; 2],
    /// The checked configuration.
    pub config: Config,
    /// The reference: a hip-height trajectory or joint references (time 0 = end of homing and
    /// settling).
    pub trajectory: Reference,
    /// Time to follow the trajectory, s.
    pub duration: f64,
    /// Estimators.
    pub estimators: EstimatorSet,
    /// Latest load-cell force (slot 0), if any.
    pub loadcell: Option<Arc<Latest<2>>>,
    /// Simulator ground truth `[grf, grf_x, z, contact]`, if simulated.
    pub sim_truth: Option<Arc<Latest<4>>>,
    /// The log queue, if logging.
    pub log: Option<LogProducer>,
    /// Run as fast as possible (simulation): logical time, wait for replies instead of the clock.
    pub fast: bool,
    /// Extra stop flag (tests, embedding); signals are always honoured too.
    pub stop: Arc<AtomicBool>,
    /// Where fast runs publish their logical time (ns) for the simulated sensors' stamps.
    pub logical_clock: Option<Arc<AtomicU64>>,
}

#[derive(Debug, Clone, Copy, Default)]
struct MotorSlot {
    id: u8,
    pos: f64,
    vel: f64,
    torque: f64,
    last_reply_ns: u64,
    has_reply: bool,
    replies_tick: u16,
    /// A command is outstanding (sent, or meant to be sent, and not answered yet).
    pending: bool,
    /// Consecutive ticks that ran with a command outstanding and no reply.
    silent_ticks: u64,
    /// The last error-flag read (poll reply) reported an error: read again to confirm.
    error_suspect: bool,
}

/// Loop statistics.
#[derive(Debug, Clone, Default)]
pub struct LoopStats {
    /// Ticks run.
    pub ticks: u64,
    /// Wake-up lateness, ns (real-time runs).
    pub period_error: Histogram,
    /// Compute time per tick, ns.
    pub compute: Histogram,
    /// Ticks that finished after their deadline (or were skipped).
    pub deadline_misses: u64,
    /// Log records dropped (queue full).
    pub dropped: u64,
    /// How many ticks had each fault bit.
    pub fault_ticks: [u64; fault::NAMES.len()],
    /// Mode at exit.
    pub final_mode: Option<Mode>,
    /// Why the loop ended.
    pub exit: Option<ExitReason>,
    /// Real-time or fast.
    pub fast: bool,
    /// Control period, s.
    pub period: f64,
}

impl LoopStats {
    /// The exit statistics in plain words.
    pub fn report(&self) -> String {
        let us = |ns: u64| ns as f64 / 1000.0;
        let mut s = String::new();
        s.push_str(&format!(
            "loop: {} ticks ({:.3} s at {:.0} Hz, {}), exit: {}, final mode: {}\n",
            self.ticks,
            self.ticks as f64 * self.period,
            1.0 / self.period,
            if self.fast { "fast" } else { "real time" },
            match self.exit {
                Some(ExitReason::Finished) => "finished".to_string(),
                Some(ExitReason::Stopped) => "stop requested".to_string(),
                Some(ExitReason::Fault(b)) => format!("fault ({})", fault::describe(b)),
                Some(ExitReason::Panic) => "panic in the loop (caught; safe stop)".to_string(),
                None => "running".to_string(),
            },
            self.final_mode.map(Mode::name).unwrap_or("-"),
        ));
        if self.fast {
            s.push_str("period error: not applicable (--fast runs on logical time)\n");
        } else {
            s.push_str(&format!(
                "period error: p50 {:.1} us, p99 {:.1} us, max {:.1} us\n",
                us(self.period_error.quantile(0.5)),
                us(self.period_error.quantile(0.99)),
                us(self.period_error.max())
            ));
        }
        s.push_str(&format!(
            "compute time per tick: p50 {:.1} us, p99 {:.1} us, max {:.1} us\n",
            us(self.compute.quantile(0.5)),
            us(self.compute.quantile(0.99)),
            us(self.compute.max())
        ));
        s.push_str(&format!("deadline misses: {}\n", self.deadline_misses));
        s.push_str(&format!("dropped log records: {}\n", self.dropped));
        let faults: Vec<String> = fault::NAMES
            .iter()
            .zip(self.fault_ticks.iter())
            .filter(|(n, c)| **c > 0 && **n != "deadline_miss")
            .map(|(n, c)| format!("{n} {c}"))
            .collect();
        s.push_str(&format!(
            "fault ticks: {}",
            if faults.is_empty() {
                "none".to_string()
            } else {
                faults.join(", ")
            }
        ));
        s
    }

    /// The statistics as JSON (for the log's `/leg/stats`).
    pub fn to_json(&self) -> String {
        serde_json::json!({
            "ticks": self.ticks,
            "fast": self.fast,
            "period_s": self.period,
            "period_error_ns": {"p50": self.period_error.quantile(0.5), "p99": self.period_error.quantile(0.99), "max": self.period_error.max()},
            "compute_ns": {"p50": self.compute.quantile(0.5), "p99": self.compute.quantile(0.99), "max": self.compute.max()},
            "deadline_misses": self.deadline_misses,
            "dropped": self.dropped,
            "fault_ticks": fault::NAMES.iter().zip(self.fault_ticks.iter()).map(|(n, c)| (n.to_string(), *c)).collect::<std::collections::BTreeMap<_, _>>(),
            "exit": format!("{:?}", self.exit),
        })
        .to_string()
    }
}

/// The running loop.
pub struct Driver<B: CanBus> {
    bus: B,
    protocols: [Box<dyn MotorProtocol>; 2],
    robot: Robot,
    transmission: Transmission,
    limits: Limits,
    control: ControlMode,
    kp: f64,
    kd: f64,
    motor_gains: [(f64, f64); 2],
    steps: [Steps; 2],
    damping_kd: f64,
    timeout_ticks: u64,
    grace_ticks: u64,
    nan_ticks_limit: u32,
    loadcell_stale_s: f64,
    on_stale: StaleAction,
    trajectory: Reference,
    soft_ticks: u64,
    homing_ticks: u64,
    settle_ticks: u64,
    run_ticks: u64,
    period_ns: u64,
    period: f64,
    estimators: EstimatorSet,
    loadcell: Option<Arc<Latest<2>>>,
    sim_truth: Option<Arc<Latest<4>>>,
    log: Option<LogProducer>,
    fast: bool,
    stop: Arc<AtomicBool>,
    logical_clock: Option<Arc<AtomicU64>>,

    motors: [MotorSlot; 2],
    q_start: [f64; 2],
    q_first: [f64; 2],
    last_qd: [f64; 2],
    mode: Mode,
    damping_since: u64,
    nan_run: u32,
    latched: u32,
    exit: Option<ExitReason>,
    off_ticks: u32,
    tick: u64,
    t0_ns: u64,
    expect_replies: u32,
    last_tau: [f64; 2],
    stats: LoopStats,
}

const OFF_REPEATS: u32 = 3;
/// Largest plausible motor acceleration, rad/s^2: a reply implying more is rejected.
const MAX_ACCEL: f64 = 5000.0;
/// How long a fast run waits for each expected reply. A motor already past its watchdog is not
/// waited for (see `send_all`), so a silent motor costs this wait only for the few ticks
/// before its timeout latches.
const FAST_REPLY_WAIT: Duration = Duration::from_millis(20);

impl<B: CanBus> Driver<B> {
    /// Build the driver (allocates; nothing runs yet).
    pub fn new(p: DriverParts<B>) -> Self {
        let c = &p.config;
        let tr = c.file.transmission;
        let limits = Limits::new(&c.file.limits, [&c.hip_ranges, &c.knee_ranges], &tr);
        let period = c.period;
        let ticks = |s: f64| (s / period).round().max(0.0) as u64;
        let w = &c.file.watchdog;
        Self {
            bus: p.bus,
            protocols: p.protocols,
            robot: c.robot.clone(),
            transmission: tr,
            limits,
            control: c.file.motors.control,
            kp: c.pd.kp,
            kd: c.pd.kd,
            motor_gains: motor_gains(c.pd.kp, c.pd.kd, &tr),
            steps: [Steps::of(&c.hip_ranges), Steps::of(&c.knee_ranges)],
            damping_kd: w.damping_kd,
            timeout_ticks: ticks(w.motor_timeout.get()).max(1),
            grace_ticks: ticks(w.grace.get()),
            nan_ticks_limit: w.nan_ticks.max(1),
            loadcell_stale_s: w.loadcell_stale.get(),
            on_stale: w.on_stale_loadcell,
            trajectory: p.trajectory,
            soft_ticks: ticks(c.file.homing.soft_start.get()),
            homing_ticks: ticks(c.file.homing.time.get()).max(1),
            settle_ticks: ticks(c.file.homing.settle.get()),
            run_ticks: ticks(p.duration),
            period_ns: (period * 1e9).round() as u64,
            period,
            estimators: p.estimators,
            loadcell: p.loadcell,
            sim_truth: p.sim_truth,
            log: p.log,
            fast: p.fast,
            stop: p.stop,
            logical_clock: p.logical_clock,
            motors: [
                MotorSlot {
                    id: c.file.motors.hip.id,
                    ..Default::default()
                },
                MotorSlot {
                    id: c.file.motors.knee.id,
                    ..Default::default()
                },
            ],
            q_start: [0.0; 2],
            q_first: [0.0; 2],
            last_qd: [0.0; 2],
            mode: Mode::Homing,
            damping_since: 0,
            nan_run: 0,
            latched: 0,
            exit: None,
            off_ticks: 0,
            tick: 0,
            t0_ns: 0,
            expect_replies: 0,
            last_tau: [0.0; 2],
            stats: LoopStats {
                fast: p.fast,
                period,
                ..Default::default()
            },
        }
    }

    /// Enable both motors and wait for their first replies (the start pose). Call once before
    /// [`Driver::run`]; may allocate. When anything fails after the first Enable went out, or
    /// a stop is requested meanwhile, both motors are sent Disable before the error returns.
    pub fn start(&mut self) -> Result<(), DriverError> {
        self.q_first = clamp_reference(self.trajectory.first_pose(&self.robot)?, &self.limits);
        let r = self.enable_and_wait();
        if r.is_err() {
            self.disable_now();
        }
        r
    }

    /// Send Disable to both motors a few times (best effort: errors are ignored).
    fn disable_now(&mut self) {
        for _ in 0..OFF_REPEATS {
            let _ = self.send_special(Special::Disable);
        }
        self.mode = Mode::Off;
    }

    fn enable_and_wait(&mut self) -> Result<(), DriverError> {
        for i in 0..2 {
            let f = self.protocols[i].encode_special(self.motors[i].id, Special::Enable);
            self.bus.send(&f)?;
        }
        let t_start = now_ns();
        let timeout_ms = 500;
        while !(self.motors[0].has_reply && self.motors[1].has_reply) {
            if signals::stop_requested() || self.stop.load(Ordering::Relaxed) {
                return Err(DriverError::StoppedDuringStart);
            }
            if now_ns() - t_start > timeout_ms * 1_000_000 {
                let i = if self.motors[0].has_reply { 1 } else { 0 };
                return Err(DriverError::NoAnswer {
                    name: ["hip", "knee"][i],
                    id: self.motors[i].id,
                    timeout_ms,
                });
            }
            match self.bus.recv_timeout(Duration::from_millis(5)) {
                Ok(Some(f)) => {
                    let _ = self.handle_frame(&f, now_ns(), false);
                }
                Ok(None) | Err(CanError::ErrorFrame { .. }) => {}
                Err(e) => return Err(DriverError::Bus(e)),
            }
        }
        self.check_pose()?;
        self.rebase();
        Ok(())
    }

    /// The read-back check: the joint angles the motors report must lie within the joint
    /// limits (an encoder zero that is off, or a wrong transmission, shows here).
    fn check_pose(&self) -> Result<(), DriverError> {
        let q = self.joint_q();
        for (i, name) in ["hip", "knee"].into_iter().enumerate() {
            let b = &self.limits.joints[i];
            if !(q[i] >= b.lower && q[i] <= b.upper) {
                return Err(DriverError::Implausible {
                    name,
                    q: q[i],
                    lower: b.lower,
                    upper: b.upper,
                });
            }
        }
        Ok(())
    }

    /// Take the current pose as the start (soft start and homing begin here) and the current
    /// time as the loop's time zero.
    fn rebase(&mut self) {
        let q = self.joint_q();
        self.q_start = q;
        self.last_qd = q;
        self.t0_ns = now_ns();
        if let Some(c) = &self.logical_clock {
            c.store(self.t0_ns, Ordering::Release);
        }
        for m in &mut self.motors {
            m.last_reply_ns = self.t0_ns;
            m.replies_tick = 0;
            m.silent_ticks = 0;
            m.pending = false;
        }
    }

    /// Bring-up read-back: after [`Driver::start`], command zero torque with zero gains for
    /// `seconds` s (paced by the clock, or by the replies in fast runs), calling `on_sample`
    /// with the time (s), joint angles (rad) and rates (rad/s) every `every` s. Refuses (and
    /// sends Disable) when a motor falls silent or an angle leaves the joint limits. May
    /// allocate (it is not the loop).
    pub fn read_back(
        &mut self,
        seconds: f64,
        every: f64,
        on_sample: &mut dyn FnMut(f64, [f64; 2], [f64; 2]),
    ) -> Result<(), DriverError> {
        let r = self.read_back_inner(seconds, every, on_sample);
        if r.is_err() {
            self.disable_now();
        }
        r
    }

    fn read_back_inner(
        &mut self,
        seconds: f64,
        every: f64,
        on_sample: &mut dyn FnMut(f64, [f64; 2], [f64; 2]),
    ) -> Result<(), DriverError> {
        let n = (seconds / self.period).round().max(1.0) as u64;
        let every = ((every / self.period).round() as u64).max(1);
        let t0 = now_ns();
        let zero = torque_command(0.0);
        for k in 0..n {
            if !self.fast {
                sleep_until_ns(t0 + k * self.period_ns);
            }
            if signals::stop_requested() || self.stop.load(Ordering::Relaxed) {
                return Err(DriverError::StoppedDuringStart);
            }
            for m in &mut self.motors {
                m.replies_tick = 0;
            }
            let _ = self.receive(now_ns());
            for i in 0..2 {
                let m = &mut self.motors[i];
                if m.pending && m.replies_tick == 0 {
                    m.silent_ticks += 1;
                }
                if m.silent_ticks > self.timeout_ticks {
                    return Err(DriverError::NoAnswer {
                        name: ["hip", "knee"][i],
                        id: m.id,
                        timeout_ms: (self.timeout_ticks as f64 * self.period * 1e3) as u64,
                    });
                }
            }
            self.check_pose()?;
            if k % every == 0 {
                on_sample(k as f64 * self.period, self.joint_q(), self.joint_dq());
            }
            let _ = self.send_all(&[zero, zero]);
        }
        // The last command's replies.
        let _ = self.receive(now_ns());
        self.rebase();
        Ok(())
    }

    /// MIT set-zero: the motors take their current position as zero (persistently on most
    /// firmware). Only for bring-up, after the operator confirmed; then read back again.
    pub fn set_zero(&mut self) -> Result<(), DriverError> {
        for i in 0..2 {
            let f = self.protocols[i].encode_special(self.motors[i].id, Special::SetZero);
            self.bus.send(&f)?;
        }
        Ok(())
    }

    /// Send Disable to both motors (bring-up without a move; best effort).
    pub fn disable(&mut self) {
        self.disable_now();
        self.stats.final_mode = Some(Mode::Off);
    }

    /// The joint limits the driver enforces.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The state of the CAN controller (bring-up's bus check).
    pub fn bus_state(&self) -> crate::can::BusState {
        self.bus.state()
    }

    fn joint_q(&self) -> [f64; 2] {
        self.transmission
            .joint_angles([self.motors[0].pos, self.motors[1].pos])
    }

    fn joint_dq(&self) -> [f64; 2] {
        self.transmission
            .joint_rates([self.motors[0].vel, self.motors[1].vel])
    }

    fn now(&self) -> u64 {
        if self.fast {
            self.t0_ns + self.tick * self.period_ns
        } else {
            now_ns()
        }
    }

    /// Decode one received frame into the motor state; returns fault bits.
    fn handle_frame(&mut self, f: &CanFrame, now: u64, check_jump: bool) -> u32 {
        if f.len == 0 {
            return fault::BAD_FRAME;
        }
        // Route by the protocol's addressing (MIT: first payload byte; RMD-X: 0x240 + id).
        let Some(i) =
            (0..2).find(|&i| self.protocols[i].reply_source(f) == Some(self.motors[i].id))
        else {
            return fault::WRONG_ID;
        };
        // A reply to a poll request (RMD-X: fine angle, error flags) updates only what it holds.
        if let Some(p) = self.protocols[i].decode_poll_reply(f) {
            return self.apply_poll_reply(i, p, now, check_jump);
        }
        let r = match self.protocols[i].decode_reply(f) {
            Ok(r) => r,
            Err(DecodeError::BadLength(_) | DecodeError::BadCommand(_)) => return fault::BAD_FRAME,
            Err(DecodeError::UnknownId(_)) => return fault::WRONG_ID,
            Err(DecodeError::OutOfRange) => return fault::IMPLAUSIBLE,
            // An echo without state (e.g. of motor off): nothing to update, nothing wrong.
            Err(DecodeError::Acknowledge(_)) => return 0,
        };
        let mut bits = 0;
        if r.fault != 0 {
            bits |= fault::MOTOR_FAULT;
        }
        let m = &mut self.motors[i];
        let vmax = self.limits.joints[i].velocity * 2.0 + 1.0;
        if check_jump && m.has_reply {
            let dt = now.saturating_sub(m.last_reply_ns) as f64 * 1e-9 + self.period;
            let max_jump = vmax * 2.0 * dt + 0.02;
            let max_dv = MAX_ACCEL * dt + 1.0;
            if (r.position - m.pos).abs() > max_jump
                || r.velocity.abs() > 2.0 * vmax
                || (r.velocity - m.vel).abs() > max_dv
            {
                return bits | fault::IMPLAUSIBLE;
            }
        }
        m.pos = r.position;
        m.vel = r.velocity;
        m.torque = r.torque;
        m.last_reply_ns = now;
        m.pending = false;
        m.silent_ticks = 0;
        m.has_reply = true;
        m.replies_tick += 1;
        if m.replies_tick > 1 {
            bits |= fault::EXTRA_REPLY;
        }
        bits
    }

    /// Apply a poll reply of motor `i`; returns fault bits. Poll replies do not count as the
    /// command's reply (watchdog, `replies`).
    fn apply_poll_reply(
        &mut self,
        i: usize,
        p: Result<PollReply, DecodeError>,
        now: u64,
        check_jump: bool,
    ) -> u32 {
        let vmax = self.limits.joints[i].velocity * 2.0 + 1.0;
        let m = &mut self.motors[i];
        match p {
            Ok(PollReply::Angle(a)) => {
                let dt = now.saturating_sub(m.last_reply_ns) as f64 * 1e-9 + self.period;
                if check_jump && m.has_reply && (a - m.pos).abs() > vmax * 2.0 * dt + 0.02 {
                    return fault::IMPLAUSIBLE;
                }
                m.pos = a;
                0
            }
            // An error reported twice in a row is a fault; once, it is read again next tick.
            Ok(PollReply::Errors(e)) if e != 0 => {
                let confirmed = m.error_suspect;
                m.error_suspect = true;
                if confirmed { fault::MOTOR_FAULT } else { 0 }
            }
            Ok(PollReply::Errors(_)) => {
                m.error_suspect = false;
                0
            }
            Err(DecodeError::OutOfRange) => fault::IMPLAUSIBLE,
            Err(DecodeError::Acknowledge(_)) => 0,
            Err(DecodeError::UnknownId(_)) => fault::WRONG_ID,
            Err(_) => fault::BAD_FRAME,
        }
    }

    fn receive(&mut self, now: u64) -> u32 {
        let mut bits = 0;
        let mut waited = 0;
        for _ in 0..32 {
            let timeout = if self.fast && waited < self.expect_replies {
                waited += 1;
                FAST_REPLY_WAIT
            } else {
                Duration::ZERO
            };
            match self.bus.recv_timeout(timeout) {
                Ok(Some(f)) => bits |= self.handle_frame(&f, now, true),
                Ok(None) => {
                    if timeout.is_zero() {
                        break;
                    }
                    // A reply did not come: stop waiting this tick.
                    waited = self.expect_replies;
                }
                Err(CanError::ErrorFrame { .. }) => bits |= fault::CAN_ERROR_FRAME,
                Err(CanError::BusOff) => {
                    bits |= fault::BUS_OFF;
                    break;
                }
                Err(_) => {
                    bits |= fault::BAD_FRAME;
                    break;
                }
            }
        }
        bits
    }

    /// What the host knows of each motor now, and the windows of states the motors may see.
    fn seen(&self) -> ([Seen; 2], [Window; 2]) {
        let seen = [0, 1].map(|i| Seen {
            pos: self.motors[i].pos,
            vel: self.motors[i].vel,
        });
        let w = [0, 1].map(|i| Window::around(&seen[i], &self.steps[i], self.period));
        (seen, w)
    }

    /// Encode, pass through the output guard, send. A frame the guard had to limit sets (and
    /// latches) [`fault::OUTPUT_LIMIT`].
    fn send_all(&mut self, cmds: &[MotorCommand; 2]) -> u32 {
        let mut bits = 0;
        self.expect_replies = 0;
        let mut frames =
            [0, 1].map(|i| self.protocols[i].encode_command(self.motors[i].id, &cmds[i]));
        let (seen, windows) = self.seen();
        let ctx = GuardContext {
            transmission: &self.transmission,
            limit: [self.limits.joints[0].torque, self.limits.joints[1].torque],
            seen,
            windows,
        };
        let verdict = guard_commands(
            [&*self.protocols[0], &*self.protocols[1]],
            [self.motors[0].id, self.motors[1].id],
            &mut frames,
            &ctx,
        );
        if verdict != Verdict::Within {
            bits |= fault::OUTPUT_LIMIT;
            self.latched |= fault::OUTPUT_LIMIT;
        }
        for (i, f) in frames.iter().enumerate() {
            // Outstanding from now on, sent or not: a motor we cannot reach times out too.
            self.motors[i].pending = true;
            match self.bus.send(f) {
                // A motor already past its watchdog is not waited for: its fault has latched.
                Ok(()) if self.motors[i].silent_ticks > self.timeout_ticks => {}
                Ok(()) => self.expect_replies += 1,
                Err(CanError::BusOff) => bits |= fault::BUS_OFF,
                Err(_) => bits |= fault::SEND_FAILED,
            }
        }
        // Poll requests after every command, so each motor answers its command first.
        let mut polls = [CanFrame::default(); 2];
        for i in 0..2 {
            let m = &self.motors[i];
            let n = self.protocols[i].poll_frames(m.id, self.tick, m.error_suspect, &mut polls);
            for f in &polls[..n] {
                match self.bus.send(f) {
                    Ok(()) if self.motors[i].silent_ticks > self.timeout_ticks => {}
                    Ok(()) => self.expect_replies += 1,
                    Err(CanError::BusOff) => bits |= fault::BUS_OFF,
                    Err(_) => bits |= fault::SEND_FAILED,
                }
            }
        }
        bits
    }

    fn send_special(&mut self, s: Special) -> u32 {
        let mut bits = 0;
        self.expect_replies = 0;
        for i in 0..2 {
            let f = self.protocols[i].encode_special(self.motors[i].id, s);
            if self.bus.send(&f).is_err() {
                bits |= fault::SEND_FAILED;
            }
        }
        bits
    }

    fn enter_damping(&mut self, reason: ExitReason) {
        if matches!(self.mode, Mode::Homing | Mode::Running) {
            self.mode = Mode::Damping;
            self.damping_since = self.tick;
            if self.exit.is_none() {
                self.exit = Some(reason);
            }
        }
    }

    /// Reference at this tick: `(q_d, dq_d, h_d, t_traj)`.
    fn reference(&mut self) -> ([f64; 2], [f64; 2], f64, f64) {
        let t_traj = (self.tick as f64 - self.lead_ticks() as f64) * self.period;
        // Soft start: hold the pose read back at start while the gains ramp up.
        if self.tick < self.soft_ticks {
            return (self.q_start, [0.0; 2], f64::NAN, t_traj);
        }
        let k = self.tick - self.soft_ticks;
        if k < self.homing_ticks {
            let s = k as f64 / self.homing_ticks as f64;
            let blend = 3.0 * s * s - 2.0 * s * s * s;
            let rate = (6.0 * s - 6.0 * s * s) / (self.homing_ticks as f64 * self.period);
            let mut q = [0.0; 2];
            let mut dq = [0.0; 2];
            for i in 0..2 {
                let d = self.q_first[i] - self.q_start[i];
                q[i] = self.q_start[i] + d * blend;
                dq[i] = d * rate;
            }
            return (q, dq, f64::NAN, t_traj);
        }
        if t_traj < 0.0 {
            return (
                self.q_first,
                [0.0; 2],
                self.trajectory.first_height(&self.robot),
                t_traj,
            );
        }
        let (q, dq, h) = self.trajectory.sample(&self.robot, t_traj, self.last_qd);
        self.last_qd = q;
        (q, dq, h, t_traj)
    }

    /// Ticks before the trajectory starts: soft start, homing, settling.
    fn lead_ticks(&self) -> u64 {
        self.soft_ticks + self.homing_ticks + self.settle_ticks
    }

    /// The fraction of the PD gains in use: ramping from 0 to 1 over the soft start.
    fn gain_ramp(&self) -> f64 {
        if self.tick < self.soft_ticks {
            self.tick as f64 / self.soft_ticks as f64
        } else {
            1.0
        }
    }

    /// Run up to `max_ticks` ticks; returns the exit reason once the loop has ended (motors
    /// off), `None` if it is still running. Does not allocate.
    pub fn run_ticks(&mut self, max_ticks: u64) -> Option<ExitReason> {
        let mut n = 0;
        while n < max_ticks {
            if self.tick_once() {
                self.stats.exit = self.exit;
                self.stats.final_mode = Some(self.mode);
                return self.exit;
            }
            n += 1;
        }
        None
    }

    /// Run until the loop ends. Does not allocate.
    pub fn run(&mut self) -> ExitReason {
        loop {
            if let Some(e) = self.run_ticks(u64::MAX) {
                return e;
            }
        }
    }

    /// As [`Driver::run`], with a panic in the loop caught at its boundary and turned into the
    /// safe stop (damping for the grace time where the motors damp on their own, then Disable):
    /// the exit is then [`ExitReason::Panic`]. No allocation unless a panic happens.
    pub fn run_guarded(&mut self) -> ExitReason {
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.run()));
        match r {
            Ok(e) => e,
            Err(_) => {
                self.emergency_stop();
                ExitReason::Panic
            }
        }
    }

    /// The stop after a panic: nothing of the tick is trusted, only the encoders, the guard and
    /// the bus. Motors that damp on their own (motor-side gains) get the damping command for
    /// the grace time; torque-only motors would need fresh state for host damping, so they are
    /// switched off at once. Then Disable, and the loop is over.
    fn emergency_stop(&mut self) {
        self.exit = Some(ExitReason::Panic);
        self.mode = Mode::Damping;
        if self.protocols.iter().all(|p| p.motor_side_gains()) {
            let d = damping_command(self.damping_kd, &self.limits);
            for _ in 0..self.grace_ticks {
                let sent = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    self.send_all(&[d, d]);
                }));
                if sent.is_err() {
                    break;
                }
                std::thread::sleep(Duration::from_nanos(self.period_ns));
                // Replies are not decoded (the decoder may be what panicked): drop them.
                while let Ok(Some(_)) = self.bus.recv_timeout(Duration::ZERO) {}
            }
        }
        self.disable_now();
        self.stats.exit = Some(ExitReason::Panic);
        self.stats.final_mode = Some(Mode::Off);
        if let Some(log) = &self.log {
            self.stats.dropped = log.dropped;
        }
    }

    /// Ask for a safe stop (damping, then motors off), as a signal does.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// The statistics so far.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// Take the log producer back (to count drops after the run).
    pub fn take_log(&mut self) -> Option<LogProducer> {
        self.log.take()
    }

    /// One tick; true when the loop has ended.
    #[allow(clippy::needless_range_loop)] // hip/knee arrays indexed in parallel
    fn tick_once(&mut self) -> bool {
        let deadline = self.t0_ns + self.tick * self.period_ns;
        let mut period_error: i64 = 0;
        if !self.fast {
            sleep_until_ns(deadline);
            let wake = now_ns();
            period_error = wake as i64 - deadline as i64;
            self.stats.period_error.record(period_error.max(0) as u64);
        }
        let now = self.now();
        if let Some(c) = &self.logical_clock {
            c.store(now, Ordering::Release);
        }
        let c0 = now_ns();
        for m in &mut self.motors {
            m.replies_tick = 0;
        }
        let mut faults = self.receive(now);
        let compute_start = if self.fast { now_ns() } else { c0 };

        // State, watchdog, limits.
        let q = self.joint_q();
        let dq = self.joint_dq();
        // Watchdog: a motor that has left commands unanswered for more than the timeout,
        // counted in ticks the loop actually ran (so a late host tick, during which the motor
        // had nothing to answer, does not look like a silent motor).
        for (i, bit) in [fault::HIP_TIMEOUT, fault::KNEE_TIMEOUT]
            .into_iter()
            .enumerate()
        {
            let m = &mut self.motors[i];
            if m.pending && m.replies_tick == 0 {
                m.silent_ticks += 1;
            }
            if m.silent_ticks > self.timeout_ticks {
                faults |= bit;
            }
        }
        let mut state_faults = check_state(q, dq, &self.limits);
        if matches!(self.mode, Mode::Damping | Mode::Off) {
            // The safe stop holds no position: under damping alone the leg folds onto its
            // stops, so reaching a joint limit then is expected, not a fault (it latches
            // during homing and running).
            state_faults &= !fault::POSITION_LIMIT;
        }
        faults |= state_faults;
        if faults & fault::NAN_INPUT != 0 {
            self.nan_run += 1;
        } else {
            self.nan_run = 0;
        }
        let (grf, lc_age) = match &self.loadcell {
            Some(l) => match l.read() {
                Some((v, stamp)) => (v[0], now.saturating_sub(stamp) as f64 * 1e-9),
                None => (f64::NAN, f64::INFINITY),
            },
            None => (f64::NAN, f64::NAN),
        };
        if self.loadcell.is_some() && (lc_age > self.loadcell_stale_s || grf.is_nan()) {
            match self.on_stale {
                StaleAction::Ignore => {}
                StaleAction::Flag => faults |= fault::LOADCELL_STALE,
                StaleAction::Damp => {
                    faults |= fault::LOADCELL_STALE;
                    self.latched |= fault::LOADCELL_STALE;
                }
            }
        }
        if signals::stop_requested() || self.stop.load(Ordering::Relaxed) {
            faults |= fault::STOP_REQUESTED;
            self.enter_damping(ExitReason::Stopped);
        }
        let latch = faults & fault::LATCHING;
        if latch != 0 || self.nan_run >= self.nan_ticks_limit || self.latched != 0 {
            self.latched |= latch;
            if self.nan_run >= self.nan_ticks_limit {
                self.latched |= fault::NAN_INPUT;
            }
            let bits = self.latched;
            self.enter_damping(ExitReason::Fault(bits));
        }

        // Mode transitions by time.
        let (q_d, dq_d, h_d, t_traj) = self.reference();
        if self.mode == Mode::Homing && self.tick >= self.lead_ticks() {
            self.mode = Mode::Running;
        }
        if self.mode == Mode::Running && self.tick >= self.lead_ticks() + self.run_ticks {
            self.enter_damping(ExitReason::Finished);
        }
        if self.mode == Mode::Damping && self.tick >= self.damping_since + self.grace_ticks {
            self.mode = Mode::Off;
        }

        // Command.
        let q_d = clamp_reference(q_d, &self.limits);
        let tau_joint: [f64; 2];
        let mut done = false;
        match self.mode {
            Mode::Homing | Mode::Running => {
                let state_ok = faults & fault::NAN_INPUT == 0;
                let cmds = match self.control {
                    ControlMode::HostPd => {
                        let g = self.gain_ramp();
                        let tau = if state_ok {
                            host_pd(q, dq, q_d, dq_d, g * self.kp, g * self.kd)
                        } else {
                            [0.0; 2]
                        };
                        let (tj, tm, clipped) =
                            limit_torques(tau, &self.limits, &self.transmission);
                        if clipped && state_ok {
                            faults |= fault::TORQUE_CLIPPED;
                        }
                        tau_joint = tj;
                        [torque_command(tm[0]), torque_command(tm[1])]
                    }
                    ControlMode::MotorPd if state_ok => {
                        let (seen, windows) = self.seen();
                        let g = self.gain_ramp();
                        let gains = self.motor_gains.map(|(kp, kd)| (g * kp, g * kd));
                        let (cmds, tj, clipped) = motor_pd_commands(
                            seen,
                            q_d,
                            dq_d,
                            gains,
                            windows,
                            [self.protocols[0].ranges(), self.protocols[1].ranges()],
                            &self.limits,
                            &self.transmission,
                        );
                        if clipped {
                            faults |= fault::TORQUE_CLIPPED;
                        }
                        tau_joint = tj;
                        cmds
                    }
                    ControlMode::MotorPd => {
                        tau_joint = [0.0; 2];
                        let d = damping_command(self.damping_kd, &self.limits);
                        [d, d]
                    }
                };
                faults |= self.send_all(&cmds);
            }
            Mode::Damping => {
                let d = damping_command(self.damping_kd, &self.limits);
                let mut tm = [-d.kd * self.motors[0].vel, -d.kd * self.motors[1].vel];
                let mut cmds = [d, d];
                let host_side = [0, 1].map(|i| !self.protocols[i].motor_side_gains());
                if host_side[0] || host_side[1] {
                    // A torque-only protocol (RMD-X): the same damping law on the host, from
                    // the last reply, within the joint limits; a motor silent past the
                    // watchdog gets no torque.
                    for i in 0..2 {
                        if self.motors[i].silent_ticks > self.timeout_ticks || !tm[i].is_finite() {
                            tm[i] = 0.0;
                        }
                    }
                    let want = self.transmission.joint_torques(tm);
                    let (_, limited, _) = limit_torques(want, &self.limits, &self.transmission);
                    for i in 0..2 {
                        if host_side[i] {
                            tm[i] = limited[i];
                            cmds[i] = torque_command(tm[i]);
                        }
                    }
                }
                tau_joint = self.transmission.joint_torques(tm);
                faults |= self.send_all(&cmds);
            }
            Mode::Off => {
                faults |= self.send_special(Special::Disable);
                tau_joint = [0.0; 2];
                self.off_ticks += 1;
                done = self.off_ticks >= OFF_REPEATS;
            }
        }
        self.last_tau = tau_joint;
        if faults & fault::OUTPUT_LIMIT != 0 {
            let bits = self.latched;
            self.enter_damping(ExitReason::Fault(bits));
        }

        // Estimators (after sending: they do not delay the command).
        let js = JointState {
            q,
            dq,
            tau: tau_joint,
        };
        let est = self.estimators.update(&js);
        if self.estimators.learned.is_some() && !est.learned.valid {
            faults |= fault::ESTIMATE_INVALID;
        }
        let truth = self
            .sim_truth
            .as_ref()
            .and_then(|t| t.read())
            .map(|(v, _)| v)
            .unwrap_or([f64::NAN; 4]);

        let compute_end = now_ns();
        let compute_ns = compute_end.saturating_sub(compute_start);
        self.stats.compute.record(compute_ns);
        if !self.fast && compute_end > deadline + self.period_ns {
            faults |= fault::DEADLINE_MISS;
            self.stats.deadline_misses += 1;
        }
        for (i, c) in self.stats.fault_ticks.iter_mut().enumerate() {
            if faults & (1 << i) != 0 {
                *c += 1;
            }
        }
        if let Some(log) = &mut self.log {
            log.push(TickRecord {
                tick: self.tick,
                t: self.tick as f64 * self.period,
                t_traj,
                mode: self.mode,
                faults,
                q,
                dq,
                tau: tau_joint,
                q_d,
                dq_d,
                h_d,
                motor_torque: [self.motors[0].torque, self.motors[1].torque],
                stage1: est.learned.stage1,
                bridged: est.learned.bridged,
                est_valid: est.learned.valid,
                observers: est.observers,
                grf,
                loadcell_age: lc_age,
                sim_grf: truth[0],
                sim_grf_x: truth[1],
                sim_z: truth[2],
                sim_contact: truth[3],
                period_error_ns: period_error,
                compute_ns,
                replies: [self.motors[0].replies_tick, self.motors[1].replies_tick],
                dropped: 0,
            });
            self.stats.dropped = log.dropped;
        }
        self.stats.ticks += 1;

        // Next deadline; a late loop skips the ticks it missed (counted) instead of bursting.
        self.tick += 1;
        if !self.fast {
            let now = now_ns();
            let next = self.t0_ns + self.tick * self.period_ns;
            if now > next + self.period_ns {
                let behind = (now - next) / self.period_ns;
                self.stats.deadline_misses += behind;
                self.tick += behind;
            }
        }
        done
    }
}
