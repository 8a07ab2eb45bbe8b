//! Hardware in the loop on a desk: simulated motors behind the mock CAN bus.
//!
//! [`SimMotors`] runs on its own thread. It decodes the driver's frames with the same protocol
//! code, keeps each motor's mode and last command (as motor firmware does), applies the
//! motor-side law `tau_m = kp (p_des - p) + kd (v_des - v) + t_ff` (clamped to the motor's
//! torque range, zero when the motor is disabled), maps motor torques to joint torques through
//! the transmission, steps the plant one control period, and answers each command with a reply
//! frame. It also publishes the simulated load cell and the simulator's ground truth.
//!
//! The plant is behind [`SimPlant`]: [`LegSimPlant`] is the rapier simulator
//! (`leg_sim::Plant`); [`FreeJoints`] is a small analytic model for tests.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use leg_model::Robot;

use crate::can::mock::MockBus;
use crate::can::{CanBus, CanError, CanFrame};
use crate::latest::Latest;
use crate::protocol::{MotorCommand, MotorProtocol, MotorReply, Special};
use crate::rt::now_ns;
use crate::transmission::Transmission;

/// One simulator step's output.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SimOutput {
    /// Joint angles, rad.
    pub q: [f64; 2],
    /// Joint velocities, rad/s.
    pub dq: [f64; 2],
    /// Vertical GRF the load cell would measure, N.
    pub grf_measured: f64,
    /// True vertical GRF, N.
    pub grf: f64,
    /// Horizontal GRF, N.
    pub grf_x: f64,
    /// Base height above ground, m.
    pub z: f64,
    /// Foot in contact.
    pub contact: bool,
}

/// A plant the simulated motors drive.
pub trait SimPlant: Send {
    /// Apply joint torques (N m) for one control period.
    fn step(&mut self, tau: [f64; 2]) -> SimOutput;
    /// The current output without stepping.
    fn output(&self) -> SimOutput;
}

/// The rapier simulator of `leg-sim` with its sensor model: the motors see the measured joint
/// state (state delay, encoder noise) and the load cell the measured GRF (lag, noise).
pub struct LegSimPlant {
    plant: leg_sim::Plant,
    sensors: leg_sim::Sensors,
    last: SimOutput,
}

impl LegSimPlant {
    /// The leg standing still at hip height `h0` (m), with the robot's effects; sensor noise
    /// seeded by `seed`.
    pub fn new(robot: &Robot, h0: f64, seed: u64) -> Result<Self, leg_sim::SimError> {
        Self::with_plant(leg_sim::Plant::new(robot, h0)?, robot, seed)
    }

    /// The leg lifted ([`leg_sim::Plant::lifted`]: the carriage held on a stop, the foot never
    /// touching) at rest at joint angles `q0` (rad), with the robot's effects; sensor noise
    /// seeded by `seed`.
    pub fn lifted(robot: &Robot, q0: [f64; 2], seed: u64) -> Result<Self, leg_sim::SimError> {
        let plant = leg_sim::Plant::lifted(robot, q0, leg_sim::PlantConfig::default())?;
        Self::with_plant(plant, robot, seed)
    }

    /// `plant` with the robot's sensing effects (noise seeded by `seed`), its first reading taken.
    fn with_plant(
        plant: leg_sim::Plant,
        robot: &Robot,
        seed: u64,
    ) -> Result<Self, leg_sim::SimError> {
        let mut sensors = leg_sim::Sensors::new(&robot.effects, robot.control_period, seed)?;
        let s = plant.state();
        let m = sensors.measure(&s);
        let last = Self::convert(&s, &m);
        Ok(Self {
            plant,
            sensors,
            last,
        })
    }

    fn convert(s: &leg_sim::PlantState, m: &leg_sim::Measured) -> SimOutput {
        SimOutput {
            q: m.q,
            dq: m.dq,
            grf_measured: m.grf,
            grf: s.grf[1],
            grf_x: s.grf[0],
            z: s.z,
            contact: s.contact,
        }
    }
}

impl SimPlant for LegSimPlant {
    fn step(&mut self, tau: [f64; 2]) -> SimOutput {
        let s = self.plant.step(tau);
        let m = self.sensors.measure(&s);
        self.last = Self::convert(&s, &m);
        self.last
    }
    fn output(&self) -> SimOutput {
        self.last
    }
}

