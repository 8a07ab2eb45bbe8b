//! The hardware interface of the loop, in the shape of ros2_control's: lifecycle callbacks
//! outside the real-time loop ([`HardwareInterface::on_configure`],
//! [`HardwareInterface::on_activate`], [`HardwareInterface::on_deactivate`]) and two real-time
//! calls inside it ([`HardwareInterface::read`] and [`HardwareInterface::write`]).
//!
//! Lifecycle, and what each transition may touch:
//! - unconfigured -> configured (`on_configure`): checks the link (CAN controller state); sends
//!   nothing. On failure nothing was sent.
//! - configured -> active (`on_activate`): sends Enable and waits for every motor's first reply
//!   (the start pose). On failure the caller sends Disable (`on_deactivate`), since an Enable
//!   may have gone out.
//! - active: `read(now)` takes in what arrived (replies, errors) and returns the state;
//!   `write(commands)` encodes, passes every frame through the output guard
//!   ([`crate::safety`]) and sends. Neither allocates, locks or blocks beyond the bus itself.
//! - active -> inactive (`on_deactivate`): Disable, a few times, best effort. Always safe to
//!   call.
//!
//! Backends: [`can::CanHardware`] over any [`crate::can::CanBus`]: SocketCAN on the robot; the
//! in-process mock bus with the simulated motors ([`crate::sim`]) on their own thread at its
//! other end for `leg-driver run --sim` (the same protocol bytes as on the robot); the
//! simulator in the loop's own thread ([`sim::SimBus`]: the same motors and plant driven
//! synchronously, for runs that depend on nothing but their inputs); or a real interface with
//! `leg-driver emulate` answering.

pub mod can;
pub mod sim;

use crate::can::BusState;
use crate::driver::DriverError;
use crate::protocol::{MotorCommand, MotorRanges};

/// What the host knows of one motor (motor output side).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorState {
    /// Position, rad.
    pub position: f64,
    /// Velocity, rad/s.
    pub velocity: f64,
    /// Torque the motor reports, N m.
    pub torque: f64,
    /// Consecutive reads with a command outstanding and no reply (the watchdog's count).
    pub silent_ticks: u64,
    /// Command replies taken in by the last read.
    pub replies: u16,
}

/// The state one [`HardwareInterface::read`] returns.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HardwareState {
    /// Joint angles (hip, knee), rad, through the transmission.
    pub q: [f64; 2],
    /// Joint rates, rad/s.
    pub dq: [f64; 2],
    /// Hip and knee motors.
    pub motors: [MotorState; 2],
    /// Fault bits of the read ([`crate::record::fault`]: bus, frames, implausible replies,
    /// motor-reported faults).
    pub faults: u32,
}

/// What one [`HardwareInterface::write`] sends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Commands {
    /// One command per motor (hip, knee), motor output units.
    Motors([MotorCommand; 2]),
    /// Disable both motors (no torque).
    Disable,
}

/// A robot's motors as the loop sees them (see the module docs for the lifecycle).
pub trait HardwareInterface: Send {
    /// Check the link before anything is sent; nothing is sent.
    fn on_configure(&mut self) -> Result<(), DriverError>;
    /// Enable the motors and wait for every motor's first reply; `stop` is polled meanwhile
    /// and, when true, ends the wait with [`DriverError::StoppedDuringStart`].
    fn on_activate(&mut self, stop: &dyn Fn() -> bool) -> Result<(), DriverError>;
    /// Take in what arrived since the last read, as of `now` (ns on the loop's clock), and
    /// return the state. Real-time: no allocation.
    fn read(&mut self, now: u64) -> HardwareState;
    /// Encode, guard and send `commands`; returns fault bits (send failures,
    /// [`crate::record::fault::OUTPUT_LIMIT`] when the guard limited a frame). Real-time.
    fn write(&mut self, commands: &Commands) -> u32;
    /// Disable the motors (best effort; errors are ignored).
    fn on_deactivate(&mut self);
    /// The state as of the last read, without I/O.
    fn state(&self) -> HardwareState;
    /// Restart the watchdogs at `now` (ns): nothing is outstanding.
    fn reset_watchdogs(&mut self, now: u64);
    /// Set the motors' current positions as their zero (bring-up only).
    fn set_zero(&mut self) -> Result<(), DriverError>;
    /// Drop whatever arrived without decoding it (the stop after a panic).
    fn discard_input(&mut self);
    /// Whether each motor runs its own PD law (the command carries gains and targets).
    fn motor_side_gains(&self) -> [bool; 2];
    /// The motors' value ranges (hip, knee).
    fn motor_ranges(&self) -> [MotorRanges; 2];
    /// The link's controller state.
    fn bus_state(&self) -> BusState;
}
