//! MyActuator RMD-X actuators, CAN protocol of the V3 driver: torque closed-loop control.
//!
//! # Frames (standard 11-bit ids, 1 Mbit/s, always 8 data bytes, little-endian integers)
//!
//! - Host to motor: id `0x140 + motor id` (motor ids 1..=32). Motor to host: `0x240 + motor id`.
//! - Torque closed-loop command `0xA1`: `[A1 00 00 00 iq_lo iq_hi 00 00]`, `iq` int16 in
//!   0.01 A/LSB (q-axis current set-point). 1.00 A is `A1 00 00 00 64 00 00 00`, -1.00 A is
//!   `A1 00 00 00 9C FF 00 00`.
//! - Its reply (and the reply to `0x9C`, "read motor status 2", same layout):
//!   `[cmd temp iq_lo iq_hi speed_lo speed_hi angle_lo angle_hi]`: temperature int8 in 1 degC,
//!   iq int16 in 0.01 A, output-shaft speed int16 in 1 deg/s, output-shaft angle int16 in 1 deg
//!   (multi-turn, "maximum range +-32767 degree"), all relative to the ROM zero.
//! - Motor shutdown `0x80` (output off, closed-loop state cleared) and motor stop `0x81` (stops
//!   the motion, stays in closed loop): the motor echoes the request.
//! - `0x64` writes the current multi-turn encoder position to ROM as the motor zero; the reply
//!   carries the written offset (int32, DATA\[4..8\]). It takes effect only after a system reset
//!   `0x76` (which the motor does not answer; a power cycle restarts it too). Do it once at
//!   commissioning with the leg held in the zero pose, never in the loop: it is a ROM write
//!   (older RMD documents warn that repeated zero writes wear the chip).
//!
//! # Mapping onto [`MotorProtocol`]
//!
//! - [`MotorProtocol::encode_command`] sends `0xA1` with `iq = t_ff / (kt * N)` (torque
//!   constant and gear ratio from the motor model, [`MotorRanges::output_torque_per_amp`]),
//!   `t_ff` clamped to `[t_min, t_max]` first and the current rounded to the nearest 0.01 A
//!   within the clamp, so the decoded torque never exceeds the clamp and has no bias (rounding
//!   toward zero would apply half a step less torque on average than the estimators are
//!   told). NaN sends 0 A. `p_des`, `v_des`, `kp` and `kd` are
//!   not representable in this command and are ignored: folding motor-side gains into the
//!   torque would need the motor's current state, which a stateless encoder does not have.
//!   Instead [`MotorProtocol::motor_side_gains`] is false: the configuration refuses
//!   `motors.control = "motor_pd"` with this protocol and the driver computes its damping
//!   torque on the host.
//! - [`Special::Enable`] is sent as `0x9C` (read motor status 2). The V4.2 command list has no
//!   enable command (no 0x88 as in older protocols): a control command (`0xA1`) is what runs
//!   the motor. `0x9C` moves nothing and answers with the state the driver needs as its start
//!   pose.
//!   [`Special::Disable`] is `0x80` (shutdown; the next `0xA1` would start the motor again, the
//!   driver sends none after it). [`Special::SetZero`] is `0x64` (see above: needs a reset).
//! - [`MotorProtocol::decode_reply`] accepts 8-byte standard frames from `0x241..=0x260` with
//!   command byte `0xA1` or `0x9C`; echoes of `0x80`, `0x81`, `0x64`, `0x77`, `0x78` are
//!   [`DecodeError::Acknowledge`]; anything else is rejected. Angle and speed are converted to
//!   rad and rad/s (output side), the current to output torque; a decoded angle or speed
//!   outside the model's range is [`DecodeError::OutOfRange`], the torque is clamped to the
//!   range (it is only logged). The reply has no fault code: `fault` is always 0 (the error
//!   flags come with `0x9A`, below).
//! - Resolution: the `0xA1` reply reports the angle in whole degrees (17.5 mrad) and the speed
//!   in whole deg/s. So, through [`MotorProtocol::poll_frames`], the driver also sends one
//!   motor at a time, every [`ANGLE_POLL_TICKS`] ticks per motor, after the tick's commands,
//!   `0x92` (read multi-turn angle; reply `[92 00 00 00 a0 a1 a2 a3]`, output-shaft angle int32
//!   in 0.01 deg/LSB, e.g. `A0 8C 00 00` = 36000 = 360 deg), and every tenth turn instead `0x9A`
//!   (read motor status 1 and error flags; reply `[9A temp 00 brake v_lo v_hi e_lo e_hi]`:
//!   temperature int8 1 degC, brake-release state, supply voltage uint16 0.1 V, error flags
//!   uint16), so each motor's error flags every [`ERROR_POLL_TICKS`] ticks. The motor answers
//!   each request in the order received, so a `0x92` reply follows the `0xA1` reply and its
//!   angle replaces the whole-degree one. Between two `0x92` reads the driver carries the fine
//!   angle forward with the replies' speeds (trapezoidal, over the time between replies),
//!   reports it on the 0.01 deg grid and checks it against each reply's whole degrees: off by
//!   more than one degree (a lost or damaged read, a slipping estimate) it falls back to the
//!   reply's angle until the next `0x92` ([`MotorProtocol::angle_steps`]). With speeds
//!   rounded to 1 deg/s the carried angle drifts by at most 0.01 deg over the up to
//!   2 x [`ANGLE_POLL_TICKS`] ticks between two angle reads (still finer than the MIT
//!   protocol's 16-bit angle over +-12.5 rad, 0.022 deg). At activation the driver reads
//!   `0x92` once so the start pose is fine ([`MotorProtocol::angle_request`]). An error
//!   flag set is read again on the next tick; set in both reads it is a motor fault
//!   ([`ERROR_FLAGS`] names the bits), so one damaged reply does not stop the robot.
//! - Bus time: each tick carries one `0xA1` command and its reply per motor (4 frames for two
//!   motors), and on one tick in five one poll request and its reply (6 frames): 4.4 frames per
//!   tick on average. An 8-byte standard frame is 111 bits, up to 135 with bit stuffing, so at
//!   1 Mbit/s and 1 kHz the bus is 49 to 59 % loaded on average and at most 81 % on the busiest
//!   tick (0.67 to 0.81 ms of the 1 ms period). The simulated bus has no bit timing.
//!
//! # Sources (checked against public documents; the code is written from the layout, not copied)
//!
//! - MyActuator "Servo Motor Control Protocol", applicable driver V3, version V4.2 (2024.05),
//!   file "Motor Motion Protocol V4.2-250208.pdf", read as a text extraction stored in a public
//!   GitHub repository ("RMD-L Motor Motion Protocol V4.2 (extracted)"): section 1.1 (ids
//!   0x140 + ID, 0x240 + ID, 1..=32, 1 Mbit/s, DLC 8), 2.10 (0x64, reset 0x76 needed), 2.12
//!   (0x92), 2.14 (0x9A error flags), 2.15 (0x9C layout), 2.17 (0x80 shutdown, echoed), 2.18
//!   (0x81 stop, echoed), 2.19 (0xA1 send and reply layout, units, the two examples used in the
//!   tests below), 2.25 (0x76 reset, no reply), 2.26/2.27 (0x77/0x78 brake, echoed). A Dropbear
//!   humanoid project's datasheet transcription (`tools/build_actuator_datasheet.py`) notes that
//!   the same V4.2 document ships for the X-V2 and X-V3 series and that V3.9 ("RMD-X Motor
//!   Motion Protocol V3.9-240415") has the 0xA1 command on pp. 45-49.
//! - GitHub `2b-t/myactuator_rmd` (C++ SocketCAN driver for MyActuator RMD-X actuators, with
//!   constants for the V3 models such as X10 S2 V3 and X8 Pro H V3): request/response
//!   address offsets 0x140/0x240, command bytes (0x80, 0x81, 0x9A, 0x9C, 0xA1, 0x76, ...), the
//!   0xA1 request test vectors `A1 00 00 00 64 00` = 1 A and `... 9C FF` = -1 A, and the
//!   feedback layout (int8 temperature, int16 current x 0.01, int16 speed, int16 angle).
//! - Seeed Studio motorbridge "MyActuator API and Mode Reference": ids 0x140/0x240 + id, ids
//!   1..=32, 0x80 disable, 0x81 stop, 0x64 set zero, 0x9C status, 0xA1 current.
//! - `matthieuvigne/RMDX-Arduino` README: its V2.4 protocol is the RMD-X V1 series'; the
//!   RMD-X V2 series runs the V3 driver "with a slightly different protocol". Older protocol
//!   versions (V1.x/V2.x of the RMD/MS/MF motors, e.g. `PolyU-Robocon/RMD-motor-can-bus-lib`,
//!   `njl7502l/GyemsRMD_can_manager`) have a "motor running" command 0x88 and other reply
//!   units; they are not this protocol and are not supported. V3 has no 0x88 in its command
//!   list.
//!
//! Motor models (see [`RMD_X10_V3_7`], [`RMD_X8_PRO_9`]):
//!
//! - RMD-X10 1:7 V3 (renamed X10-40 in 2024): gear 7, rotor torque constant 0.32 N m/A
//!   (`2b-t/myactuator_rmd` `actuator_constants.hpp`, class `X10V3`; the Dropbear
//!   transcription of the "RMD-X10 V3 Actuator Profile"), so 2.24 N m/A at the output; peak
//!   torque 40 N m and rated 15 N m at 6.5 A (X-series catalog 240403 via the Dropbear
//!   transcription; 15/6.5 = 2.31 N m/A agrees with 2.24 within 3 %).
//! - RMD-X8-Pro 1:9 (V2 hardware, V3 driver; renamed X8-25): 2.6 N m/A at the output
//!   (`2b-t/myactuator_rmd` class `X8ProV2`: rated 13 N m / rated 5 A; the Dropbear
//!   transcription of a simple actuator profile: output torque constant 2.6), stored as
//!   2.6 / 9 N m/A at the rotor; peak 25 N m (X8-25 sheet). The 2024 X8-25 sheet gives 10 N m at
//!   3.2 A (3.1 N m/A): the published constants disagree by 20 %, so calibrate before trusting
//!   torques from this model.
//!
//! # Assumptions and design choices
//!
//! - Enable as `0x9C` and the acceptance of `0x9C` replies as state are this module's choice
//!   (the document defines the frames, not how a host should start a motor).
//! - The reported and commanded `iq` is the q-axis current the torque constant refers to, and
//!   the gearbox is ideal (output torque = kt x N x iq, no friction or efficiency).
//! - The angle saturates at +-32767 deg rather than wrapping (the document gives the range only);
//!   the leg's joints stay far inside it.
//! - Motors without a holding brake: a braked motor needs `0x77` first, which this module does
//!   not send.
//! - Speed and angle are of the output shaft (the document says so), so the `[transmission]`
//!   gear ratio is 1 for these actuators, as for MIT-protocol ones.