/// Two independent damped joints with inertia and no ground (for tests): `I ddq = tau - b dq`.
#[derive(Debug, Clone)]
pub struct FreeJoints {
    /// Joint angles, rad.
    pub q: [f64; 2],
    /// Joint velocities, rad/s.
    pub dq: [f64; 2],
    /// Inertia per joint, kg m^2.
    pub inertia: f64,
    /// Viscous damping, N m s/rad.
    pub damping: f64,
    /// Step, s.
    pub dt: f64,
}

impl FreeJoints {
    /// At rest at `q`.
    pub fn new(q: [f64; 2], dt: f64) -> Self {
        Self {
            q,
            dq: [0.0; 2],
            inertia: 0.02,
            damping: 0.05,
            dt,
        }
    }
}

impl SimPlant for FreeJoints {
    #[allow(clippy::needless_range_loop)] // hip/knee arrays indexed in parallel
    fn step(&mut self, tau: [f64; 2]) -> SimOutput {
        for i in 0..2 {
            let t = if tau[i].is_finite() { tau[i] } else { 0.0 };
            let dd = (t - self.damping * self.dq[i]) / self.inertia;
            self.dq[i] += dd * self.dt;
            self.q[i] += self.dq[i] * self.dt;
        }
        self.output()
    }
    fn output(&self) -> SimOutput {
        SimOutput {
            q: self.q,
            dq: self.dq,
            grf_measured: 0.0,
            grf: 0.0,
            grf_x: 0.0,
            z: f64::NAN,
            contact: false,
        }
    }
}

/// Shared outputs of the simulated motors.
#[derive(Debug, Default)]
pub struct SimShared {
    /// Largest absolute joint torque the motors applied so far, N m (hip, knee; `f64` bits):
    /// what the motors decoded from the wire, through their own law and saturation, mapped
    /// through the transmission. Read with [`SimShared::max_applied`].
    pub max_applied_bits: [AtomicU64; 2],
    /// Whether each motor is enabled (hip, knee): set by Enable, cleared by Disable.
    pub enabled: [AtomicBool; 2],
    /// Plant steps in which the motors applied what they decoded (enabled or not).
    pub commands: AtomicU64,
    /// External joint torque added to the plant, N m (hip, knee; `f64` bits): tests push a
    /// joint past its limits with it. Set with [`SimShared::set_disturbance`].
    pub disturbance_bits: [AtomicU64; 2],
    /// Simulated load cell: force (N) and raw (NaN).
    pub loadcell: Arc<Latest<2>>,
    /// Ground truth: `[grf, grf_x, z, contact]`.
    pub truth: Arc<Latest<4>>,
    /// Plant steps taken.
    pub steps: AtomicU64,
    /// Frames the motors could not decode.
    pub bad_frames: AtomicU64,
    /// Set to make a motor report fault code 1 in its replies (index 0 hip, 1 knee).
    pub inject_fault: [AtomicBool; 2],
    /// Set to make the simulated load cell report NaN (tests NaN handling downstream).
    pub inject_nan: AtomicBool,
    /// Stop the thread.
    pub stop: AtomicBool,
}

impl SimShared {
    /// Largest absolute joint torque the motors applied so far, N m (hip, knee).
    pub fn max_applied(&self) -> [f64; 2] {
        [0, 1].map(|i| f64::from_bits(self.max_applied_bits[i].load(Ordering::Relaxed)))
    }

    /// Add an external joint torque (N m, hip and knee) to the plant from the next step on.
    pub fn set_disturbance(&self, tau: [f64; 2]) {
        for (b, t) in self.disturbance_bits.iter().zip(tau) {
            b.store(t.to_bits(), Ordering::Relaxed);
        }
    }

    fn record_applied(&self, tau: [f64; 2]) {
        for (b, t) in self.max_applied_bits.iter().zip(tau) {
            // Non-negative floats order as their bit patterns; NaN (all bits high) sorts last.
            let a = if t.is_nan() { f64::INFINITY } else { t.abs() };
            b.fetch_max(a.to_bits(), Ordering::Relaxed);
        }
        self.commands.fetch_add(1, Ordering::Relaxed);
    }
}

