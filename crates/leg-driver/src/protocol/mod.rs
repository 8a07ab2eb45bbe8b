//! Motor protocols behind one trait. Adding a protocol is one new module implementing
//! [`MotorProtocol`] plus one arm in [`ProtocolKind`].
//!
//! Protocols: [`mit`] (MIT Mini Cheetah actuator protocol, position/velocity/gains/torque in one
//! frame) and [`rmdx`] (MyActuator RMD-X, CAN protocol of the V3 driver, torque command only).

pub mod mit;
pub mod rmdx;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::can::CanFrame;

/// Value ranges of one motor model as its firmware encodes them (motor output side).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorRanges {
    /// Position range, rad (`p_min < p_max`).
    pub p_min: f64,
    /// Upper end of the position range, rad.
    pub p_max: f64,
    /// Velocity range, rad/s.
    pub v_min: f64,
    /// Upper end of the velocity range, rad/s.
    pub v_max: f64,
    /// Torque range, N m.
    pub t_min: f64,
    /// Upper end of the torque range, N m.
    pub t_max: f64,
    /// Upper end of the position-gain range, N m/rad (lower end 0).
    pub kp_max: f64,
    /// Upper end of the velocity-gain range, N m s/rad (lower end 0).
    pub kd_max: f64,
    /// Torque constant of the motor itself (rotor side), N m/A: torque per ampere of q-axis
    /// current before the gearbox. Protocols that command a current (`rmdx_v3`) need it; MIT
    /// models leave it out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub torque_constant: Option<f64>,
    /// Reduction ratio of the actuator's gearbox (rotor turns per output turn). With
    /// `torque_constant` it gives the output torque per ampere, `torque_constant * gear_ratio`
    /// (N m/A, ideal gearbox). Not the `[transmission]` ratio: that one is outside the actuator.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gear_ratio: Option<f64>,
}

impl MotorRanges {
    /// Check the ranges are finite and ordered; errors name the offending field under `path`.
    pub fn validate(&self, path: &str) -> Result<(), String> {
        let pairs = [
            ("p_min", self.p_min, "p_max", self.p_max),
            ("v_min", self.v_min, "v_max", self.v_max),
            ("t_min", self.t_min, "t_max", self.t_max),
            ("kp_max", 0.0, "kp_max", self.kp_max),
            ("kd_max", 0.0, "kd_max", self.kd_max),
        ];
        for (lo_name, lo, hi_name, hi) in pairs {
            if !lo.is_finite() || !hi.is_finite() {
                return Err(format!("{path}.{lo_name}/{hi_name}: must be finite"));
            }
            if lo >= hi {
                return Err(format!(
                    "{path}.{hi_name}: limits out of order ({lo_name} = {lo} must be below {hi_name} = {hi})"
                ));
            }
        }
        for (name, v) in [
            ("torque_constant", self.torque_constant),
            ("gear_ratio", self.gear_ratio),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v > 0.0)
            {
                return Err(format!("{path}.{name}: {v} must be finite and positive"));
            }
        }
        Ok(())
    }

    /// Output torque per ampere of q-axis current, N m/A (`torque_constant * gear_ratio`), when
    /// both are given.
    pub fn output_torque_per_amp(&self) -> Option<f64> {
        match (self.torque_constant, self.gear_ratio) {
            (Some(k), Some(n)) => Some(k * n),
            _ => None,
        }
    }
}

/// Built-in motor models: `(name, ranges, description)`. The RMD-X models and the sources of
/// their numbers are described in [`rmdx`].
pub fn builtin_motor_models() -> [(&'static str, MotorRanges, &'static str); 5] {
    [
        (
            "seed",
            MotorRanges {
                p_min: -12.5,
                p_max: 12.5,
                v_min: -45.0,
                v_max: 45.0,
                t_min: -45.0,
                t_max: 45.0,
                kp_max: 500.0,
                kd_max: 5.0,
                torque_constant: None,
                gear_ratio: None,
            },
            "the seed robot's actuator: gear ratio 9, 13 N m nominal, 45 N m peak (torque range = peak)",
        ),
        (
            "mini_cheetah",
            MotorRanges {
                p_min: -12.5,
                p_max: 12.5,
                v_min: -65.0,
                v_max: 65.0,
                t_min: -18.0,
                t_max: 18.0,
                kp_max: 500.0,
                kd_max: 5.0,
                torque_constant: None,
                gear_ratio: None,
            },
            "MIT Mini Cheetah actuator (6:1), firmware defaults",
        ),
        (
            "ak80_9",
            MotorRanges {
                p_min: -12.5,
                p_max: 12.5,
                v_min: -50.0,
                v_max: 50.0,
                t_min: -18.0,
                t_max: 18.0,
                kp_max: 500.0,
                kd_max: 5.0,
                torque_constant: None,
                gear_ratio: None,
            },
            "CubeMars/T-Motor AK80-9 in MIT mode (9:1)",
        ),
        (
            "rmd_x10_v3_7",
            rmdx::RMD_X10_V3_7,
            "MyActuator RMD-X10 1:7 V3 (now X10-40), protocol rmdx_v3: 40 N m peak, kt 0.32 N m/A x 7",
        ),
        (
            "rmd_x8_pro_9",
            rmdx::RMD_X8_PRO_9,
            "MyActuator RMD-X8-Pro 1:9 (now X8-25), protocol rmdx_v3: 25 N m peak, 2.6 N m/A at the output",
        ),
    ]
}

