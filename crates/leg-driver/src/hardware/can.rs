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
    /// A fine angle (poll reply) is being carried forward, unrounded, rad (protocols whose
    /// command reply has a coarser angle, see [`MotorProtocol::angle_steps`]).
    fine: Option<f64>,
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
        if let (Some((coarse, grid)), Some(fine)) = (self.protocols[i].angle_steps(), m.fine) {
            // Carry the last fine angle forward with the mean of the two replies' speeds over
            // the time between them; trusted while it agrees with the reply's coarse angle.
            let dt = (now.saturating_sub(m.last_reply_ns) as f64 * 1e-9).clamp(0.0, 0.1);
            let carried = fine + 0.5 * (m.vel + r.velocity) * dt;
            if (carried - r.position).abs() <= coarse {
                m.fine = Some(carried);
                m.pos = (carried / grid).round() * grid;
            } else {
                m.fine = None;
            }
        }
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
                m.fine = Some(a);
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
            let n =
                self.protocols[i].poll_frames(m.id, i, self.writes, m.error_suspect, &mut polls);
            for f in &polls[..n] {
                bits |= self.send_counted(i, f);
            }
        }
        bits
    }

    /// Take in replies (not checked for jumps) until `ready` holds for both motors, polling
    /// `stop`; [`DriverError::NoAnswer`] naming a motor not ready [`ACTIVATE_TIMEOUT_MS`] after
    /// `t_start` (ns).
    fn await_motors(
        &mut self,
        stop: &dyn Fn() -> bool,
        t_start: u64,
        ready: fn(&MotorSlot) -> bool,
    ) -> Result<(), DriverError> {
        while !(ready(&self.motors[0]) && ready(&self.motors[1])) {
            if stop() {
                return Err(DriverError::StoppedDuringStart);
            }
            if crate::rt::now_ns() - t_start > ACTIVATE_TIMEOUT_MS * 1_000_000 {
                let i = if ready(&self.motors[0]) { 1 } else { 0 };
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
        self.await_motors(stop, t_start, |m| m.has_reply)?;
        // Protocols whose reply angle is coarse: read the fine angle once, so the start pose
        // (the soft start holds it) is fine too.
        for i in 0..2 {
            if let Some(f) = self.protocols[i].angle_request(self.motors[i].id) {
                self.bus.send(&f)?;
            } else {
                self.motors[i].fine = Some(self.motors[i].pos);
            }
        }
        self.await_motors(stop, t_start, |m| m.fine.is_some())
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

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::sync::{Arc, Mutex};

    use super::*;
    use crate::can::mock::mock_pair;
    use crate::control::torque_command;
    use crate::protocol::MotorReply;
    use crate::protocol::rmdx::RmdxProtocol;

    const DEG: f64 = std::f64::consts::PI / 180.0;

    fn rmdx_config() -> Config {
        let t = crate::config::SIM_CONFIG
            .replace("protocol = \"mit\"", "protocol = \"rmdx_v3\"")
            .replace("model = \"seed\"", "model = \"rmd_x10_v3_7\"");
        Config::from_str(&t, "test", None).unwrap()
    }

    /// RMD-X motors answering by hand on their own thread: each request is answered with the
    /// state in `state` (motor angles, rad; speeds, rad/s); `frames` counts the requests.
    struct Motors {
        state: Arc<Mutex<([f64; 2], [f64; 2])>>,
        frames: Arc<AtomicU64>,
        stop: Arc<AtomicBool>,
        thread: Option<std::thread::JoinHandle<()>>,
    }

    impl Drop for Motors {
        fn drop(&mut self) {
            self.stop.store(true, Ordering::Relaxed);
            if let Some(t) = self.thread.take() {
                let _ = t.join();
            }
        }
    }

    fn hardware(x0: [f64; 2], v0: [f64; 2]) -> (CanHardware<crate::can::mock::MockBus>, Motors) {
        let cfg = rmdx_config();
        let (host, mut far, _c) = mock_pair(64, 5);
        host.bind_current_thread();
        let state = Arc::new(Mutex::new((x0, v0)));
        let frames = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let p = RmdxProtocol::new(cfg.hip_ranges);
        let thread = {
            let (state, frames, stop) = (state.clone(), frames.clone(), stop.clone());
            std::thread::spawn(move || {
                far.bind_current_thread();
                while !stop.load(Ordering::Relaxed) {
                    let Ok(Some(f)) = far.recv_timeout(Duration::from_millis(2)) else {
                        continue;
                    };
                    frames.fetch_add(1, Ordering::Relaxed);
                    let id = p.command_target(&f).unwrap();
                    let (x, v) = *state.lock().unwrap();
                    let i = usize::from(id - 1);
                    let r = MotorReply {
                        motor_id: id,
                        position: x[i],
                        velocity: v[i],
                        torque: 0.0,
                        temperature: 30.0,
                        fault: 0,
                    };
                    let reply = if let Some((_, s)) = p.decode_special(&f) {
                        p.encode_special_reply(s, &r)
                    } else if let Some((_, poll)) = p.decode_poll(&f) {
                        p.encode_poll_reply(poll, &r).unwrap()
                    } else {
                        p.encode_reply(&r)
                    };
                    far.send(&reply).unwrap();
                }
            })
        };
        let protocols: [Box<dyn MotorProtocol>; 2] = [
            Box::new(RmdxProtocol::new(cfg.hip_ranges)),
            Box::new(RmdxProtocol::new(cfg.knee_ranges)),
        ];
        let hw = CanHardware::new(host, protocols, &cfg, &Clock::logical());
        let motors = Motors {
            state,
            frames,
            stop,
            thread: Some(thread),
        };
        (hw, motors)
    }

    #[test]
    fn rmdx_angles_stay_fine_between_the_interleaved_reads_on_four_frames_a_tick() {
        let x0 = [0.3, -0.5];
        // Moving at constant speed since before the start.
        let v = [0.7, -1.3];
        let (mut hw, motors) = hardware(x0, v);
        hw.on_configure().unwrap();
        hw.on_activate(&|| false).unwrap();
        // The start pose is the fine read, not the reply's whole degrees.
        for (m, x) in hw.state().motors.iter().zip(x0) {
            assert!(
                (m.position - x).abs() <= 0.005 * DEG + 1e-12,
                "{}",
                m.position
            );
        }
        hw.reset_watchdogs(0);
        let zero = torque_command(0.0);
        let (mut worst, mut whole) = (0.0_f64, 0);
        let before = motors.frames.load(Ordering::Relaxed);
        let mut per_tick = Vec::new();
        for k in 1..=400u64 {
            let t = k as f64 * 1e-3;
            let x = [x0[0] + v[0] * t, x0[1] + v[1] * t];
            *motors.state.lock().unwrap() = (x, v);
            let sent = motors.frames.load(Ordering::Relaxed);
            assert_eq!(hw.write(&Commands::Motors([zero, zero])), 0);
            let s = hw.read(k * 1_000_000);
            per_tick.push(motors.frames.load(Ordering::Relaxed) - sent);
            assert_eq!(s.faults, 0, "tick {k}");
            for (m, x) in s.motors.iter().zip(x) {
                worst = worst.max((m.position - x).abs());
                let lsb = m.position / (0.01 * DEG);
                assert!((lsb - lsb.round()).abs() < 1e-6, "on the 0.01 deg grid");
                if (m.position / DEG - (m.position / DEG).round()).abs() < 1e-9 {
                    whole += 1;
                }
            }
        }
        // Read to 0.005 deg, carried with speeds rounded to 1 deg/s for up to 20 ticks (an error
        // read takes every tenth turn), reported on the 0.01 deg grid.
        assert!(
            worst <= 0.02 * DEG,
            "carried angle off by {} deg",
            worst / DEG
        );
        assert!(whole < 20, "{whole} whole-degree angles");
        // Two commands a tick (their replies are the other two frames), and one motor's
        // angle or error read on one tick in five.
        assert!(per_tick.iter().all(|n| (2..=3).contains(n)), "{per_tick:?}");
        let total = motors.frames.load(Ordering::Relaxed) - before;
        assert_eq!(total, 400 * 2 + 80, "requests in 400 ticks");
    }

    #[test]
    fn a_carried_angle_that_leaves_the_reply_s_degree_falls_back_to_it() {
        let x0 = [0.3, -0.5];
        let (mut hw, motors) = hardware(x0, [0.0; 2]);
        hw.on_activate(&|| false).unwrap();
        hw.reset_watchdogs(0);
        let zero = torque_command(0.0);
        // The hip is moved by 3 deg while its speed reads zero: the carried angle cannot follow.
        let x = [x0[0] + 3.0 * DEG, x0[1]];
        *motors.state.lock().unwrap() = (x, [0.0; 2]);
        let mut fell_back = None;
        let mut fine_again = None;
        for k in 1..=30u64 {
            hw.write(&Commands::Motors([zero, zero]));
            let p = hw.read(k * 1_000_000).motors[0].position;
            if fell_back.is_none() && (p / DEG - (p / DEG).round()).abs() < 1e-9 {
                fell_back = Some(k);
            }
            if fell_back.is_some() && (p - x[0]).abs() <= 0.005 * DEG + 1e-12 {
                fine_again = Some(k);
                break;
            }
        }
        assert_eq!(fell_back, Some(1), "the reply's whole degrees at once");
        // The next 0x92 read of the hip (tick 10 is its error read; 20 its angle read).
        assert!(fine_again.is_some_and(|k| k <= 21), "{fine_again:?}");
    }
}