use super::{
    DecodeError, MotorCommand, MotorMismatch, MotorProtocol, MotorRanges, MotorReply, Poll,
    PollReply, Special,
};
use crate::can::CanFrame;

/// First id of host-to-motor frames (`0x140 + motor id`).
pub const COMMAND_ID_BASE: u32 = 0x140;
/// First id of motor-to-host frames (`0x240 + motor id`).
pub const REPLY_ID_BASE: u32 = 0x240;
/// Highest motor id the protocol addresses (ids are 1..=32).
pub const MAX_MOTOR_ID: u8 = 32;

/// Torque closed-loop control command.
pub const CMD_TORQUE: u8 = 0xA1;
/// Read motor status 2 (temperature, current, speed, angle).
pub const CMD_STATUS_2: u8 = 0x9C;
/// Motor shutdown (output off).
pub const CMD_SHUTDOWN: u8 = 0x80;
/// Motor stop (stop the motion, stay in closed loop).
pub const CMD_STOP: u8 = 0x81;
/// Write the current multi-turn position to ROM as the motor zero (effective after a reset).
pub const CMD_SET_ZERO_ROM: u8 = 0x64;
/// System reset (no reply).
pub const CMD_SYSTEM_RESET: u8 = 0x76;
/// Brake release.
pub const CMD_BRAKE_RELEASE: u8 = 0x77;
/// Brake lock.
pub const CMD_BRAKE_LOCK: u8 = 0x78;
/// Read multi-turn angle (int32, 0.01 deg/LSB, output shaft).
pub const CMD_READ_ANGLE: u8 = 0x92;
/// Read motor status 1 and error flags.
pub const CMD_STATUS_1: u8 = 0x9A;