/// Settings of the simulated motors.
pub struct SimMotorsSetup {
    /// The bus end on the motors' side.
    pub bus: MockBus,
    /// Protocols of hip and knee motors.
    pub protocols: [Box<dyn MotorProtocol>; 2],
    /// CAN ids of hip and knee motors.
    pub ids: [u8; 2],
    /// The transmission (same as the driver's).
    pub transmission: Transmission,
    /// The plant.
    pub plant: Box<dyn SimPlant>,
    /// Control period, s.
    pub period: f64,
    /// Time stamps: `Some(clock)` uses the driver's logical clock (fast runs, ns), `None` the
    /// monotonic clock.
    pub logical_clock: Option<Arc<AtomicU64>>,
    /// SCHED_FIFO priority for the simulated motors' thread (real-time runs), if any.
    pub realtime_priority: Option<i32>,
    /// Motor torques of the last step, N m (reported in the replies).
    pub motor_torque: [f64; 2],
}

/// Start the simulated motors on their own thread.
pub fn spawn_sim_motors(
    setup: SimMotorsSetup,
    shared: Arc<SimShared>,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("sim-motors".into())
        .spawn(move || run_sim_motors(setup, shared))
}

fn run_sim_motors(setup: SimMotorsSetup, shared: Arc<SimShared>) {
    setup.bus.bind_current_thread();
    if let Some(p) = setup.realtime_priority {
        // Best effort: without it the simulated motors answer late on a busy machine.
        let _ = crate::rt::set_thread_fifo(p);
    }
    let mut m = SimMotors::new(setup, shared);
    loop {
        // A stop is honoured once no frame is waiting, so the last frames the driver sent
        // (its Disable) are still acted on.
        let frame = match m.s.bus.recv_timeout(Duration::from_millis(20)) {
            Ok(Some(f)) => f,
            _ if m.shared.stop.load(Ordering::Relaxed) => break,
            Ok(None) | Err(CanError::ErrorFrame { .. }) => continue,
            Err(CanError::BusOff) => {
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
            Err(_) => continue,
        };
        m.handle(&frame);
    }
}

/// The simulated motors' firmware and plant, driven frame by frame: on their own thread
/// ([`spawn_sim_motors`]) or in the caller's ([`SimMotors::pump`], see
/// [`crate::hardware::sim::SimBus`]).
pub struct SimMotors {
    s: SimMotorsSetup,
    shared: Arc<SimShared>,
    enabled: [bool; 2],
    last: [Option<MotorCommand>; 2],
    fresh: [bool; 2],
    out: SimOutput,
}

impl SimMotors {
    /// The motors of `setup`, at rest and disabled; publishes the plant's first output.
    pub fn new(setup: SimMotorsSetup, shared: Arc<SimShared>) -> Self {
        let out = setup.plant.output();
        let m = Self {
            s: setup,
            shared,
            enabled: [false; 2],
            last: [None; 2],
            fresh: [false; 2],
            out,
        };
        m.publish();
        m
    }

    /// Act on every frame waiting on the motors' end of the bus, without waiting.
    pub fn pump(&mut self) {
        while let Ok(Some(f)) = self.s.bus.recv_timeout(Duration::ZERO) {
            self.handle(&f);
        }
    }

    fn publish(&self) {
        let stamp = match &self.s.logical_clock {
            Some(c) => c.load(Ordering::Acquire),
            None => now_ns(),
        };
        let out = &self.out;
        self.shared
            .loadcell
            .publish([out.grf_measured, f64::NAN], stamp);
        self.shared.truth.publish(
            [
                out.grf,
                out.grf_x,
                out.z,
                if out.contact { 1.0 } else { 0.0 },
            ],
            stamp,
        );
    }

    fn step_and_reply(&mut self) {
        self.out = step(
            &mut self.s,
            &self.enabled,
            &self.last,
            &self.out,
            &self.shared,
        );
        self.publish();
        reply_all(&mut self.s, &mut self.fresh, &self.out, &self.shared);
    }

    /// Act on one frame as the motors' firmware does: Enable, Disable and set-zero; read
    /// requests answered at once; a command kept until both motors have one, then the plant
    /// steps and both answer.
    pub fn handle(&mut self, frame: &CanFrame) {
        let (s, shared) = (&mut self.s, &*self.shared);
        // Route by the protocol's addressing (MIT: CAN id = motor id; RMD-X: 0x140 + id).
        let Some(i) = (0..2).find(|&i| s.protocols[i].command_target(frame) == Some(s.ids[i]))
        else {
            shared.bad_frames.fetch_add(1, Ordering::Relaxed);
            return;
        };
        let proto = &s.protocols[i];
        if let Some((_, sp)) = proto.decode_special(frame) {
            match sp {
                Special::Enable => self.enabled[i] = true,
                Special::Disable => {
                    self.enabled[i] = false;
                    self.last[i] = None;
                }
                Special::SetZero => {}
            }
            shared.enabled[i].store(self.enabled[i], Ordering::Relaxed);
            reply(s, i, &self.out, shared, Some(sp));
            return;
        }
        // A read request (RMD-X 0x92 angle, 0x9A error flags): answered at once with the state
        // the motor has now, as firmware does.
        if let Some((_, poll)) = proto.decode_poll(frame) {
            let r = motor_state(s, i, &self.out, shared);
            if let Some(f) = s.protocols[i].encode_poll_reply(poll, &r) {
                let _ = s.bus.send(&f);
            }
            return;
        }
        let Some((_, cmd)) = proto.decode_command(frame) else {
            shared.bad_frames.fetch_add(1, Ordering::Relaxed);
            return;
        };
        if self.fresh[i] {
            // A new tick's command arrived before the other motor's: the other motor keeps its
            // last command (as firmware does) and the plant steps now.
            self.step_and_reply();
        }
        self.last[i] = Some(cmd);
        self.fresh[i] = true;
        if self.fresh[0] && self.fresh[1] {
            self.step_and_reply();
        }
    }
}

fn step(
    s: &mut SimMotorsSetup,
    enabled: &[bool; 2],
    last: &[Option<MotorCommand>; 2],
    out: &SimOutput,
    shared: &SimShared,
) -> SimOutput {
    let mp = s.transmission.motor_angles(out.q);
    let mv = s.transmission.motor_rates(out.dq);
    let mut tm = [0.0; 2];
    for i in 0..2 {
        if let (true, Some(c)) = (enabled[i], last[i]) {
            let r = s.protocols[i].ranges();
            let t = c.kp * (c.p_des - mp[i]) + c.kd * (c.v_des - mv[i]) + c.t_ff;
            tm[i] = if t.is_finite() {
                t.clamp(r.t_min, r.t_max)
            } else {
                0.0
            };
        }
    }
    let tau = s.transmission.joint_torques(tm);
    shared.record_applied(tau);
    let dist = [0, 1].map(|i| f64::from_bits(shared.disturbance_bits[i].load(Ordering::Relaxed)));
    let mut o = s.plant.step([tau[0] + dist[0], tau[1] + dist[1]]);
    if shared.inject_nan.load(Ordering::Relaxed) {
        o.grf_measured = f64::NAN;
    }
    s.motor_torque = tm;
    shared.steps.fetch_add(1, Ordering::Relaxed);
    o
}

#[allow(clippy::needless_range_loop)] // hip/knee arrays indexed in parallel
fn reply_all(s: &mut SimMotorsSetup, fresh: &mut [bool; 2], out: &SimOutput, shared: &SimShared) {
    for i in 0..2 {
        if fresh[i] {
            reply(s, i, out, shared, None);
        }
        fresh[i] = false;
    }
}

/// What motor `i` reports in the plant state `out`.
fn motor_state(s: &SimMotorsSetup, i: usize, out: &SimOutput, shared: &SimShared) -> MotorReply {
    let mp = s.transmission.motor_angles(out.q);
    let mv = s.transmission.motor_rates(out.dq);
    let fault = if shared.inject_fault[i].load(Ordering::Relaxed) {
        1
    } else {
        0
    };
    MotorReply {
        motor_id: s.ids[i],
        position: mp[i],
        velocity: mv[i],
        torque: s.motor_torque[i],
        temperature: if fault != 0 { 40.0 } else { f64::NAN },
        fault,
    }
}

/// Answer a command (`special = None`) or a special request the way the protocol's motors do.
fn reply(
    s: &mut SimMotorsSetup,
    i: usize,
    out: &SimOutput,
    shared: &SimShared,
    special: Option<Special>,
) {
    let r = motor_state(s, i, out, shared);
    let f = match special {
        Some(sp) => s.protocols[i].encode_special_reply(sp, &r),
        None => s.protocols[i].encode_reply(&r),
    };
    let _ = s.bus.send(&f);
}
