//! The fixed-size per-tick log record and the fault bits.

use serde::{Deserialize, Serialize};

use crate::estimators::MAX_OBSERVERS;

/// Loop modes, as logged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum Mode {
    /// Moving from the start pose to the trajectory's first pose.
    Homing = 0,
    /// Following the trajectory.
    Running = 1,
    /// Motor-side damping (after a fault, or while stopping).
    Damping = 2,
    /// Motors switched off.
    Off = 3,
    /// Built; nothing talks to the hardware yet (see [`crate::supervisor`]).
    Unconfigured = 4,
    /// The motors answered and the pose read back is within the limits; no torque yet.
    Inactive = 5,
}

impl Mode {
    /// Name as written in logs and messages.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Homing => "homing",
            Mode::Running => "running",
            Mode::Damping => "damping",
            Mode::Off => "off",
            Mode::Unconfigured => "unconfigured",
            Mode::Inactive => "inactive",
        }
    }
}

/// Fault bits (a tick's `faults` is the OR of what happened on it).
pub mod fault {
    /// The hip motor has been silent longer than the watchdog time.
    pub const HIP_TIMEOUT: u32 = 1 << 0;
    /// The knee motor has been silent longer than the watchdog time.
    pub const KNEE_TIMEOUT: u32 = 1 << 1;
    /// A CAN error frame was received.
    pub const CAN_ERROR_FRAME: u32 = 1 << 2;
    /// The bus is off.
    pub const BUS_OFF: u32 = 1 << 3;
    /// A frame could not be decoded (length).
    pub const BAD_FRAME: u32 = 1 << 4;
    /// A reply from an id that is not one of our motors.
    pub const WRONG_ID: u32 = 1 << 5;
    /// More than one reply from a motor in one tick (duplicate or late).
    pub const EXTRA_REPLY: u32 = 1 << 6;
    /// A reply with an implausible value (jump or out of range) was rejected.
    pub const IMPLAUSIBLE: u32 = 1 << 7;
    /// A motor reported a fault code.
    pub const MOTOR_FAULT: u32 = 1 << 8;
    /// A NaN/Inf reached the controller inputs.
    pub const NAN_INPUT: u32 = 1 << 9;
    /// A joint is outside its position limits.
    pub const POSITION_LIMIT: u32 = 1 << 10;
    /// A joint is faster than its velocity limit.
    pub const VELOCITY_LIMIT: u32 = 1 << 11;
    /// The commanded torque was clipped to a limit.
    pub const TORQUE_CLIPPED: u32 = 1 << 12;
    /// Load-cell data is stale (or absent while required).
    pub const LOADCELL_STALE: u32 = 1 << 13;
    /// The learned estimate was invalid this tick.
    pub const ESTIMATE_INVALID: u32 = 1 << 14;
    /// The tick missed its deadline.
    pub const DEADLINE_MISS: u32 = 1 << 15;
    /// A frame could not be sent (queue full or I/O error).
    pub const SEND_FAILED: u32 = 1 << 16;
    /// A stop was requested (signal).
    pub const STOP_REQUESTED: u32 = 1 << 17;
    /// The output guard found a command frame whose decoded torque could exceed a joint's
    /// torque limit and sent a limited command (or Disable) instead (see `crate::safety`).
    pub const OUTPUT_LIMIT: u32 = 1 << 18;

    /// Names of the bits, in bit order.
    pub const NAMES: [&str; 19] = [
        "hip_timeout",
        "knee_timeout",
        "can_error_frame",
        "bus_off",
        "bad_frame",
        "wrong_id",
        "extra_reply",
        "implausible",
        "motor_fault",
        "nan_input",
        "position_limit",
        "velocity_limit",
        "torque_clipped",
        "loadcell_stale",
        "estimate_invalid",
        "deadline_miss",
        "send_failed",
        "stop_requested",
        "output_limit",
    ];

    /// Bits that latch the loop into damping.
    pub const LATCHING: u32 = HIP_TIMEOUT
        | KNEE_TIMEOUT
        | MOTOR_FAULT
        | POSITION_LIMIT
        | VELOCITY_LIMIT
        | BUS_OFF
        | OUTPUT_LIMIT;

    /// Write the names of the set bits, comma-separated, into `out`.
    pub fn describe(bits: u32) -> String {
        NAMES
            .iter()
            .enumerate()
            .filter(|(i, _)| bits & (1 << i) != 0)
            .map(|(_, n)| *n)
            .collect::<Vec<_>>()
            .join(",")
    }
}