/// Ticks between two error-flag reads (`0x9A`) of one motor (a multiple of
/// [`ANGLE_POLL_TICKS`]: the error read takes the angle read's turn).
pub const ERROR_POLL_TICKS: u64 = 100;
/// Ticks between two poll requests to one motor (a `0x92` angle read, or every
/// `ERROR_POLL_TICKS / ANGLE_POLL_TICKS`-th time the `0x9A` error read instead); the motors on a
/// bus take turns, half this apart (see [`poll_phase`]).
pub const ANGLE_POLL_TICKS: u64 = 10;

/// The tick (modulo [`ANGLE_POLL_TICKS`]) on which the motor in bus slot `slot` is polled:
/// slot 0 on 0, slot 1 on half the interval, so no tick carries two requests of two motors.
pub fn poll_phase(slot: usize) -> u64 {
    (slot as u64 * (ANGLE_POLL_TICKS / 2)) % ANGLE_POLL_TICKS
}

/// Angle of one LSB of the `0x92` reply, deg.
pub const FINE_DEG_PER_LSB: f64 = 0.01;
/// Supply voltage the simulated motors report in their `0x9A` reply, V.
pub const SIM_SUPPLY_VOLTS: f64 = 48.0;
/// Error flag the simulated motors report for an injected fault (motor stall).
pub const SIM_FAULT_FLAG: u16 = 0x0002;

/// The `0x9A` error flags (bit, meaning), protocol V4.2 section 2.14.
pub const ERROR_FLAGS: [(u16, &str); 9] = [
    (0x0002, "motor stall"),
    (0x0004, "low voltage"),
    (0x0008, "over voltage"),
    (0x0010, "over current"),
    (0x0040, "power overrun"),
    (0x0080, "calibration parameter writing error"),
    (0x0100, "speeding"),
    (0x1000, "motor over temperature"),
    (0x2000, "encoder calibration error"),
];

/// Current per LSB of the `iq` fields, A.
pub const AMPS_PER_LSB: f64 = 0.01;
/// Largest magnitude of the reply's angle (deg) and speed (deg/s) fields.
pub const INT16_FULL: f64 = 32767.0;
/// The reply's angle range, rad (+-32767 deg).
pub const ANGLE_RANGE_RAD: f64 = INT16_FULL * std::f64::consts::PI / 180.0;

const DEG: f64 = std::f64::consts::PI / 180.0;

/// MyActuator RMD-X10 1:7 V3 (X10-40): sources in the module documentation.
pub const RMD_X10_V3_7: MotorRanges = MotorRanges {
    p_min: -ANGLE_RANGE_RAD,
    p_max: ANGLE_RANGE_RAD,
    v_min: -ANGLE_RANGE_RAD,
    v_max: ANGLE_RANGE_RAD,
    t_min: -40.0,
    t_max: 40.0,
    // Not used by the torque command; any positive value passes validation.
    kp_max: 1.0,
    kd_max: 1.0,
    torque_constant: Some(0.32),
    gear_ratio: Some(7.0),
};

/// MyActuator RMD-X8-Pro 1:9 (X8-25): sources and caveat in the module documentation.
pub const RMD_X8_PRO_9: MotorRanges = MotorRanges {
    p_min: -ANGLE_RANGE_RAD,
    p_max: ANGLE_RANGE_RAD,
    v_min: -ANGLE_RANGE_RAD,
    v_max: ANGLE_RANGE_RAD,
    t_min: -25.0,
    t_max: 25.0,
    kp_max: 1.0,
    kd_max: 1.0,
    torque_constant: Some(2.6 / 9.0),
    gear_ratio: Some(9.0),
};

/// Check that a motor fits this protocol: id 1..=32, model with a torque constant and a gear
/// ratio.
pub fn check_motor(id: u8, ranges: &MotorRanges) -> Result<(), MotorMismatch> {
    if id == 0 || id > MAX_MOTOR_ID {
        return Err(MotorMismatch {
            on_motor: true,
            field: "id",
            reason: format!("{id} is not an RMD-X motor id (1..={MAX_MOTOR_ID})"),
        });
    }
    for (field, v) in [
        ("torque_constant", ranges.torque_constant),
        ("gear_ratio", ranges.gear_ratio),
    ] {
        match v {
            None => {
                return Err(MotorMismatch {
                    on_motor: false,
                    field,
                    reason: format!(
                        "missing: protocol rmdx_v3 commands a current and needs the model's {field} \
                         (built-in RMD-X models: rmd_x10_v3_7, rmd_x8_pro_9)"
                    ),
                });
            }
            Some(v) if !(v.is_finite() && v > 0.0) => {
                return Err(MotorMismatch {
                    on_motor: false,
                    field,
                    reason: format!("{v} must be finite and positive"),
                });
            }
            Some(_) => {}
        }
    }
    Ok(())
}

/// The RMD-X V3 torque protocol for one motor model.
#[derive(Debug, Clone, Copy)]
pub struct RmdxProtocol {
    ranges: MotorRanges,
    /// Output torque per ampere, N m/A; 0 when the model lacks the constants (then every
    /// command is 0 A and every reported torque 0).
    nm_per_amp: f64,
}

fn in_id_range(frame: &CanFrame, base: u32) -> Option<u8> {
    if frame.extended {
        return None;
    }
    let id = frame.id.checked_sub(base)?;
    (1..=u32::from(MAX_MOTOR_ID))
        .contains(&id)
        .then_some(id as u8)
}

fn le_i16(lo: u8, hi: u8) -> i16 {
    i16::from_le_bytes([lo, hi])
}

/// Round to the nearest integer and saturate to the int16 range (NaN gives 0).
fn sat_i16(x: f64) -> i16 {
    if x.is_nan() {
        0
    } else {
        x.round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }
}

impl RmdxProtocol {
    /// The protocol for a motor with these ranges (torque constant and gear ratio included;
    /// configuration loading checks they are there, see [`check_motor`]).
    pub fn new(ranges: MotorRanges) -> Self {
        let k = ranges.output_torque_per_amp().unwrap_or(0.0);
        let nm_per_amp = if k.is_finite() && k > 0.0 { k } else { 0.0 };
        Self { ranges, nm_per_amp }
    }

    /// Output torque per ampere in use, N m/A.
    pub fn nm_per_amp(&self) -> f64 {
        self.nm_per_amp
    }

