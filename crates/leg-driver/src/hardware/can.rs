//! The CAN backend of [`HardwareInterface`]: motor protocols on a [`CanBus`] (SocketCAN, the
//! mock bus with the simulated motors, an emulator on a real interface).
//!
//! A read decodes every frame that arrived (routing replies by the protocol's addressing,
//! rejecting implausible jumps) and advances the watchdogs; a write encodes one command per
//! motor, passes both frames through the output guard, sends them, then the protocol's poll
//! requests. On a logical clock a read waits (bounded) for the replies the last write expects,
//! so a simulated run does not depend on thread timing.

use std::time::Duration;

use crate::can::{BusState, CanBus, CanError, CanFrame};
use crate::clock::Clock;
use crate::config::Config;
use crate::control::Limits;
use crate::driver::DriverError;
use crate::hardware::{Commands, HardwareInterface, HardwareState, MotorState};
use crate::protocol::{DecodeError, MotorCommand, MotorProtocol, MotorRanges, PollReply, Special};
use crate::record::fault;
use crate::safety::{GuardContext, Seen, Steps, Verdict, Window, guard_commands};
use crate::transmission::Transmission;

/// Disable frames `on_deactivate` sends per motor.
const OFF_REPEATS: u32 = 3;
/// Largest plausible motor acceleration, rad/s^2: a reply implying more is rejected.
const MAX_ACCEL: f64 = 5000.0;
/// How long `on_activate` waits for the first replies, ms.
const ACTIVATE_TIMEOUT_MS: u64 = 500;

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
    /// Consecutive reads with a command outstanding and no reply.
    silent_ticks: u64,
    /// The last error-flag read (poll reply) reported an error: read again to confirm.
    error_suspect: bool,
}

/// Motors on a CAN bus.
pub struct CanHardware<B: CanBus> {
    bus: B,
    protocols: [Box<dyn MotorProtocol>; 2],
    motors: [MotorSlot; 2],
    transmission: Transmission,
    limits: Limits,
    steps: [Steps; 2],
    period: f64,
    timeout_ticks: u64,
    reply_wait: Duration,
    expect_replies: u32,
    writes: u64,
    faults: u32,
}

impl<B: CanBus> CanHardware<B> {
    /// The motors of `config` (ids, transmission, limits, watchdog) behind `protocols` (hip,
    /// knee) on `bus`, read at the pace of `clock`. Allocates nothing after this.
    pub fn new(
        bus: B,
        protocols: [Box<dyn MotorProtocol>; 2],
        config: &Config,
        clock: &Clock,
    ) -> Self {
        let tr = config.file.transmission;
        let period = config.period;
        let timeout = (config.file.watchdog.motor_timeout.get() / period)
            .round()
            .max(0.0) as u64;
        let slot = |id| MotorSlot {
            id,
            ..Default::default()
        };
        Self {
            bus,
            motors: [
                slot(config.file.motors.hip.id),
                slot(config.file.motors.knee.id),
            ],
            steps: [
                Steps::of(&config.hip_ranges),
                Steps::of(&config.knee_ranges),
            ],
            protocols,
            transmission: tr,
            limits: Limits::new(
                &config.file.limits,
                [&config.hip_ranges, &config.knee_ranges],
                &tr,
            ),
            period,
            timeout_ticks: timeout.max(1),
            reply_wait: clock.reply_wait(),
            expect_replies: 0,
            writes: 0,
            faults: 0,
        }
    }