/// Everything logged for one tick. `Copy`, fixed size: it goes through the lock-free queue.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TickRecord {
    /// Tick number since the loop started.
    pub tick: u64,
    /// Time since the loop started, s.
    #[serde(deserialize_with = "nan_f64")]
    pub t: f64,
    /// Time on the trajectory, s (negative while homing).
    #[serde(deserialize_with = "nan_f64")]
    pub t_traj: f64,
    /// Loop mode.
    pub mode: Mode,
    /// Fault bits of this tick (see [`fault`]).
    pub faults: u32,
    /// Joint angles, rad.
    #[serde(deserialize_with = "nan_f64_2")]
    pub q: [f64; 2],
    /// Joint velocities, rad/s.
    #[serde(deserialize_with = "nan_f64_2")]
    pub dq: [f64; 2],
    /// Commanded joint torques, N m (host PD output after limits; NaN when not host-PD).
    #[serde(deserialize_with = "nan_f64_2")]
    pub tau: [f64; 2],
    /// Joint angle references, rad.
    #[serde(deserialize_with = "nan_f64_2")]
    pub q_d: [f64; 2],
    /// Joint velocity references, rad/s.
    #[serde(deserialize_with = "nan_f64_2")]
    pub dq_d: [f64; 2],
    /// Desired hip height, m.
    #[serde(deserialize_with = "nan_f64")]
    pub h_d: f64,
    /// Torques the motors report, N m (motor side).
    #[serde(deserialize_with = "nan_f64_2")]
    pub motor_torque: [f64; 2],
    /// Stage-1 learned estimate, N.
    #[serde(deserialize_with = "nan_f64")]
    pub stage1: f64,
    /// Bridged (stage-2) learned estimate, N.
    #[serde(deserialize_with = "nan_f64")]
    pub bridged: f64,
    /// Learned estimate valid.
    pub est_valid: bool,
    /// Observer estimates, N (NaN where unused).
    #[serde(deserialize_with = "nan_f64_n")]
    pub observers: [f64; MAX_OBSERVERS],
    /// Load-cell force, N (NaN without a load cell).
    #[serde(deserialize_with = "nan_f64")]
    pub grf: f64,
    /// Age of the load-cell value, s.
    #[serde(deserialize_with = "nan_f64")]
    pub loadcell_age: f64,
    /// Simulator only: true vertical GRF, N.
    #[serde(deserialize_with = "nan_f64")]
    pub sim_grf: f64,
    /// Simulator only: horizontal GRF, N.
    #[serde(deserialize_with = "nan_f64")]
    pub sim_grf_x: f64,
    /// Simulator only: base height, m.
    #[serde(deserialize_with = "nan_f64")]
    pub sim_z: f64,
    /// Simulator only: foot contact (1/0).
    #[serde(deserialize_with = "nan_f64")]
    pub sim_contact: f64,
    /// Wake-up time minus deadline, ns.
    pub period_error_ns: i64,
    /// Compute time of the tick, ns.
    pub compute_ns: u64,
    /// Replies received this tick per motor.
    pub replies: [u16; 2],
    /// Log records dropped so far (queue full).
    pub dropped: u64,
}

impl Default for TickRecord {
    fn default() -> Self {
        let n = f64::NAN;
        Self {
            tick: 0,
            t: 0.0,
            t_traj: n,
            mode: Mode::Homing,
            faults: 0,
            q: [n; 2],
            dq: [n; 2],
            tau: [n; 2],
            q_d: [n; 2],
            dq_d: [n; 2],
            h_d: n,
            motor_torque: [n; 2],
            stage1: n,
            bridged: n,
            est_valid: false,
            observers: [n; MAX_OBSERVERS],
            grf: n,
            loadcell_age: n,
            sim_grf: n,
            sim_grf_x: n,
            sim_z: n,
            sim_contact: n,
            period_error_ns: 0,
            compute_ns: 0,
            replies: [0; 2],
            dropped: 0,
        }
    }
}

/// JSON writes NaN as `null`; read it back as NaN.
fn nan_f64<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn nan_f64_2<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    let v = <[Option<f64>; 2]>::deserialize(d)?;
    Ok(v.map(|x| x.unwrap_or(f64::NAN)))
}

fn nan_f64_n<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; MAX_OBSERVERS], D::Error> {
    let v = <[Option<f64>; MAX_OBSERVERS]>::deserialize(d)?;
    Ok(v.map(|x| x.unwrap_or(f64::NAN)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_through_json_with_nan() {
        let r = TickRecord {
            tick: 7,
            q: [0.1, f64::NAN],
            faults: fault::WRONG_ID | fault::BUS_OFF,
            ..Default::default()
        };
        let text = serde_json::to_string(&r).unwrap();
        let back: TickRecord = serde_json::from_str(&text).unwrap();
        assert_eq!(back.tick, 7);
        assert_eq!(back.q[0], 0.1);
        assert!(back.q[1].is_nan() && back.grf.is_nan());
        assert_eq!(fault::describe(back.faults), "bus_off,wrong_id");
    }
}