    /// Output torque (N m) to the command's current in LSB (0.01 A), clamped to the torque
    /// range and rounded to the nearest LSB within it, so `lsb * 0.01 * nm_per_amp` stays
    /// inside the range and is off by at most half an LSB.
    pub fn torque_to_lsb(&self, torque: f64) -> i16 {
        let k = self.nm_per_amp;
        if k <= 0.0 || torque.is_nan() {
            return 0;
        }
        let r = &self.ranges;
        let per_lsb = AMPS_PER_LSB * k;
        let n = torque.clamp(r.t_min, r.t_max) / per_lsb;
        // To the nearest step (the motor then applies the commanded torque without bias), but
        // never past the range: the largest representable step inside it is the clamp.
        let n = n.round();
        let lo = (r.t_min / per_lsb).ceil().max(f64::from(i16::MIN));
        let hi = (r.t_max / per_lsb).floor().min(f64::from(i16::MAX));
        n.clamp(lo.min(hi), hi) as i16
    }

    /// Current in LSB (0.01 A) to output torque, N m.
    pub fn lsb_to_torque(&self, lsb: i16) -> f64 {
        f64::from(lsb) * AMPS_PER_LSB * self.nm_per_amp
    }

    /// The system-reset frame (`0x76`) that makes a `0x64` zero take effect. The motor
    /// restarts and does not answer. Not used by the loop; for commissioning tools.
    pub fn system_reset_frame(id: u8) -> CanFrame {
        CanFrame::new(
            COMMAND_ID_BASE + u32::from(id),
            &[CMD_SYSTEM_RESET, 0, 0, 0, 0, 0, 0, 0],
        )
    }

    fn state_frame(&self, cmd: u8, reply: &MotorReply) -> CanFrame {
        let temp = if reply.temperature.is_finite() {
            reply.temperature.round().clamp(-128.0, 127.0) as i8
        } else {
            0
        };
        let iq = if self.nm_per_amp > 0.0 {
            sat_i16(reply.torque / (AMPS_PER_LSB * self.nm_per_amp))
        } else {
            0
        };
        let speed = sat_i16(reply.velocity / DEG);
        let angle = sat_i16(reply.position / DEG).max(-i16::MAX);
        let [i0, i1] = iq.to_le_bytes();
        let [s0, s1] = speed.to_le_bytes();
        let [a0, a1] = angle.to_le_bytes();
        CanFrame::new(
            REPLY_ID_BASE + u32::from(reply.motor_id),
            &[cmd, temp as u8, i0, i1, s0, s1, a0, a1],
        )
    }
}