/// One command to one motor, in motor output units. With the paper's host-side PD, `kp = kd =
/// 0` and the torque goes in `t_ff`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorCommand {
    /// Desired position, rad.
    pub p_des: f64,
    /// Desired velocity, rad/s.
    pub v_des: f64,
    /// Motor-side position gain, N m/rad.
    pub kp: f64,
    /// Motor-side velocity gain, N m s/rad.
    pub kd: f64,
    /// Feed-forward torque, N m.
    pub t_ff: f64,
}

/// One decoded reply from a motor.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorReply {
    /// The motor id found in the reply.
    pub motor_id: u8,
    /// Position, rad.
    pub position: f64,
    /// Velocity, rad/s.
    pub velocity: f64,
    /// Torque (or current scaled to torque), N m.
    pub torque: f64,
    /// Winding temperature, degrees Celsius, when the reply carries it (else NaN).
    pub temperature: f64,
    /// Motor fault code (0 = none), when the reply carries it.
    pub fault: u8,
}

/// A frame that could not be decoded. Carries no heap data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum DecodeError {
    /// Payload length not one the protocol uses.
    #[error("reply has {0} bytes")]
    BadLength(u8),
    /// The frame id or the id inside the payload is not one of ours.
    #[error("reply from unknown motor id {0}")]
    UnknownId(u32),
    /// A decoded value is out of the motor's range (only possible with corrupted ranges or, for
    /// protocols that send plain integers, corrupted frames).
    #[error("reply value out of range")]
    OutOfRange,
    /// The reply's command byte is not one the protocol answers a request of ours with.
    #[error("reply with unexpected command byte {0:#04x}")]
    BadCommand(u8),
    /// A valid acknowledgement that carries no motor state (e.g. the echo of a motor-off
    /// request); not an error, there is just nothing to update.
    #[error("acknowledgement {0:#04x} without motor state")]
    Acknowledge(u8),
}

/// What a poll reply (an answer to a [`MotorProtocol::poll_frames`] request) carries: state the
/// command's reply lacks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PollReply {
    /// A finer output-shaft angle than the command reply's, rad.
    Angle(f64),
    /// The motor's error flags (0 = none; the protocol's own bit meanings).
    Errors(u16),
}

/// A request a protocol sends next to its command (see [`MotorProtocol::poll_frames`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Poll {
    /// Read the fine angle.
    Angle,
    /// Read the error flags.
    Errors,
}

/// Special frames every protocol has in some form.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Special {
    /// Enable the motor (enter closed-loop control).
    Enable,
    /// Disable the motor (no torque).
    Disable,
    /// Set the current position as the encoder zero.
    SetZero,
}

