//! The 1 kHz loop, one line per stage, in the shape of ros2_control's:
//!
//! ```text
//! hardware read -> supervisor -> controller -> hardware write -> estimators -> log
//! ```
//!
//! - [`crate::hardware`]: the motors (lifecycle callbacks, `read`, `write`, the output guard
//!   after encoding);
//! - [`crate::supervisor`]: watchdogs, limits, NaN, load-cell staleness and the mode machine,
//!   a pure `step`;
//! - [`crate::setpoints`]: soft start at the pose read back, homing, then the
//!   [`crate::reference`];
//! - [`crate::controller`]: the command of the mode;
//! - [`crate::estimators`]: the learned estimate and the observers, after the write so they do
//!   not delay the command;
//! - the log: one [`TickRecord`] per tick, with the sensors ([`crate::sensors`]) read beside.
//!
//! The loop's time comes from a [`Clock`]: real time on the robot, logical time in fast
//! simulation. After [`Driver::start`] nothing on the loop thread allocates, locks or does I/O
//! other than the CAN bus itself (tested with a counting allocator).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use leg_model::JointState;
use thiserror::Error;

use crate::can::CanError;
use crate::clock::{Clock, TickTime};
use crate::config::Config;
use crate::control::{Limits, torque_command};
use crate::controller::{ControlOutput, Controller};
use crate::estimators::{EstimatorOutputs, EstimatorSet};
use crate::hardware::{Commands, HardwareInterface, HardwareState};
use crate::mcaplog::LogProducer;
use crate::record::{Mode, TickRecord, fault};
use crate::reference::Reference;
use crate::rt::now_ns;
use crate::sensors::{Sensors, Truth};
use crate::setpoints::{Setpoint, Setpoints};
use crate::signals;
use crate::stats::Histogram;
pub use crate::supervisor::ExitReason;
use crate::supervisor::{self, Inputs, LoadCellInput, SupervisorConfig, SupervisorState};

/// Errors before the loop runs.
#[derive(Debug, Error)]
pub enum DriverError {
    /// The link check before anything is sent failed.
    #[error("bus check: the CAN controller is {state:?} (wiring, termination, bitrate?)")]
    BusCheck {
        /// The controller state found.
        state: crate::can::BusState,
    },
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

/// Inputs of a driver.
pub struct DriverParts<H: HardwareInterface> {
    /// The motors.
    pub hardware: H,
    /// The checked configuration.
    pub config: Config,
    /// The reference: a hip-height trajectory or joint references (time 0 = end of homing and
    /// settling).
    pub trajectory: Reference,
    /// Time to follow the trajectory, s.
    pub duration: f64,
    /// Estimators.
    pub estimators: EstimatorSet,
    /// The load cell and, in simulation, the ground truth.
    pub sensors: Sensors,
    /// The log queue, if logging.
    pub log: Option<LogProducer>,
    /// The loop's time: real, or logical for simulation as fast as possible (`--fast`).
    pub clock: Clock,
    /// Extra stop flag (tests, embedding); signals are always honoured too.
    pub stop: Arc<AtomicBool>,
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

/// What the stages of one tick produced, for the statistics and the log.
struct Stages {
    time: TickTime,
    compute_start: u64,
    hw: HardwareState,
    sensed: (Option<LoadCellInput>, Truth),
    setpoint: Setpoint,
    out: ControlOutput,
    est: EstimatorOutputs,
    faults: u32,
}

/// The running loop over the motors `H`.
pub struct Driver<H: HardwareInterface> {
    hardware: H,
    supervisor: SupervisorConfig,
    state: SupervisorState,
    setpoints: Setpoints,
    controller: Controller,
    estimators: EstimatorSet,
    sensors: Sensors,
    log: Option<LogProducer>,
    clock: Clock,
    stop: Arc<AtomicBool>,
    ids: [u8; 2],
    period: f64,
    period_ns: u64,
    tick: u64,
    t0_ns: u64,
    stats: LoopStats,
}

impl<H: HardwareInterface> Driver<H> {
    /// Build the driver (allocates; nothing runs yet, the mode is Unconfigured).
    pub fn new(p: DriverParts<H>) -> Self {
        let c = &p.config;
        let tr = c.file.transmission;
        let limits = Limits::new(&c.file.limits, [&c.hip_ranges, &c.knee_ranges], &tr);
        let period = c.period;
        let ticks = |s: f64| (s / period).round().max(0.0) as u64;
        let w = &c.file.watchdog;
        let h = &c.file.homing;
        let setpoints = Setpoints::new(
            c.robot.clone(),
            p.trajectory,
            limits,
            [
                ticks(h.soft_start.get()),
                ticks(h.time.get()).max(1),
                ticks(h.settle.get()),
            ],
            period,
        );
        let supervisor = SupervisorConfig {
            limits,
            timeout_ticks: ticks(w.motor_timeout.get()).max(1),
            grace_ticks: ticks(w.grace.get()),
            nan_ticks: w.nan_ticks.max(1),
            loadcell_stale: w.loadcell_stale.get(),
            on_stale: w.on_stale_loadcell,
            lead_ticks: setpoints.lead_ticks(),
            run_ticks: ticks(p.duration),
        };
        let controller =
            Controller::new(c, p.hardware.motor_ranges(), p.hardware.motor_side_gains());
        let fast = p.clock.is_logical();
        Self {
            hardware: p.hardware,
            supervisor,
            state: SupervisorState::new(Mode::Unconfigured),
            setpoints,
            controller,
            estimators: p.estimators,
            sensors: p.sensors,
            log: p.log,
            clock: p.clock,
            stop: p.stop,
            ids: [c.file.motors.hip.id, c.file.motors.knee.id],
            period,
            period_ns: (period * 1e9).round() as u64,
            tick: 0,
            t0_ns: 0,
            stats: LoopStats {
                fast,
                period,
                ..Default::default()
            },
        }
    }