impl MotorProtocol for RmdxProtocol {
    fn name(&self) -> &'static str {
        "rmdx_v3"
    }

    fn encode_command(&self, id: u8, cmd: &MotorCommand) -> CanFrame {
        let [lo, hi] = self.torque_to_lsb(cmd.t_ff).to_le_bytes();
        CanFrame::new(
            COMMAND_ID_BASE + u32::from(id),
            &[CMD_TORQUE, 0, 0, 0, lo, hi, 0, 0],
        )
    }

    fn encode_special(&self, id: u8, special: Special) -> CanFrame {
        let cmd = match special {
            Special::Enable => CMD_STATUS_2,
            Special::Disable => CMD_SHUTDOWN,
            Special::SetZero => CMD_SET_ZERO_ROM,
        };
        CanFrame::new(COMMAND_ID_BASE + u32::from(id), &[cmd, 0, 0, 0, 0, 0, 0, 0])
    }

    fn decode_reply(&self, frame: &CanFrame) -> Result<MotorReply, DecodeError> {
        let Some(motor_id) = in_id_range(frame, REPLY_ID_BASE) else {
            return Err(DecodeError::UnknownId(frame.id));
        };
        if frame.len != 8 {
            return Err(DecodeError::BadLength(frame.len));
        }
        let d = &frame.data;
        match d[0] {
            CMD_TORQUE | CMD_STATUS_2 => {}
            CMD_SHUTDOWN | CMD_STOP | CMD_SET_ZERO_ROM | CMD_BRAKE_RELEASE | CMD_BRAKE_LOCK => {
                return Err(DecodeError::Acknowledge(d[0]));
            }
            other => return Err(DecodeError::BadCommand(other)),
        }
        let r = &self.ranges;
        let position = f64::from(le_i16(d[6], d[7])) * DEG;
        let velocity = f64::from(le_i16(d[4], d[5])) * DEG;
        if !(r.p_min..=r.p_max).contains(&position) || !(r.v_min..=r.v_max).contains(&velocity) {
            return Err(DecodeError::OutOfRange);
        }
        let torque = self
            .lsb_to_torque(le_i16(d[2], d[3]))
            .clamp(r.t_min, r.t_max);
        Ok(MotorReply {
            motor_id,
            position,
            velocity,
            torque,
            temperature: f64::from(d[1] as i8),
            fault: 0,
        })
    }

    fn decode_command(&self, frame: &CanFrame) -> Option<(u8, MotorCommand)> {
        let id = in_id_range(frame, COMMAND_ID_BASE)?;
        if frame.len != 8 || frame.data[0] != CMD_TORQUE {
            return None;
        }
        let t = self.lsb_to_torque(le_i16(frame.data[4], frame.data[5]));
        Some((
            id,
            MotorCommand {
                t_ff: t,
                ..MotorCommand::default()
            },
        ))
    }

    fn decode_special(&self, frame: &CanFrame) -> Option<(u8, Special)> {
        let id = in_id_range(frame, COMMAND_ID_BASE)?;
        if frame.len != 8 {
            return None;
        }
        let s = match frame.data[0] {
            CMD_STATUS_2 => Special::Enable,
            CMD_SHUTDOWN => Special::Disable,
            CMD_SET_ZERO_ROM => Special::SetZero,
            _ => return None,
        };
        Some((id, s))
    }

    fn encode_reply(&self, reply: &MotorReply) -> CanFrame {
        self.state_frame(CMD_TORQUE, reply)
    }

    fn encode_special_reply(&self, special: Special, reply: &MotorReply) -> CanFrame {
        let id = REPLY_ID_BASE + u32::from(reply.motor_id);
        match special {
            Special::Enable => self.state_frame(CMD_STATUS_2, reply),
            Special::Disable => CanFrame::new(id, &[CMD_SHUTDOWN, 0, 0, 0, 0, 0, 0, 0]),
            // The written zero offset (encoder counts) is not modelled: 0.
            Special::SetZero => CanFrame::new(id, &[CMD_SET_ZERO_ROM, 0, 0, 0, 0, 0, 0, 0]),
        }
    }

    fn command_target(&self, frame: &CanFrame) -> Option<u8> {
        in_id_range(frame, COMMAND_ID_BASE)
    }

    fn reply_source(&self, frame: &CanFrame) -> Option<u8> {
        in_id_range(frame, REPLY_ID_BASE)
    }

    fn motor_side_gains(&self) -> bool {
        false
    }

    fn ranges(&self) -> &MotorRanges {
        &self.ranges
    }

    fn poll_frames(
        &self,
        id: u8,
        slot: usize,
        tick: u64,
        errors_now: bool,
        out: &mut [CanFrame; 2],
    ) -> usize {
        let base = COMMAND_ID_BASE + u32::from(id);
        let errors = CanFrame::new(base, &[CMD_STATUS_1, 0, 0, 0, 0, 0, 0, 0]);
        if errors_now {
            // Confirming a reported error comes first; the angle is carried forward meanwhile.
            out[0] = errors;
            return 1;
        }
        let phase = poll_phase(slot);
        if tick % ANGLE_POLL_TICKS != phase {
            return 0;
        }
        // Every tenth turn reads the error flags instead of the angle.
        out[0] = if tick % ERROR_POLL_TICKS == (phase + ANGLE_POLL_TICKS) % ERROR_POLL_TICKS {
            errors
        } else {
            CanFrame::new(base, &[CMD_READ_ANGLE, 0, 0, 0, 0, 0, 0, 0])
        };
        1
    }

    fn angle_steps(&self) -> Option<(f64, f64)> {
        Some((DEG, FINE_DEG_PER_LSB * DEG))
    }

    fn angle_request(&self, id: u8) -> Option<CanFrame> {
        Some(CanFrame::new(
            COMMAND_ID_BASE + u32::from(id),
            &[CMD_READ_ANGLE, 0, 0, 0, 0, 0, 0, 0],
        ))
    }

    fn decode_poll_reply(&self, frame: &CanFrame) -> Option<Result<PollReply, DecodeError>> {
        in_id_range(frame, REPLY_ID_BASE)?;
        let cmd = *frame.data.first()?;
        if frame.len == 0 || !matches!(cmd, CMD_READ_ANGLE | CMD_STATUS_1) {
            return None;
        }
        if frame.len != 8 {
            return Some(Err(DecodeError::BadLength(frame.len)));
        }
        let d = &frame.data;
        Some(match cmd {
            CMD_READ_ANGLE => {
                // DATA[1..4] are NULL in the document: anything else is a damaged frame.
                if d[1..4] != [0, 0, 0] {
                    return Some(Err(DecodeError::OutOfRange));
                }
                let lsb = i32::from_le_bytes([d[4], d[5], d[6], d[7]]);
                let angle = f64::from(lsb) * FINE_DEG_PER_LSB * DEG;
                if (self.ranges.p_min..=self.ranges.p_max).contains(&angle) {
                    Ok(PollReply::Angle(angle))
                } else {
                    Err(DecodeError::OutOfRange)
                }
            }
            _ => Ok(PollReply::Errors(u16::from_le_bytes([d[6], d[7]]))),
        })
    }

    fn decode_poll(&self, frame: &CanFrame) -> Option<(u8, Poll)> {
        let id = in_id_range(frame, COMMAND_ID_BASE)?;
        if frame.len != 8 {
            return None;
        }
        match frame.data[0] {
            CMD_READ_ANGLE => Some((id, Poll::Angle)),
            CMD_STATUS_1 => Some((id, Poll::Errors)),
            _ => None,
        }
    }

    fn encode_poll_reply(&self, poll: Poll, reply: &MotorReply) -> Option<CanFrame> {
        let id = REPLY_ID_BASE + u32::from(reply.motor_id);
        Some(match poll {
            Poll::Angle => {
                let lsb = reply.position / DEG / FINE_DEG_PER_LSB;
                let lsb = if lsb.is_nan() {
                    0
                } else {
                    lsb.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
                };
                let [a0, a1, a2, a3] = lsb.to_le_bytes();
                CanFrame::new(id, &[CMD_READ_ANGLE, 0, 0, 0, a0, a1, a2, a3])
            }
            Poll::Errors => {
                let temp = if reply.temperature.is_finite() {
                    reply.temperature.round().clamp(-128.0, 127.0) as i8
                } else {
                    0
                };
                let [v0, v1] = ((SIM_SUPPLY_VOLTS * 10.0).round() as u16).to_le_bytes();
                let flags = if reply.fault != 0 { SIM_FAULT_FLAG } else { 0 };
                let [e0, e1] = flags.to_le_bytes();
                // Brake-release state 0: motors without a holding brake.
                CanFrame::new(id, &[CMD_STATUS_1, temp as u8, 0, 0, v0, v1, e0, e1])
            }
        })
    }
}

