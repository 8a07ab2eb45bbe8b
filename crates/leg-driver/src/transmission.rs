//! Joint angles from motor angles and motor torques from joint torques.
//!
//! The hip motor drives the hip directly. The knee motor sits coaxial with the hip and drives
//! the knee through a 1:1 belt, so its output angle is `theta_knee = c q1 + q2` with coupling
//! `c = 1` (`c = 0` for a knee motor mounted at the knee). With `theta = A q`,
//! `A = [[1, 0], [c, 1]]`, the joint torques are `tau = A^T tau_theta`, so the motor-side torques
//! are `tau_theta = A^-T tau`: `tau_theta_knee = tau2`, `tau_theta_hip = tau1 - c tau2`.
//!
//! Each motor reports an angle `m` (rad) on its own side; `theta = direction m / gear_ratio -
//! zero_offset` (gear_ratio 1 for actuators that report their output, as MIT-protocol ones do).

use serde::{Deserialize, Serialize};

/// Mapping of one motor to its output axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorAxis {
    /// Reported motor turns per output turn (1 when the motor reports its output side).
    #[serde(default = "one")]
    pub gear_ratio: f64,
    /// +1 or -1: sign between the motor's positive direction and the joint's.
    #[serde(default = "one")]
    pub direction: f64,
    /// Output angle the motor reports when the axis is at its zero, rad.
    #[serde(default)]
    pub zero_offset: f64,
}

fn one() -> f64 {
    1.0
}

impl Default for MotorAxis {
    fn default() -> Self {
        Self {
            gear_ratio: 1.0,
            direction: 1.0,
            zero_offset: 0.0,
        }
    }
}

impl MotorAxis {
    /// Output-axis angle (rad) from the reported motor angle (rad).
    pub fn axis_angle(&self, motor: f64) -> f64 {
        self.direction * motor / self.gear_ratio - self.zero_offset
    }
    /// Output-axis rate (rad/s) from the reported motor velocity (rad/s).
    pub fn axis_rate(&self, motor: f64) -> f64 {
        self.direction * motor / self.gear_ratio
    }
    /// Reported motor angle (rad) for an output-axis angle (rad).
    pub fn motor_angle(&self, axis: f64) -> f64 {
        (axis + self.zero_offset) * self.gear_ratio * self.direction
    }
    /// Reported motor velocity (rad/s) for an output-axis rate (rad/s).
    pub fn motor_rate(&self, axis: f64) -> f64 {
        axis * self.gear_ratio * self.direction
    }
    /// Motor torque (N m) that produces `axis` N m at the output (ideal gearing).
    pub fn motor_torque(&self, axis: f64) -> f64 {
        axis * self.direction / self.gear_ratio
    }
    /// Output torque (N m) of a motor torque (N m).
    pub fn axis_torque(&self, motor: f64) -> f64 {
        motor * self.direction * self.gear_ratio
    }
}

/// The two-motor transmission of the leg.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Transmission {
    /// Hip motor axis.
    #[serde(default)]
    pub hip: MotorAxis,
    /// Knee motor axis.
    #[serde(default)]
    pub knee: MotorAxis,
    /// `c` in `theta_knee = c q1 + q2` (1 for the belt-driven knee with a hip-coaxial motor).
    #[serde(default = "one")]
    pub knee_coupling: f64,
}

impl Default for Transmission {
    fn default() -> Self {
        Self {
            hip: MotorAxis::default(),
            knee: MotorAxis::default(),
            knee_coupling: 1.0,
        }
    }
}

