//! The joint set-points of each tick: the soft start (hold the pose read back at start while
//! the PD gains ramp up from zero), homing (a smooth rest-to-rest move to the reference's first
//! pose), settling there, then the [`Reference`] (a hip-height trajectory through inverse
//! kinematics, or joint references). All set-points are clamped into the joint position limits.

use leg_model::{ModelError, Robot};

use crate::control::{Limits, clamp_reference};
use crate::reference::Reference;

/// One tick's set-point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Joint angles (hip, knee), rad, within the position limits.
    pub q_d: [f64; 2],
    /// Joint rates, rad/s.
    pub dq_d: [f64; 2],
    /// Hip height, m (NaN during the soft start and homing).
    pub h_d: f64,
    /// Time on the trajectory, s (negative before it starts).
    pub t_traj: f64,
}

/// The set-point generator (plain data; allocation-free after construction).
pub struct Setpoints {
    robot: Robot,
    reference: Reference,
    limits: Limits,
    soft_ticks: u64,
    homing_ticks: u64,
    settle_ticks: u64,
    period: f64,
    q_start: [f64; 2],
    q_first: [f64; 2],
    last_qd: [f64; 2],
}

impl Setpoints {
    /// Set-points for `robot` following `reference` (time 0 = end of settling) after
    /// `soft_ticks`, `homing_ticks` (at least 1) and `settle_ticks` ticks of `period` s, within
    /// `limits`.
    pub fn new(
        robot: Robot,
        reference: Reference,
        limits: Limits,
        [soft_ticks, homing_ticks, settle_ticks]: [u64; 3],
        period: f64,
    ) -> Self {
        Self {
            robot,
            reference,
            limits,
            soft_ticks,
            homing_ticks: homing_ticks.max(1),
            settle_ticks,
            period,
            q_start: [0.0; 2],
            q_first: [0.0; 2],
            last_qd: [0.0; 2],
        }
    }

    /// Plan the homing target, the reference's first pose; fails when it is unreachable.
    pub fn plan(&mut self) -> Result<(), ModelError> {
        self.q_first = clamp_reference(self.reference.first_pose(&self.robot)?, &self.limits);
        Ok(())
    }

    /// Take `q` (rad) as the start pose: the soft start holds it, homing leaves from it.
    pub fn set_start(&mut self, q: [f64; 2]) {
        self.q_start = q;
        self.last_qd = q;
    }

    /// Ticks before the trajectory starts: soft start, homing, settling.
    pub fn lead_ticks(&self) -> u64 {
        self.soft_ticks + self.homing_ticks + self.settle_ticks
    }

    /// The fraction of the PD gains in use at `tick`: ramping from 0 to 1 over the soft start.
    pub fn gain_ramp(&self, tick: u64) -> f64 {
        if tick < self.soft_ticks {
            tick as f64 / self.soft_ticks as f64
        } else {
            1.0
        }
    }

    /// The set-point at `tick`. A height the leg cannot reach keeps the last reachable pose.
    pub fn sample(&mut self, tick: u64) -> Setpoint {
        let (q_d, dq_d, h_d, t_traj) = self.raw(tick);
        Setpoint {
            q_d: clamp_reference(q_d, &self.limits),
            dq_d,
            h_d,
            t_traj,
        }
    }

    fn raw(&mut self, tick: u64) -> ([f64; 2], [f64; 2], f64, f64) {
        let t_traj = (tick as f64 - self.lead_ticks() as f64) * self.period;
        // Soft start: hold the pose read back at start while the gains ramp up.
        if tick < self.soft_ticks {
            return (self.q_start, [0.0; 2], f64::NAN, t_traj);
        }
        let k = tick - self.soft_ticks;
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
                self.reference.first_height(&self.robot),
                t_traj,
            );
        }
        let (q, dq, h) = self.reference.sample(&self.robot, t_traj, self.last_qd);
        self.last_qd = q;
        (q, dq, h, t_traj)
    }
}