/// The names of the `0x9A` error flags set in `flags`, comma-separated (unknown bits as hex).
pub fn describe_errors(flags: u16) -> String {
    let mut names: Vec<String> = ERROR_FLAGS
        .iter()
        .filter(|(b, _)| flags & b != 0)
        .map(|(_, n)| (*n).to_string())
        .collect();
    let known: u16 = ERROR_FLAGS.iter().map(|(b, _)| b).fold(0, |a, b| a | b);
    if flags & !known != 0 {
        names.push(format!("unknown {:#06x}", flags & !known));
    }
    names.join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A model with exactly 1 N m per ampere at the output, so currents read as torques.
    fn unit() -> RmdxProtocol {
        RmdxProtocol::new(MotorRanges {
            t_min: -20.0,
            t_max: 20.0,
            torque_constant: Some(0.125),
            gear_ratio: Some(8.0),
            ..RMD_X10_V3_7
        })
    }

    fn x10() -> RmdxProtocol {
        RmdxProtocol::new(RMD_X10_V3_7)
    }

    #[test]
    fn golden_torque_commands_from_the_document() {
        let p = unit();
        // Protocol V4.2 section 2.19.4, examples 1 and 2: +1 A and -1 A to motor 1.
        let f = p.encode_command(
            1,
            &MotorCommand {
                t_ff: 1.0,
                ..Default::default()
            },
        );
        assert_eq!((f.id, f.len, f.extended), (0x141, 8, false));
        assert_eq!(f.data, [0xA1, 0x00, 0x00, 0x00, 0x64, 0x00, 0x00, 0x00]);
        let f = p.encode_command(
            1,
            &MotorCommand {
                t_ff: -1.0,
                ..Default::default()
            },
        );
        assert_eq!(f.data, [0xA1, 0x00, 0x00, 0x00, 0x9C, 0xFF, 0x00, 0x00]);
        // 12.34 A = 1234 = 0x04D2 to motor 32; 0 to motor 2.
        let f = p.encode_command(
            32,
            &MotorCommand {
                t_ff: 12.34,
                ..Default::default()
            },
        );
        assert_eq!((f.id, f.data), (0x160, [0xA1, 0, 0, 0, 0xD2, 0x04, 0, 0]));
        let f = p.encode_command(2, &MotorCommand::default());
        assert_eq!((f.id, f.data), (0x142, [0xA1, 0, 0, 0, 0, 0, 0, 0]));
        // X10 1:7: 2.24 N m per ampere, so 4.48 N m is 2.00 A = 200 = 0x00C8.
        let f = x10().encode_command(
            3,
            &MotorCommand {
                t_ff: 4.48,
                ..Default::default()
            },
        );
        assert_eq!((f.id, f.data), (0x143, [0xA1, 0, 0, 0, 0xC8, 0x00, 0, 0]));
    }

    #[test]
    fn golden_replies_from_the_document() {
        let p = unit();
        // Section 2.19.4 example 1 reply: 50 degC, 1 A, 500 dps, 45 deg.
        let f = CanFrame::new(0x241, &[0xA1, 0x32, 0x64, 0x00, 0xF4, 0x01, 0x2D, 0x00]);
        let r = p.decode_reply(&f).unwrap();
        assert_eq!(r.motor_id, 1);
        assert_eq!(r.temperature, 50.0);
        assert!((r.torque - 1.0).abs() < 1e-12);
        assert!((r.velocity - 500.0_f64.to_radians()).abs() < 1e-12);
        assert!((r.position - 45.0_f64.to_radians()).abs() < 1e-12);
        assert_eq!(r.fault, 0);
        // Example 2 reply: -1 A, -500 dps, -45 deg.
        let f = CanFrame::new(0x241, &[0xA1, 0x32, 0x9C, 0xFF, 0x0C, 0xFE, 0xD3, 0xFF]);
        let r = p.decode_reply(&f).unwrap();
        assert!((r.torque + 1.0).abs() < 1e-12);
        assert!((r.velocity + 500.0_f64.to_radians()).abs() < 1e-12);
        assert!((r.position + 45.0_f64.to_radians()).abs() < 1e-12);
        // Section 2.15.4: the 0x9C reply has the same layout.
        let f = CanFrame::new(0x241, &[0x9C, 0x32, 0x64, 0x00, 0xF4, 0x01, 0x2D, 0x00]);
        assert_eq!(p.decode_reply(&f).unwrap().position, 45.0_f64.to_radians());
        // Encoding the decoded example gives the document's bytes back.
        let again = p.encode_reply(&r);
        assert_eq!(again.id, 0x241);
        assert_eq!(again.data, [0xA1, 0x32, 0x9C, 0xFF, 0x0C, 0xFE, 0xD3, 0xFF]);
        // Negative temperature is int8.
        let f = CanFrame::new(0x242, &[0xA1, 0xF6, 0, 0, 0, 0, 0, 0]);
        assert_eq!(p.decode_reply(&f).unwrap().temperature, -10.0);
    }

    #[test]
    fn command_and_reply_round_trip_within_quantisation() {
        let p = x10();
        let k = p.nm_per_amp();
        assert!((k - 2.24).abs() < 1e-12);
        for t in [-39.0, -7.25, -0.01, 0.0, 0.3, 13.0, 39.99] {
            let f = p.encode_command(
                5,
                &MotorCommand {
                    t_ff: t,
                    kp: 0.0,
                    ..Default::default()
                },
            );
            let (id, c) = p.decode_command(&f).unwrap();
            assert_eq!(id, 5);
            assert!((c.t_ff - t).abs() <= 0.01 * k + 1e-9, "{t} -> {}", c.t_ff);
            // Rounded to the nearest step: off by at most half of one.
            assert!((c.t_ff - t).abs() <= 0.005 * k + 1e-9, "{t} -> {}", c.t_ff);
            assert_eq!((c.p_des, c.v_des, c.kp, c.kd), (0.0, 0.0, 0.0, 0.0));
        }
        let reply = MotorReply {
            motor_id: 7,
            position: -2.5,
            velocity: 3.3,
            torque: -5.0,
            temperature: 41.0,
            fault: 0,
        };
        let f = p.encode_reply(&reply);
        assert_eq!((f.id, f.len, f.data[0]), (0x247, 8, 0xA1));
        let back = p.decode_reply(&f).unwrap();
        assert_eq!(back.motor_id, 7);
        assert!((back.position - reply.position).abs() <= 0.5 * DEG + 1e-12);
        assert!((back.velocity - reply.velocity).abs() <= 0.5 * DEG + 1e-12);
        assert!((back.torque - reply.torque).abs() <= 0.005 * k + 1e-12);
        assert_eq!(back.temperature, 41.0);
    }

    #[test]
    fn commands_clamp_to_the_torque_range_and_ignore_gains() {
        let p = x10();
        let big = p.encode_command(
            1,
            &MotorCommand {
                t_ff: 1e9,
                ..Default::default()
            },
        );
        let (_, c) = p.decode_command(&big).unwrap();
        assert!(c.t_ff <= 40.0 && c.t_ff > 40.0 - 0.0225, "{}", c.t_ff);
        // 40 N m / 2.24 N m/A = 17.857 A -> 1785 LSB = 0x06F9.
        assert_eq!(&big.data[4..6], &[0xF9, 0x06]);
        let small = p.encode_command(
            1,
            &MotorCommand {
                t_ff: -1e9,
                ..Default::default()
            },
        );
        assert_eq!(&small.data[4..6], &(-1785i16).to_le_bytes());
        let nan = p.encode_command(
            1,
            &MotorCommand {
                t_ff: f64::NAN,
                ..Default::default()
            },
        );
        assert_eq!(nan.data, [0xA1, 0, 0, 0, 0, 0, 0, 0]);
        let gains = p.encode_command(
            1,
            &MotorCommand {
                p_des: 1.0,
                v_des: 2.0,
                kp: 50.0,
                kd: 3.0,
                t_ff: 0.0,
            },
        );
        assert_eq!(gains.data, [0xA1, 0, 0, 0, 0, 0, 0, 0]);
        assert!(!p.motor_side_gains());
        // Without the constants nothing is ever commanded.
        let bare = RmdxProtocol::new(MotorRanges {
            torque_constant: None,
            ..RMD_X10_V3_7
        });
        let f = bare.encode_command(
            1,
            &MotorCommand {
                t_ff: 5.0,
                ..Default::default()
            },
        );
        assert_eq!(f.data, [0xA1, 0, 0, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn bad_frames_are_rejected() {
        let p = unit();
        let good = [0xA1, 0x32, 0x64, 0x00, 0xF4, 0x01, 0x2D, 0x00];
        assert!(p.decode_reply(&CanFrame::new(0x241, &good)).is_ok());
        assert_eq!(
            p.decode_reply(&CanFrame::new(0x241, &good[..6])),
            Err(DecodeError::BadLength(6))
        );
        let mut wrong_cmd = good;
        wrong_cmd[0] = 0xA2;
        assert_eq!(
            p.decode_reply(&CanFrame::new(0x241, &wrong_cmd)),
            Err(DecodeError::BadCommand(0xA2))
        );
        for id in [0x240, 0x261, 0x141, 0x001, 0x7ff] {
            assert_eq!(
                p.decode_reply(&CanFrame::new(id, &good)),
                Err(DecodeError::UnknownId(id))
            );
        }
        let mut ext = CanFrame::new(0x241, &good);
        ext.extended = true;
        assert_eq!(p.decode_reply(&ext), Err(DecodeError::UnknownId(0x241)));
        let echo = CanFrame::new(0x241, &[0x80, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(p.decode_reply(&echo), Err(DecodeError::Acknowledge(0x80)));
        // An angle outside a narrower model range is refused, not clamped.
        let narrow = RmdxProtocol::new(MotorRanges {
            p_min: -1.0,
            p_max: 1.0,
            ..RMD_X10_V3_7
        });
        assert_eq!(
            narrow
                .decode_reply(&CanFrame::new(0x241, &good))
                .map(|_| ()),
            Ok(())
        );
        let far = [0xA1, 0, 0, 0, 0, 0, 0x5A, 0x00]; // 90 deg
        assert_eq!(
            narrow.decode_reply(&CanFrame::new(0x241, &far)),
            Err(DecodeError::OutOfRange)
        );
        // Commands: wrong id range, wrong length, wrong command byte.
        let cmd = p.encode_command(
            1,
            &MotorCommand {
                t_ff: 1.0,
                ..Default::default()
            },
        );
        assert!(p.decode_command(&cmd).is_some());
        assert!(p.decode_command(&CanFrame::new(0x241, &cmd.data)).is_none());
        assert!(
            p.decode_command(&CanFrame::new(0x141, &cmd.data[..7]))
                .is_none()
        );
        assert!(
            p.decode_command(&CanFrame::new(0x141, &[0xA2, 0, 0, 0, 0x64, 0, 0, 0]))
                .is_none()
        );
        assert!(p.decode_command(&CanFrame::new(0x161, &cmd.data)).is_none());
    }

    #[test]
    fn specials_and_routing() {
        let p = unit();
        let en = p.encode_special(4, Special::Enable);
        assert_eq!((en.id, en.data), (0x144, [0x9C, 0, 0, 0, 0, 0, 0, 0]));
        let off = p.encode_special(4, Special::Disable);
        assert_eq!(off.data, [0x80, 0, 0, 0, 0, 0, 0, 0]);
        let zero = p.encode_special(4, Special::SetZero);
        assert_eq!(zero.data, [0x64, 0, 0, 0, 0, 0, 0, 0]);
        for (f, s) in [
            (en, Special::Enable),
            (off, Special::Disable),
            (zero, Special::SetZero),
        ] {
            assert_eq!(p.decode_special(&f), Some((4, s)));
            assert_eq!(p.decode_command(&f), None);
            assert_eq!(p.command_target(&f), Some(4));
            assert_eq!(p.reply_source(&f), None);
        }
        let cmd = p.encode_command(4, &MotorCommand::default());
        assert_eq!(p.decode_special(&cmd), None);
        let reset = RmdxProtocol::system_reset_frame(4);
        assert_eq!((reset.id, reset.data[0]), (0x144, 0x76));
        let state = MotorReply {
            motor_id: 4,
            position: 0.5,
            velocity: 0.0,
            torque: 0.0,
            temperature: 30.0,
            fault: 0,
        };
        let en_reply = p.encode_special_reply(Special::Enable, &state);
        assert_eq!((en_reply.id, en_reply.data[0]), (0x244, 0x9C));
        assert_eq!(p.reply_source(&en_reply), Some(4));
        assert!((p.decode_reply(&en_reply).unwrap().position - 29.0 * DEG).abs() < 1e-12);
        let off_reply = p.encode_special_reply(Special::Disable, &state);
        assert_eq!(off_reply.data, [0x80, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(
            p.decode_reply(&off_reply),
            Err(DecodeError::Acknowledge(0x80))
        );
        let zero_reply = p.encode_special_reply(Special::SetZero, &state);
        assert_eq!(
            p.decode_reply(&zero_reply),
            Err(DecodeError::Acknowledge(0x64))
        );
    }

    #[test]
    fn golden_angle_and_error_replies_from_the_document() {
        let p = x10();
        // Section 2.12.4: 0x92 reply 0x00008CA0 = 36000 x 0.01 deg = 360 deg.
        let f = CanFrame::new(0x241, &[0x92, 0, 0, 0, 0xA0, 0x8C, 0, 0]);
        assert_eq!(p.reply_source(&f), Some(1));
        match p.decode_poll_reply(&f) {
            Some(Ok(PollReply::Angle(a))) => {
                assert!((a - 2.0 * std::f64::consts::PI).abs() < 1e-12)
            }
            other => panic!("{other:?}"),
        }
        // Negative angles are int32: -0.01 deg.
        let f = CanFrame::new(0x241, &[0x92, 0, 0, 0, 0xFF, 0xFF, 0xFF, 0xFF]);
        assert_eq!(
            p.decode_poll_reply(&f),
            Some(Ok(PollReply::Angle(-0.01 * DEG)))
        );
        // Section 2.14.4: 0x9A reply, 50 degC, brake released, 48.5 V, error 0x0004 (low voltage).
        let f = CanFrame::new(0x241, &[0x9A, 0x32, 0x00, 0x01, 0xE5, 0x01, 0x04, 0x00]);
        assert_eq!(p.decode_poll_reply(&f), Some(Ok(PollReply::Errors(0x0004))));
        assert_eq!(
            describe_errors(0x0016),
            "motor stall, low voltage, over current"
        );
        assert_eq!(describe_errors(0x8000), "unknown 0x8000");
        // Command replies are not poll replies; short or damaged poll replies are errors.
        let a1 = CanFrame::new(0x241, &[0xA1, 0x32, 0x64, 0x00, 0xF4, 0x01, 0x2D, 0x00]);
        assert_eq!(p.decode_poll_reply(&a1), None);
        let short = CanFrame::new(0x241, &[0x92, 0, 0, 0, 0xA0]);
        assert_eq!(
            p.decode_poll_reply(&short),
            Some(Err(DecodeError::BadLength(5)))
        );
        let dirty = CanFrame::new(0x241, &[0x92, 0, 0x40, 0, 0xA0, 0x8C, 0, 0]);
        assert_eq!(
            p.decode_poll_reply(&dirty),
            Some(Err(DecodeError::OutOfRange))
        );
        // An angle beyond the model's range is refused.
        let far = CanFrame::new(0x241, &[0x92, 0, 0, 0, 0xFF, 0xFF, 0xFF, 0x7F]);
        assert_eq!(
            p.decode_poll_reply(&far),
            Some(Err(DecodeError::OutOfRange))
        );
        // The 0x92 and 0x9A replies are never taken as state by decode_reply.
        assert!(
            p.decode_reply(&CanFrame::new(0x241, &[0x92, 0, 0, 0, 0, 0, 0, 0]))
                .is_err()
        );
    }

    #[test]
    fn polls_one_motor_at_a_time_at_a_tenth_of_the_ticks() {
        let p = x10();
        let mut out = [CanFrame::default(); 2];
        let mut angle = [Vec::new(), Vec::new()];
        let mut errors = [Vec::new(), Vec::new()];
        for tick in 0..300 {
            let mut polled = 0;
            for (slot, id) in [(0usize, 3u8), (1, 4)] {
                let n = p.poll_frames(id, slot, tick, false, &mut out);
                assert!(n <= 1);
                polled += n;
                if n == 1 {
                    assert_eq!(out[0].id, 0x140 + u32::from(id));
                    match p.decode_poll(&out[0]) {
                        Some((i, Poll::Angle)) if i == id => angle[slot].push(tick),
                        Some((i, Poll::Errors)) if i == id => errors[slot].push(tick),
                        other => panic!("{other:?}"),
                    }
                    // Requests are neither commands nor specials.
                    assert_eq!(p.decode_command(&out[0]), None);
                    assert_eq!(p.decode_special(&out[0]), None);
                }
            }
            // Never two requests on one tick: at most 6 frames per tick with two motors.
            assert!(polled <= 1, "tick {tick}");
        }
        assert_eq!(angle[0].len() + errors[0].len(), 30);
        assert_eq!(angle[0][..3], [0, 20, 30]);
        assert_eq!(angle[1][..3], [5, 25, 35]);
        assert_eq!(errors, [vec![10, 110, 210], vec![15, 115, 215]]);
        // A confirmation read is sent when asked for, whatever the tick.
        assert_eq!(p.poll_frames(4, 1, 1, true, &mut out), 1);
        assert_eq!(out[0].data, [0x9A, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(
            p.angle_request(2).unwrap().data,
            [0x92, 0, 0, 0, 0, 0, 0, 0]
        );
    }

    #[test]
    fn simulated_poll_replies_round_trip_at_the_documented_resolution() {
        let p = x10();
        let state = MotorReply {
            motor_id: 2,
            position: 1.234_567,
            velocity: 0.0,
            torque: 0.0,
            temperature: 41.0,
            fault: 0,
        };
        let f = p.encode_poll_reply(Poll::Angle, &state).unwrap();
        assert_eq!((f.id, f.len, f.data[0]), (0x242, 8, 0x92));
        let Some(Ok(PollReply::Angle(a))) = p.decode_poll_reply(&f) else {
            panic!()
        };
        assert!((a - state.position).abs() <= 0.005 * DEG + 1e-12);
        let f = p.encode_poll_reply(Poll::Errors, &state).unwrap();
        assert_eq!(f.data, [0x9A, 41, 0, 0, 0xE0, 0x01, 0, 0]);
        assert_eq!(p.decode_poll_reply(&f), Some(Ok(PollReply::Errors(0))));
        let faulty = MotorReply { fault: 1, ..state };
        let f = p.encode_poll_reply(Poll::Errors, &faulty).unwrap();
        assert_eq!(
            p.decode_poll_reply(&f),
            Some(Ok(PollReply::Errors(SIM_FAULT_FLAG)))
        );
    }

    #[test]
    fn motor_checks_name_the_field() {
        assert!(check_motor(1, &RMD_X10_V3_7).is_ok());
        assert!(check_motor(32, &RMD_X8_PRO_9).is_ok());
        let e = check_motor(33, &RMD_X10_V3_7).unwrap_err();
        assert!(e.on_motor && e.field == "id", "{e:?}");
        let e = check_motor(
            1,
            &MotorRanges {
                gear_ratio: None,
                ..RMD_X10_V3_7
            },
        )
        .unwrap_err();
        assert!(!e.on_motor && e.field == "gear_ratio", "{e:?}");
        let e = check_motor(
            1,
            &MotorRanges {
                torque_constant: Some(-1.0),
                ..RMD_X10_V3_7
            },
        )
        .unwrap_err();
        assert_eq!(e.field, "torque_constant");
        // The built-in models pass the generic range validation.
        assert!(RMD_X10_V3_7.validate("m").is_ok());
        assert!(RMD_X8_PRO_9.validate("m").is_ok());
        assert!((RMD_X8_PRO_9.output_torque_per_amp().unwrap() - 2.6).abs() < 1e-12);
    }
}