impl Transmission {
    /// Joint angles `q` (rad) from reported motor angles `[hip, knee]` (rad).
    pub fn joint_angles(&self, motor: [f64; 2]) -> [f64; 2] {
        let th = self.hip.axis_angle(motor[0]);
        let tk = self.knee.axis_angle(motor[1]);
        [th, tk - self.knee_coupling * th]
    }
    /// Joint velocities (rad/s) from reported motor velocities (rad/s).
    pub fn joint_rates(&self, motor: [f64; 2]) -> [f64; 2] {
        let th = self.hip.axis_rate(motor[0]);
        let tk = self.knee.axis_rate(motor[1]);
        [th, tk - self.knee_coupling * th]
    }
    /// Reported motor angles (rad) for joint angles (rad).
    pub fn motor_angles(&self, q: [f64; 2]) -> [f64; 2] {
        [
            self.hip.motor_angle(q[0]),
            self.knee.motor_angle(self.knee_coupling * q[0] + q[1]),
        ]
    }
    /// Reported motor velocities (rad/s) for joint velocities (rad/s).
    pub fn motor_rates(&self, dq: [f64; 2]) -> [f64; 2] {
        [
            self.hip.motor_rate(dq[0]),
            self.knee.motor_rate(self.knee_coupling * dq[0] + dq[1]),
        ]
    }
    /// Motor torques (N m) that produce joint torques `tau` (N m): `A^-T tau`.
    pub fn motor_torques(&self, tau: [f64; 2]) -> [f64; 2] {
        [
            self.hip.motor_torque(tau[0] - self.knee_coupling * tau[1]),
            self.knee.motor_torque(tau[1]),
        ]
    }
    /// Joint torques (N m) of motor torques (N m): `A^T tau_theta`.
    pub fn joint_torques(&self, motor: [f64; 2]) -> [f64; 2] {
        let th = self.hip.axis_torque(motor[0]);
        let tk = self.knee.axis_torque(motor[1]);
        [th + self.knee_coupling * tk, tk]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knee_motor_turns_with_q1_plus_q2() {
        let t = Transmission::default();
        let m = t.motor_angles([0.3, -0.6]);
        assert!((m[0] - 0.3).abs() < 1e-12);
        assert!((m[1] + 0.3).abs() < 1e-12);
        let q = t.joint_angles(m);
        assert!((q[0] - 0.3).abs() < 1e-12 && (q[1] + 0.6).abs() < 1e-12);
    }

    #[test]
    fn known_values_with_reversed_motors_a_gear_and_offsets() {
        // Hip: gear 2, direction -1, offset 0.1 rad; knee: direction -1, offset -0.2 rad;
        // theta_knee = q1 + q2. Values worked by hand from the module's formulas.
        let t = Transmission {
            hip: MotorAxis {
                gear_ratio: 2.0,
                direction: -1.0,
                zero_offset: 0.1,
            },
            knee: MotorAxis {
                gear_ratio: 1.0,
                direction: -1.0,
                zero_offset: -0.2,
            },
            knee_coupling: 1.0,
        };
        let close =
            |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12;
        // hip motor (0.3 + 0.1) 2 (-1) = -0.8; knee motor (0.3 - 0.5 - 0.2) (-1) = 0.4.
        assert!(close(t.motor_angles([0.3, -0.5]), [-0.8, 0.4]));
        assert!(close(t.joint_angles([-0.8, 0.4]), [0.3, -0.5]));
        // Rates: hip 1 * 2 * -1 = -2; knee (1 + 2) * -1 = -3.
        assert!(close(t.motor_rates([1.0, 2.0]), [-2.0, -3.0]));
        assert!(close(t.joint_rates([-2.0, -3.0]), [1.0, 2.0]));
        // Torques: hip (2 - (-3)) (-1) / 2 = -2.5; knee -3 (-1) = 3.
        assert!(close(t.motor_torques([2.0, -3.0]), [-2.5, 3.0]));
        assert!(close(t.joint_torques([-2.5, 3.0]), [2.0, -3.0]));
        // The zero pose: the motors report minus their offsets (scaled).
        assert!(close(t.motor_angles([0.0, 0.0]), [-0.2, 0.2]));
    }

    #[test]
    fn torques_follow_the_transpose_and_conserve_power() {
        let t = Transmission {
            hip: MotorAxis {
                gear_ratio: 9.0,
                direction: -1.0,
                zero_offset: 0.1,
            },
            knee: MotorAxis {
                gear_ratio: 9.0,
                direction: 1.0,
                zero_offset: -0.2,
            },
            knee_coupling: 1.0,
        };
        let tau = [2.0, -3.0];
        let mt = t.motor_torques(tau);
        let back = t.joint_torques(mt);
        assert!((back[0] - tau[0]).abs() < 1e-12 && (back[1] - tau[1]).abs() < 1e-12);
        // Power at the joints equals power at the motors.
        let dq = [0.7, -1.1];
        let mv = t.motor_rates(dq);
        let p_joint = tau[0] * dq[0] + tau[1] * dq[1];
        let p_motor = mt[0] * mv[0] + mt[1] * mv[1];
        assert!((p_joint - p_motor).abs() < 1e-12);
        let q = [0.4, -0.9];
        let back = t.joint_angles(t.motor_angles(q));
        assert!((back[0] - q[0]).abs() < 1e-12 && (back[1] - q[1]).abs() < 1e-12);
    }

    #[test]
    fn known_values_with_two_gears_a_partial_coupling_and_offsets() {
        // Hip: gear 3, offset -0.2 rad; knee: gear 2, direction -1, offset 0.1 rad;
        // theta_knee = 0.5 q1 + q2. Values worked by hand from the module's formulas.
        let t = Transmission {
            hip: MotorAxis {
                gear_ratio: 3.0,
                direction: 1.0,
                zero_offset: -0.2,
            },
            knee: MotorAxis {
                gear_ratio: 2.0,
                direction: -1.0,
                zero_offset: 0.1,
            },
            knee_coupling: 0.5,
        };
        let close =
            |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12;
        // hip (0.4 - 0.2) 3 = 0.6; knee (0.5 0.4 - 0.5 + 0.1) 2 (-1) = 0.4.
        assert!(close(t.motor_angles([0.4, -0.5]), [0.6, 0.4]));
        assert!(close(t.joint_angles([0.6, 0.4]), [0.4, -0.5]));
        // Rates: hip 1 * 3 = 3; knee (0.5 + 2) 2 (-1) = -5.
        assert!(close(t.motor_rates([1.0, 2.0]), [3.0, -5.0]));
        assert!(close(t.joint_rates([3.0, -5.0]), [1.0, 2.0]));
        // A hip rate other than 1 (knee (0.5 2 + 2) 2 (-1) = -6; back: 3 - 0.5 2 = 2).
        assert!(close(t.motor_rates([2.0, 2.0]), [6.0, -6.0]));
        assert!(close(t.joint_rates([6.0, -6.0]), [2.0, 2.0]));
        // Torques: hip (2 - 0.5 (-4)) / 3 = 4/3; knee -4 (-1) / 2 = 2.
        assert!(close(t.motor_torques([2.0, -4.0]), [4.0 / 3.0, 2.0]));
        assert!(close(t.joint_torques([4.0 / 3.0, 2.0]), [2.0, -4.0]));
        // Each axis on its own.
        assert!((t.knee.axis_angle(0.4) - (-0.3)).abs() < 1e-12);
        assert!((t.knee.axis_rate(-5.0) - 2.5).abs() < 1e-12);
        assert!((t.knee.motor_torque(-4.0) - 2.0).abs() < 1e-12);
        assert!((t.knee.axis_torque(2.0) - (-4.0)).abs() < 1e-12);
    }

    #[test]
    fn missing_fields_take_the_direct_drive_defaults() {
        let direct = MotorAxis {
            gear_ratio: 1.0,
            direction: 1.0,
            zero_offset: 0.0,
        };
        assert_eq!(MotorAxis::default(), direct);
        let d = Transmission::default();
        assert_eq!((d.hip, d.knee, d.knee_coupling), (direct, direct, 1.0));
        let empty: Transmission = toml::from_str("").unwrap();
        assert_eq!(empty, d);
        let some: Transmission =
            toml::from_str("knee_coupling = 0.0\n[hip]\nzero_offset = 0.25\n").unwrap();
        assert_eq!(
            some.hip,
            MotorAxis {
                zero_offset: 0.25,
                ..direct
            }
        );
        assert_eq!((some.knee, some.knee_coupling), (direct, 0.0));
        assert!(toml::from_str::<Transmission>("[hip]\ngear = 2.0\n").is_err());
    }
}
