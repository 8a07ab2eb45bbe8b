//! Lifted runs: the carriage held on a stop, the foot in the air, the joints following a
//! joint-space reference (e.g. independent hip and knee multi-sines for joint identification).
//!
//! The same joint PD as [`crate::run`] (`tau = Kp (q_d - q_meas) + Kd (dq_d - dq_meas)`, each
//! clipped to its joint's continuous torque limit), the same sensors (state delay, encoder
//! noise, load-cell lag and noise) and the same columns ([`crate::COLUMNS`]) on a
//! [`Plant::lifted`]: `grf` is then what the load cell reads with no force on the foot (its
//! noise), `contact` 0, `z_base` the held height, `h_d` the hip height above the foot centre of
//! the reference angles. Before the first row the PD holds the first reference pose for
//! [`crate::run::PRE_ROLL`] s (not logged).

use leg_log::Log;
use leg_model::{Robot, kinematics};

use crate::error::SimError;
use crate::plant::Plant;
use crate::run::{PRE_ROLL, RunData, SimOptions};
use crate::sensors::Sensors;

/// Simulate the lifted leg tracking joint references `q_d` (rad, `[hip, knee]` per control
/// period) with rates `dq_d` (rad/s); run id 0, `t` from 0. Errors name the first bad sample.
pub fn simulate_lifted(
    robot: &Robot,
    q_d: &[[f64; 2]],
    dq_d: &[[f64; 2]],
    seed: u64,
    options: &SimOptions,
) -> Result<Log, SimError> {
    let mut out = RunData::default();
    lifted_into(robot, q_d, dq_d, seed, options, &mut out)?;
    out.into_log()
}

/// [`simulate_lifted`], appending the rows to `out`.
pub fn lifted_into(
    robot: &Robot,
    q_d: &[[f64; 2]],
    dq_d: &[[f64; 2]],
    seed: u64,
    options: &SimOptions,
    out: &mut RunData,
) -> Result<(), SimError> {
    robot.validate()?;
    if q_d.is_empty() {
        return Err(SimError::Parameter {
            name: "q_d",
            reason: "the reference is empty".into(),
        });
    }
    if dq_d.len() != q_d.len() {
        return Err(SimError::Parameter {
            name: "dq_d",
            reason: format!("{} samples, q_d has {}", dq_d.len(), q_d.len()),
        });
    }
    let limits = [
        (robot.hip.lower, robot.hip.upper),
        (robot.knee.lower, robot.knee.upper),
    ];
    for (k, (q, dq)) in q_d.iter().zip(dq_d).enumerate() {
        for j in 0..2 {
            if !(q[j].is_finite() && q[j] >= limits[j].0 && q[j] <= limits[j].1) {
                return Err(SimError::Parameter {
                    name: "q_d",
                    reason: format!(
                        "sample {k}, joint {}: {} rad, outside the joint limits [{}, {}] rad",
                        j + 1,
                        q[j],
                        limits[j].0,
                        limits[j].1
                    ),
                });
            }
            if !dq[j].is_finite() {
                return Err(SimError::Parameter {
                    name: "dq_d",
                    reason: format!("sample {k}, joint {}: not finite", j + 1),
                });
            }
        }
    }
    let dt = robot.control_period;
    let mut plant = Plant::lifted(robot, q_d[0], options.plant)?;
    let (kp, kd) = (robot.gains.kp, robot.gains.kd);
    let tau_max = [robot.hip.torque_limit, robot.knee.torque_limit];
    for _ in 0..(PRE_ROLL / dt).round() as usize {
        let s = plant.state();
        let mut tau = [0.0; 2];
        for j in 0..2 {
            tau[j] = (kp * (q_d[0][j] - s.q[j]) - kd * s.dq[j]).clamp(-tau_max[j], tau_max[j]);
        }
        plant.step(tau);
    }
    let mut sensors = Sensors::new(&robot.effects, dt, seed)?;
    let mut state = plant.state();
    for (k, (qd, dqd)) in q_d.iter().zip(dq_d).enumerate() {
        let (q, dq) = sensors.joints(&state);
        let mut tau = [0.0; 2];
        for j in 0..2 {
            let u = kp * (qd[j] - q[j]) + kd * (dqd[j] - dq[j]);
            tau[j] = u.clamp(-tau_max[j], tau_max[j]);
        }
        let next = plant.step(tau);
        if !(next.q.iter().chain(next.dq.iter()).all(|v| v.is_finite()) && next.z.is_finite()) {
            return Err(SimError::Diverged {
                run: 0,
                t: next.t,
                what: "state not finite",
            });
        }
        let grf = sensors.grf(next.grf[1]);
        let row = [
            k as f64 * dt,
            q[0],
            q[1],
            dq[0],
            dq[1],
            tau[0],
            tau[1],
            grf,
            if next.contact { 1.0 } else { 0.0 },
            next.grf[0],
            state.z,
            0.0,
            kinematics::hip_height(robot, *qd),
            next.grf[1],
        ];
        for (c, v) in out.columns.iter_mut().zip(row) {
            c.push(v);
        }
        state = next;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep(robot: &Robot, seconds: f64) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
        let dt = robot.control_period;
        let n = (seconds / dt) as usize;
        let mut q = Vec::with_capacity(n);
        let mut dq = Vec::with_capacity(n);
        for k in 0..n {
            let t = k as f64 * dt;
            let w1 = 2.0 * std::f64::consts::PI * 0.7;
            let w2 = 2.0 * std::f64::consts::PI * 1.1;
            q.push([0.5 + 0.3 * (w1 * t).sin(), -1.0 + 0.4 * (w2 * t).sin()]);
            dq.push([0.3 * w1 * (w1 * t).cos(), 0.4 * w2 * (w2 * t).cos()]);
        }
        (q, dq)
    }

    #[test]
    fn the_lifted_leg_tracks_its_joints_with_the_foot_in_the_air() {
        let robot = Robot::seed();
        let (q, dq) = sweep(&robot, 3.0);
        let log = simulate_lifted(&robot, &q, &dq, 1, &SimOptions::default()).expect("runs");
        let col = |n: &str| log.column(n).expect("column").to_vec();
        let (q1, q2, grf, z) = (col("q1"), col("q2"), col("grf_true"), col("z_base"));
        assert!(grf.iter().all(|f| f.abs() < 1e-9), "the foot touched");
        let z0 = z[10];
        assert!(
            z.iter().all(|v| (v - z0).abs() < 1e-3),
            "the carriage moved"
        );
        let err = (500..1500)
            .map(|k| (q1[k] - q[k][0]).abs().max((q2[k] - q[k][1]).abs()))
            .fold(0.0, f64::max);
        assert!(err < 0.2, "tracking error {err} rad");
    }

    #[test]
    fn references_outside_the_joint_limits_are_refused() {
        let robot = Robot::seed();
        let q = vec![[0.0, -3.0]; 10];
        let dq = vec![[0.0, 0.0]; 10];
        let err = simulate_lifted(&robot, &q, &dq, 1, &SimOptions::default()).unwrap_err();
        assert!(err.to_string().contains("joint 2"), "{err}");
    }
}