/// A motor protocol: pack commands into frames, decode replies. Implementations are plain data
/// and must not allocate.
pub trait MotorProtocol: Send {
    /// Human-readable name.
    fn name(&self) -> &'static str;
    /// The frame that sends `cmd` to motor `id` (values clamped to the motor's ranges).
    fn encode_command(&self, id: u8, cmd: &MotorCommand) -> CanFrame;
    /// The frame for a special request to motor `id`.
    fn encode_special(&self, id: u8, special: Special) -> CanFrame;
    /// Decode a reply frame.
    fn decode_reply(&self, frame: &CanFrame) -> Result<MotorReply, DecodeError>;
    /// The command `frame` carries (for the simulated motor and for tests); `None` for special
    /// frames.
    fn decode_command(&self, frame: &CanFrame) -> Option<(u8, MotorCommand)>;
    /// The special request `frame` carries, if any.
    fn decode_special(&self, frame: &CanFrame) -> Option<(u8, Special)>;
    /// Encode a reply (for the simulated motor and for tests).
    fn encode_reply(&self, reply: &MotorReply) -> CanFrame;
    /// What a motor answers to `special` (for the simulated motor): by default a state reply,
    /// as MIT firmware does; protocols whose motors echo the request override it.
    fn encode_special_reply(&self, special: Special, reply: &MotorReply) -> CanFrame {
        let _ = special;
        self.encode_reply(reply)
    }
    /// The motor id a host-to-motor frame (command or special) is addressed to, judged by the
    /// frame id (and the payload where the protocol puts the id there); `None` when the frame
    /// is not addressed to a motor of this protocol. The simulated motors route frames by it.
    fn command_target(&self, frame: &CanFrame) -> Option<u8>;
    /// The motor id a motor-to-host frame comes from, judged without decoding the values;
    /// `None` when it cannot be a reply of this protocol. The driver routes replies by it.
    fn reply_source(&self, frame: &CanFrame) -> Option<u8>;
    /// Whether the command frame carries motor-side gains (`kp`, `kd`, `p_des`, `v_des`). When
    /// false only `t_ff` reaches the motor: motor-side PD is refused at configuration time and
    /// the driver's damping runs on the host.
    fn motor_side_gains(&self) -> bool;
    /// The motor's value ranges.
    fn ranges(&self) -> &MotorRanges;
    /// Requests to send to motor `id` on tick `tick` after every motor's command, for state the
    /// command's reply lacks (RMD-X: the 0.01 deg angle and the error flags at a fraction of the
    /// ticks, the error flags also whenever `errors_now`, to confirm a reported error); `slot`
    /// is the motor's place on the bus (0 hip, 1 knee), so that motors are polled on different
    /// ticks. Written into `out`, returns how many. Default: none.
    fn poll_frames(
        &self,
        id: u8,
        slot: usize,
        tick: u64,
        errors_now: bool,
        out: &mut [CanFrame; 2],
    ) -> usize {
        let _ = (id, slot, tick, errors_now, out);
        0
    }
    /// When the command reply's angle is coarser than the angle a poll reads (RMD-X: whole
    /// degrees against 0.01 deg), the two steps `(reply, poll)`, rad: between poll reads the host
    /// carries the polled angle forward with the replies' speeds, on the poll's grid, as long as
    /// it stays within one reply step of the reply's angle. `None` (default): the reply's angle
    /// is the finest there is.
    fn angle_steps(&self) -> Option<(f64, f64)> {
        None
    }
    /// The request that reads motor `id`'s fine angle (see [`MotorProtocol::angle_steps`]); the
    /// driver sends it once at activation so the start pose is read finely. Default: none.
    fn angle_request(&self, id: u8) -> Option<CanFrame> {
        let _ = id;
        None
    }
    /// Decode a reply to a poll request: `None` when `frame` is not one (then it is a command
    /// reply for [`MotorProtocol::decode_reply`]), `Some(Err)` when it is one but malformed.
    fn decode_poll_reply(&self, frame: &CanFrame) -> Option<Result<PollReply, DecodeError>> {
        let _ = frame;
        None
    }
    /// The poll request `frame` carries (for the simulated motor), if any.
    fn decode_poll(&self, frame: &CanFrame) -> Option<(u8, Poll)> {
        let _ = frame;
        None
    }
    /// What a motor in state `reply` answers to `poll` (for the simulated motor); `None` when
    /// the protocol has no such request.
    fn encode_poll_reply(&self, poll: Poll, reply: &MotorReply) -> Option<CanFrame> {
        let _ = (poll, reply);
        None
    }
}

/// The protocols the driver knows, by configuration name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProtocolKind {
    /// MIT Mini Cheetah actuator protocol ([`mit::MitProtocol`]).
    Mit,
    /// MyActuator RMD-X, CAN protocol of the V3 driver, torque command 0xA1
    /// ([`rmdx::RmdxProtocol`]); configuration name `rmdx_v3`.
    RmdxV3,
}

/// Why a motor does not fit a protocol: the field (relative to the motor, `id`, or to its
/// model, e.g. `torque_constant`) and the reason.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MotorMismatch {
    /// `true`: the field is the motor's (`motors.NAME.id`); `false`: its model's.
    pub on_motor: bool,
    /// Field name.
    pub field: &'static str,
    /// What is wrong.
    pub reason: String,
}

impl ProtocolKind {
    /// Build the protocol for one motor with its ranges.
    pub fn build(self, ranges: MotorRanges) -> Box<dyn MotorProtocol> {
        match self {
            ProtocolKind::Mit => Box::new(mit::MitProtocol::new(ranges)),
            ProtocolKind::RmdxV3 => Box::new(rmdx::RmdxProtocol::new(ranges)),
        }
    }

    /// Configuration name (as written in `motors.protocol`).
    pub fn name(self) -> &'static str {
        match self {
            ProtocolKind::Mit => "mit",
            ProtocolKind::RmdxV3 => "rmdx_v3",
        }
    }

    /// Whether the protocol can send motor-side gains (see [`MotorProtocol::motor_side_gains`]).
    pub fn motor_side_gains(self) -> bool {
        match self {
            ProtocolKind::Mit => true,
            ProtocolKind::RmdxV3 => false,
        }
    }

    /// Check that a motor with CAN id `id` and model `ranges` can be driven by this protocol.
    pub fn check_motor(self, id: u8, ranges: &MotorRanges) -> Result<(), MotorMismatch> {
        match self {
            ProtocolKind::Mit => Ok(()),
            ProtocolKind::RmdxV3 => rmdx::check_motor(id, ranges),
        }
    }
}