    fn stop_requested(&self) -> bool {
        signals::stop_requested() || self.stop.load(Ordering::Relaxed)
    }

    /// Configure and activate the hardware (bus check, Enable, the first replies: the start
    /// pose) and check the pose read back against the joint limits: Unconfigured -> Inactive.
    /// Call once before [`Driver::run`]; may allocate. When anything fails after the bus
    /// check, or a stop is requested meanwhile, both motors are sent Disable before the error
    /// returns (mode Off).
    pub fn start(&mut self) -> Result<(), DriverError> {
        self.setpoints.plan()?;
        let r = self.activate();
        if r.is_err() {
            self.deactivate();
        }
        r
    }

    fn activate(&mut self) -> Result<(), DriverError> {
        self.hardware.on_configure()?;
        let stop = self.stop.clone();
        self.hardware
            .on_activate(&|| signals::stop_requested() || stop.load(Ordering::Relaxed))?;
        self.check_pose(self.hardware.state().q)?;
        self.rebase();
        self.state = SupervisorState::new(Mode::Inactive);
        Ok(())
    }

    /// Disable the motors (best effort); the mode becomes Off.
    fn deactivate(&mut self) {
        self.hardware.on_deactivate();
        self.state.mode = Mode::Off;
    }

    /// The read-back check: the joint angles `q` (rad) the motors report must lie within the
    /// joint limits (an encoder zero that is off, or a wrong transmission, shows here).
    fn check_pose(&self, q: [f64; 2]) -> Result<(), DriverError> {
        for (i, name) in ["hip", "knee"].into_iter().enumerate() {
            let b = &self.supervisor.limits.joints[i];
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
        self.setpoints.set_start(self.hardware.state().q);
        self.t0_ns = self.clock.start();
        self.hardware.reset_watchdogs(self.t0_ns);
    }

    /// Bring-up read-back: after [`Driver::start`], command zero torque with zero gains for
    /// `seconds` s (paced by the clock, or by the replies on a logical clock), calling
    /// `on_sample` with the time (s), joint angles (rad) and rates (rad/s) every `every` s.
    /// Refuses (and sends Disable) when a motor falls silent or an angle leaves the joint
    /// limits. May allocate (it is not the loop).
    pub fn read_back(
        &mut self,
        seconds: f64,
        every: f64,
        on_sample: &mut dyn FnMut(f64, [f64; 2], [f64; 2]),
    ) -> Result<(), DriverError> {
        let r = self.read_back_inner(seconds, every, on_sample);
        if r.is_err() {
            self.deactivate();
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
        let timeout = self.supervisor.timeout_ticks;
        for k in 0..n {
            self.clock.pace(t0 + k * self.period_ns);
            if self.stop_requested() {
                return Err(DriverError::StoppedDuringStart);
            }
            let hw = self.hardware.read(now_ns());
            for (i, m) in hw.motors.iter().enumerate() {
                if m.silent_ticks > timeout {
                    return Err(DriverError::NoAnswer {
                        name: ["hip", "knee"][i],
                        id: self.ids[i],
                        timeout_ms: (timeout as f64 * self.period * 1e3) as u64,
                    });
                }
            }
            self.check_pose(hw.q)?;
            if k % every == 0 {
                on_sample(k as f64 * self.period, hw.q, hw.dq);
            }
            let _ = self.hardware.write(&Commands::Motors([zero, zero]));
        }
        // The last command's replies.
        let _ = self.hardware.read(now_ns());
        self.rebase();
        Ok(())
    }

    /// MIT set-zero: the motors take their current position as zero (persistently on most
    /// firmware). Only for bring-up, after the operator confirmed; then read back again.
    pub fn set_zero(&mut self) -> Result<(), DriverError> {
        self.hardware.set_zero()
    }

    /// Send Disable to both motors (bring-up without a move; best effort).
    pub fn disable(&mut self) {
        self.deactivate();
        self.stats.final_mode = Some(Mode::Off);
    }

    /// The joint limits the driver enforces.
    pub fn limits(&self) -> &Limits {
        &self.supervisor.limits
    }

    /// The state of the CAN controller (bring-up's bus check).
    pub fn bus_state(&self) -> crate::can::BusState {
        self.hardware.bus_state()
    }

    /// The mode now.
    pub fn mode(&self) -> Mode {
        self.state.mode
    }

    /// Run up to `max_ticks` ticks; returns the exit reason once the loop has ended (motors
    /// off), `None` if it is still running. Does not allocate.
    pub fn run_ticks(&mut self, max_ticks: u64) -> Option<ExitReason> {
        let mut n = 0;
        while n < max_ticks {
            if self.tick_once() {
                self.stats.exit = self.state.exit;
                self.stats.final_mode = Some(self.state.mode);
                return self.state.exit;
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
        self.state.exit = Some(ExitReason::Panic);
        self.state.mode = Mode::Damping;
        if self.hardware.motor_side_gains().iter().all(|m| *m) {
            let d = self.controller.damping();
            for _ in 0..self.supervisor.grace_ticks {
                let sent = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    self.hardware.write(&Commands::Motors([d, d]));
                }));
                if sent.is_err() {
                    break;
                }
                std::thread::sleep(Duration::from_nanos(self.period_ns));
                // Replies are not decoded (the decoder may be what panicked): drop them.
                self.hardware.discard_input();
            }
        }
        self.deactivate();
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

    /// One tick, one line per stage; true when the loop has ended.
    fn tick_once(&mut self) -> bool {
        let time = self
            .clock
            .begin_tick(self.t0_ns + self.tick * self.period_ns);
        let woke = now_ns();
        let hw = self.hardware.read(time.now);
        let compute_start = self.clock.compute_start(woke);
        let sensed = self.sense(time.now);
        let decision = supervisor::step(&self.supervisor, self.state, &self.inputs(&hw, sensed.0));
        let setpoint = self.setpoints.sample(self.tick);
        let gain = self.setpoints.gain_ramp(self.tick);
        let out =
            self.controller
                .compute(decision.state.mode, &hw, &setpoint, gain, decision.state_ok);
        let written = self.hardware.write(&out.commands);
        self.state = supervisor::after_write(decision.state, self.tick, written);
        let (est, est_faults) = self.estimate(&hw, &out);
        let faults = decision.faults | out.faults | written | est_faults;
        self.log(&Stages {
            time,
            compute_start,
            hw,
            sensed,
            setpoint,
            out,
            est,
            faults,
        });
        self.next_tick();
        decision.done
    }

    /// The sensors beside the motors as of `now` (ns), read right after the hardware: the load
    /// cell, and in simulation the truth of the step whose replies the read decoded.
    fn sense(&self, now: u64) -> (Option<LoadCellInput>, Truth) {
        (self.sensors.loadcell(now), self.sensors.truth())
    }

    /// The estimators, after the write so they do not delay the command; returns their
    /// outputs and [`fault::ESTIMATE_INVALID`] when the learned estimate is not valid.
    fn estimate(&mut self, hw: &HardwareState, out: &ControlOutput) -> (EstimatorOutputs, u32) {
        let js = JointState {
            q: hw.q,
            dq: hw.dq,
            tau: out.tau,
        };
        let est = self.estimators.update(&js);
        let invalid = self.estimators.learned.is_some() && !est.learned.valid;
        (est, if invalid { fault::ESTIMATE_INVALID } else { 0 })
    }

    /// Advance to the next deadline; a late real-time loop skips the ticks it missed (counted
    /// as deadline misses) instead of bursting.
    fn next_tick(&mut self) {
        self.tick += 1;
        let next = self.t0_ns + self.tick * self.period_ns;
        let behind = self.clock.ticks_behind(next, self.period_ns);
        self.stats.deadline_misses += behind;
        self.tick += behind;
    }

    /// The supervisor's inputs of this tick.
    fn inputs(&self, hw: &HardwareState, loadcell: Option<LoadCellInput>) -> Inputs {
        Inputs {
            tick: self.tick,
            q: hw.q,
            dq: hw.dq,
            read_faults: hw.faults,
            silent_ticks: hw.motors.map(|m| m.silent_ticks),
            loadcell,
            stop: self.stop_requested(),
        }
    }

    /// The statistics and the log record of this tick (its deadline checked last, once the
    /// compute time is known).
    fn log(&mut self, st: &Stages) {
        let mut faults = st.faults;
        let (hw, r, out, est, truth) = (&st.hw, &st.setpoint, &st.out, &st.est, &st.sensed.1);
        let (grf, loadcell_age) = (st.sensed.0).map_or((f64::NAN, f64::NAN), |l| (l.grf, l.age));
        let compute_end = now_ns();
        let compute_ns = compute_end.saturating_sub(st.compute_start);
        self.stats.compute.record(compute_ns);
        if let Some(e) = st.time.period_error {
            self.stats.period_error.record(e.max(0) as u64);
        }
        let deadline = self.t0_ns + self.tick * self.period_ns;
        if self.clock.missed(compute_end, deadline, self.period_ns) {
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
                t_traj: r.t_traj,
                mode: self.state.mode,
                faults,
                q: hw.q,
                dq: hw.dq,
                tau: out.tau,
                q_d: r.q_d,
                dq_d: r.dq_d,
                h_d: r.h_d,
                motor_torque: hw.motors.map(|m| m.torque),
                stage1: est.learned.stage1,
                bridged: est.learned.bridged,
                est_valid: est.learned.valid,
                observers: est.observers,
                grf,
                loadcell_age,
                sim_grf: truth.grf,
                sim_grf_x: truth.grf_x,
                sim_z: truth.z,
                sim_contact: truth.contact,
                period_error_ns: st.time.period_error.unwrap_or(0),
                compute_ns,
                replies: hw.motors.map(|m| m.replies),
                dropped: 0,
            });
            self.stats.dropped = log.dropped;
        }
        self.stats.ticks += 1;
    }
}