    fn snapshot(&self) -> HardwareState {
        let m = &self.motors;
        HardwareState {
            q: self.transmission.joint_angles([m[0].pos, m[1].pos]),
            dq: self.transmission.joint_rates([m[0].vel, m[1].vel]),
            motors: m.map(|s| MotorState {
                position: s.pos,
                velocity: s.vel,
                torque: s.torque,
                silent_ticks: s.silent_ticks,
                replies: s.replies_tick,
            }),
            faults: self.faults,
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

    /// Take in what is waiting (on a logical clock, wait for the replies the last write
    /// expects, each at most `reply_wait`); returns fault bits.
    fn receive(&mut self, now: u64) -> u32 {
        let mut bits = 0;
        let mut waited = 0;
        for _ in 0..32 {
            let timeout = if !self.reply_wait.is_zero() && waited < self.expect_replies {
                waited += 1;
                self.reply_wait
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

    /// Send one frame of motor `i`, counting the reply it asks for.
    fn send_counted(&mut self, i: usize, f: &CanFrame) -> u32 {
        match self.bus.send(f) {
            // A motor already past its watchdog is not waited for: its fault has latched.
            Ok(()) if self.motors[i].silent_ticks > self.timeout_ticks => 0,
            Ok(()) => {
                self.expect_replies += 1;
                0
            }
            Err(CanError::BusOff) => fault::BUS_OFF,
            Err(_) => fault::SEND_FAILED,
        }
    }

    /// Encode, pass through the output guard, send, then the poll requests. A frame the guard
    /// had to limit sets [`fault::OUTPUT_LIMIT`].
    fn send_commands(&mut self, cmds: &[MotorCommand; 2]) -> u32 {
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
        }
        for (i, f) in frames.iter().enumerate() {
            // Outstanding from now on, sent or not: a motor we cannot reach times out too.
            self.motors[i].pending = true;
            bits |= self.send_counted(i, f);
        }
        // Poll requests after every command, so each motor answers its command first.
        let mut polls = [CanFrame::default(); 2];
        for i in 0..2 {
            let m = &self.motors[i];
            let n = self.protocols[i].poll_frames(m.id, self.writes, m.error_suspect, &mut polls);
            for f in &polls[..n] {
                bits |= self.send_counted(i, f);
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
}

impl<B: CanBus> HardwareInterface for CanHardware<B> {
    fn on_configure(&mut self) -> Result<(), DriverError> {
        match self.bus.state() {
            BusState::Active | BusState::Warning => Ok(()),
            state => Err(DriverError::BusCheck { state }),
        }
    }

    fn on_activate(&mut self, stop: &dyn Fn() -> bool) -> Result<(), DriverError> {
        for i in 0..2 {
            let f = self.protocols[i].encode_special(self.motors[i].id, Special::Enable);
            self.bus.send(&f)?;
        }
        let t_start = crate::rt::now_ns();
        while !(self.motors[0].has_reply && self.motors[1].has_reply) {
            if stop() {
                return Err(DriverError::StoppedDuringStart);
            }
            if crate::rt::now_ns() - t_start > ACTIVATE_TIMEOUT_MS * 1_000_000 {
                let i = if self.motors[0].has_reply { 1 } else { 0 };
                return Err(DriverError::NoAnswer {
                    name: ["hip", "knee"][i],
                    id: self.motors[i].id,
                    timeout_ms: ACTIVATE_TIMEOUT_MS,
                });
            }
            match self.bus.recv_timeout(Duration::from_millis(5)) {
                Ok(Some(f)) => {
                    let _ = self.handle_frame(&f, crate::rt::now_ns(), false);
                }
                Ok(None) | Err(CanError::ErrorFrame { .. }) => {}
                Err(e) => return Err(DriverError::Bus(e)),
            }
        }
        Ok(())
    }

    fn read(&mut self, now: u64) -> HardwareState {
        for m in &mut self.motors {
            m.replies_tick = 0;
        }
        self.faults = self.receive(now);
        // Watchdog: reads that found a command unanswered, counted in reads the loop actually
        // made (so a late host tick, during which the motor had nothing to answer, does not
        // look like a silent motor).
        for m in &mut self.motors {
            if m.pending && m.replies_tick == 0 {
                m.silent_ticks += 1;
            }
        }
        self.snapshot()
    }

    fn write(&mut self, commands: &Commands) -> u32 {
        self.writes += 1;
        match commands {
            Commands::Motors(c) => self.send_commands(c),
            Commands::Disable => self.send_special(Special::Disable),
        }
    }

    fn on_deactivate(&mut self) {
        for _ in 0..OFF_REPEATS {
            let _ = self.send_special(Special::Disable);
        }
    }

    fn state(&self) -> HardwareState {
        self.snapshot()
    }

    fn reset_watchdogs(&mut self, now: u64) {
        for m in &mut self.motors {
            m.last_reply_ns = now;
            m.replies_tick = 0;
            m.silent_ticks = 0;
            m.pending = false;
        }
    }

    fn set_zero(&mut self) -> Result<(), DriverError> {
        for i in 0..2 {
            let f = self.protocols[i].encode_special(self.motors[i].id, Special::SetZero);
            self.bus.send(&f)?;
        }
        Ok(())
    }

    fn discard_input(&mut self) {
        while let Ok(Some(_)) = self.bus.recv_timeout(Duration::ZERO) {}
    }

    fn motor_side_gains(&self) -> [bool; 2] {
        [0, 1].map(|i| self.protocols[i].motor_side_gains())
    }

    fn motor_ranges(&self) -> [MotorRanges; 2] {
        [0, 1].map(|i| *self.protocols[i].ranges())
    }

    fn bus_state(&self) -> BusState {
        self.bus.state()
    }
}
