//! Analytic planar rigid-body dynamics of the leg on its guide.
//!
//! Generalized coordinates `x = (z, q1, q2)`: `z` the base (hip) height above the ground on the
//! vertical prismatic guide (m), `q1`, `q2` the hip and knee angles (rad, conventions in
//! [`crate::kinematics`]). Bodies: the base (`base_mass + effects.extra_base_mass`, translating
//! with `z`), the thigh and the calf (point masses at their centres of mass plus their pitch
//! inertias). The motors' reflected rotor inertia (armature `rotor_inertia * gear_ratio^2`) adds
//! to the joint diagonal of `M` only (the rotors sit on the carriage axes, their vertical motion
//! is part of the base mass).
//!
//! Equations of motion: `M(x) ddx + h(x, dx) = S^T tau + J_c^T f`, with `S^T tau = (0, tau1,
//! tau2)`, `h` the Coriolis/centrifugal and gravity forces, `J_c` the 2x3 contact Jacobian of the
//! rolling ball foot ([`crate::kinematics::contact_jacobian`]) and `f = (fx, fz)` the ground
//! reaction force on the foot (N, z up). Effects other than `extra_base_mass` (friction, torque
//! scale, sensor effects) are not part of these equations: callers that model them subtract their
//! torques first (e.g. with [`torque_to_grf`]).
//!
//! The GRF implied by a stance sample `(q, dq, ddq, tau)` is available two ways:
//! - [`implied_grf_joint`] ("joint view"): the two joint rows, with the base motion following
//!   from the joints in stance (`z = h(q) + r`, so `dz`, `ddz` from `dq`, `ddq`), solved for
//!   `f = J_q^-T (M_q ddx + h_q - tau)` where `J_q` is the joint block of `J_c`. Both components.
//! - [`implied_grf_momentum`] ("momentum view"): the base row, i.e. the total vertical momentum:
//!   `fz = sum_i m_i (g + a_iz)`, the weight plus mass times vertical centre-of-mass acceleration
//!   of every body. It needs no torques.
//!
//! On a motion that satisfies the stance constraints (foot rolling without slipping) the two
//! agree; on measured data their difference shows unmodelled forces.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, SMatrix, SVector, Vector2, Vector3};

use crate::kinematics::{
    contact_jacobian as contact_rows, foot_velocity_product, stance_base_motion,
};
use crate::robot::Robot;

/// Kinematics of one body's centre of mass: Jacobians (rows over `(z, q1, q2)`) of its x and z
/// position and of its angle, and the velocity-product part of its acceleration.
struct BodyKin {
    mass: f64,
    inertia: f64,
    jx: Vector3<f64>,
    jz: Vector3<f64>,
    jw: Vector3<f64>,
    /// Centre-of-mass height relative to the base, m.
    z_rel: f64,
    /// `dJ/dt dx` for x and z, m/s^2.
    vp: [f64; 2],
}

fn bodies(robot: &Robot, q: [f64; 2], dq: [f64; 2]) -> [BodyKin; 3] {
    let l1 = robot.thigh.length;
    let (c1m, c2m) = (robot.thigh.com, robot.calf.com);
    let (s1, c1) = q[0].sin_cos();
    let (s12, c12) = (q[0] + q[1]).sin_cos();
    let w1 = dq[0];
    let w12 = dq[0] + dq[1];
    [
        BodyKin {
            mass: robot.base_mass_total(),
            inertia: 0.0,
            jx: Vector3::zeros(),
            jz: Vector3::new(1.0, 0.0, 0.0),
            jw: Vector3::zeros(),
            z_rel: 0.0,
            vp: [0.0, 0.0],
        },
        // Thigh COM: (c1m s1, z - c1m c1).
        BodyKin {
            mass: robot.thigh.mass,
            inertia: robot.thigh.inertia,
            jx: Vector3::new(0.0, c1m * c1, 0.0),
            jz: Vector3::new(1.0, c1m * s1, 0.0),
            jw: Vector3::new(0.0, 1.0, 0.0),
            z_rel: -c1m * c1,
            vp: [-c1m * s1 * w1 * w1, c1m * c1 * w1 * w1],
        },
        // Calf COM: (l1 s1 + c2m s12, z - l1 c1 - c2m c12).
        BodyKin {
            mass: robot.calf.mass,
            inertia: robot.calf.inertia,
            jx: Vector3::new(0.0, l1 * c1 + c2m * c12, c2m * c12),
            jz: Vector3::new(1.0, l1 * s1 + c2m * s12, c2m * s12),
            jw: Vector3::new(0.0, 1.0, 1.0),
            z_rel: -l1 * c1 - c2m * c12,
            vp: [
                -l1 * s1 * w1 * w1 - c2m * s12 * w12 * w12,
                l1 * c1 * w1 * w1 + c2m * c12 * w12 * w12,
            ],
        },
    ]
}

/// Mass matrix `M(x)` (3x3, over `(z, q1, q2)`; kg, kg m, kg m^2), including the joint armature
/// and the `extra_base_mass` effect. Depends on the joint angles only.
pub fn mass_matrix(robot: &Robot, q: [f64; 2]) -> Matrix3<f64> {
    let mut m = Matrix3::zeros();
    for b in bodies(robot, q, [0.0, 0.0]) {
        m += b.mass * (b.jx * b.jx.transpose() + b.jz * b.jz.transpose())
            + b.inertia * b.jw * b.jw.transpose();
    }
    m[(1, 1)] += robot.hip.armature();
    m[(2, 2)] += robot.knee.armature();
    m
}

/// Gravity forces `g(x) = dV/dx` (N, N m), the gravity part of [`bias`].
pub fn gravity_forces(robot: &Robot, q: [f64; 2]) -> Vector3<f64> {
    bodies(robot, q, [0.0, 0.0])
        .iter()
        .fold(Vector3::zeros(), |acc, b| {
            acc + b.jz * (b.mass * robot.gravity)
        })
}

/// Bias forces `h(x, dx) = C(x, dx) dx + g(x)` (N, N m): Coriolis/centrifugal plus gravity.
/// `dx = (dz, dq1, dq2)`; `h` does not depend on `z` or `dz`.
pub fn bias(robot: &Robot, q: [f64; 2], dq: [f64; 2]) -> Vector3<f64> {
    let mut h = Vector3::zeros();
    for b in bodies(robot, q, dq) {
        h += b.jx * (b.mass * b.vp[0]) + b.jz * (b.mass * (b.vp[1] + robot.gravity));
    }
    h
}

/// Potential energy `V = sum m_i g z_i` of the moving bodies, J, for base height `z`.
pub fn potential_energy(robot: &Robot, z: f64, q: [f64; 2]) -> f64 {
    bodies(robot, q, [0.0, 0.0])
        .iter()
        .map(|b| b.mass * robot.gravity * (z + b.z_rel))
        .sum()
}

/// Kinetic energy `T = dx^T M dx / 2`, J (armature included).
pub fn kinetic_energy(robot: &Robot, q: [f64; 2], dx: Vector3<f64>) -> f64 {
    0.5 * dx.dot(&(mass_matrix(robot, q) * dx))
}

/// Contact Jacobian of the rolling ball (2x3): rows x and z, columns `(z, q1, q2)`.
pub fn contact_jacobian(robot: &Robot, q: [f64; 2]) -> Matrix2x3<f64> {
    let j = contact_rows(robot, q);
    Matrix2x3::new(j[0][0], j[0][1], j[0][2], j[1][0], j[1][1], j[1][2])
}

/// `dJ_c/dt dx`: the velocity-product part of the contact point acceleration, m/s^2.
pub fn contact_bias(robot: &Robot, q: [f64; 2], dq: [f64; 2]) -> Vector2<f64> {
    let a = foot_velocity_product(robot, q, dq);
    Vector2::new(a[0], a[1])
}

/// Joint block of the contact Jacobian (2x2, columns `q1`, `q2`).
fn joint_block(robot: &Robot, q: [f64; 2]) -> Matrix2<f64> {
    let j = contact_rows(robot, q);
    Matrix2::new(j[0][1], j[0][2], j[1][1], j[1][2])
}

/// Generalized stance velocity and acceleration `(dx, ddx)` from joint motion, with the base
/// following the joints (`z = h(q) + r`).
pub fn stance_motion(
    robot: &Robot,
    q: [f64; 2],
    dq: [f64; 2],
    ddq: [f64; 2],
) -> (Vector3<f64>, Vector3<f64>) {
    let (dz, ddz) = stance_base_motion(robot, q, dq, ddq);
    (
        Vector3::new(dz, dq[0], dq[1]),
        Vector3::new(ddz, ddq[0], ddq[1]),
    )
}

/// Solve `J_q^T f = v`; NaN when the joint block is singular (calf vertical).
fn solve_transpose(robot: &Robot, q: [f64; 2], v: Vector2<f64>) -> [f64; 2] {
    match joint_block(robot, q).transpose().try_inverse() {
        Some(inv) => {
            let f = inv * v;
            [f[0], f[1]]
        }
        None => [f64::NAN, f64::NAN],
    }
}

/// GRF `(fx, fz)` (N) implied through the joints by a stance sample: joint angles `q` (rad),
/// rates `dq` (rad/s), accelerations `ddq` (rad/s^2) and applied joint torques `tau` (N m).
///
/// Uses the two joint rows of `M ddx + h = S^T tau + J_c^T f` with the base motion from the
/// stance kinematics: `f = J_q^-T (M_q ddx + h_q - tau)`. NaN when the calf is vertical
/// (`J_q` singular).
pub fn implied_grf_joint(
    robot: &Robot,
    q: [f64; 2],
    dq: [f64; 2],
    ddq: [f64; 2],
    tau: [f64; 2],
) -> [f64; 2] {
    let (_, ddx) = stance_motion(robot, q, dq, ddq);
    let lhs = mass_matrix(robot, q) * ddx + bias(robot, q, dq);
    solve_transpose(robot, q, Vector2::new(lhs[1] - tau[0], lhs[2] - tau[1]))
}

/// Vertical GRF (N) implied by the total vertical momentum in stance:
/// `fz = sum_i m_i (g + a_iz)` over base, thigh and calf, with the base acceleration from the
/// stance kinematics. Needs no torques.
pub fn implied_grf_momentum(robot: &Robot, q: [f64; 2], dq: [f64; 2], ddq: [f64; 2]) -> f64 {
    let (_, ddx) = stance_motion(robot, q, dq, ddq);
    bodies(robot, q, dq)
        .iter()
        .map(|b| b.mass * (robot.gravity + b.jz.dot(&ddx) + b.vp[1]))
        .sum()
}

/// The static stance map from joint torques to GRF: `f = -J_q^-T tau` (N from N m). It is the
/// part of [`implied_grf_joint`] that the torques contribute; use it to turn friction torques
/// into GRF signatures. NaN when the calf is vertical.
pub fn torque_to_grf(robot: &Robot, q: [f64; 2], tau: [f64; 2]) -> [f64; 2] {
    solve_transpose(robot, q, Vector2::new(-tau[0], -tau[1]))
}

/// Joint torques (N m) the rigid-body model needs for a motion off the ground (no contact
/// force): joint angles `q` (rad), rates `dq` (rad/s), accelerations `ddq` (rad/s^2). The
/// joint rows of `M ddx + h = S^T tau`, the standard identification equation.
///
/// `base_held`: the carriage is held on a stop (the leg lifted for identification), so
/// `ddz = 0`; otherwise the base flies freely on the guide (flight phase, guide friction
/// neglected) and `ddz` follows from the base row, `M_zz ddz + M_zq ddq + h_z = 0`.
pub fn off_ground_joint_torques(
    robot: &Robot,
    q: [f64; 2],
    dq: [f64; 2],
    ddq: [f64; 2],
    base_held: bool,
) -> [f64; 2] {
    let m = mass_matrix(robot, q);
    let h = bias(robot, q, dq);
    let ddz = if base_held {
        0.0
    } else {
        -(m[(0, 1)] * ddq[0] + m[(0, 2)] * ddq[1] + h[0]) / m[(0, 0)]
    };
    let ddx = Vector3::new(ddz, ddq[0], ddq[1]);
    let lhs = m * ddx + h;
    [lhs[1], lhs[2]]
}

/// Constrained stance dynamics: the generalized accelerations `ddx` and the GRF `f = (fx, fz)`
/// for state `(q, dq)` with the foot rolling without slipping, given joint torques `tau`.
/// Solves `[M, -J_c^T; J_c, 0] [ddx; f] = [S^T tau - h; -dJ_c dx]`. `dq` are the joint rates;
/// the base rate follows from the stance constraint. `None` when the system is singular.
pub fn stance_forward_dynamics(
    robot: &Robot,
    q: [f64; 2],
    dq: [f64; 2],
    tau: [f64; 2],
) -> Option<(Vector3<f64>, [f64; 2])> {
    let m = mass_matrix(robot, q);
    let jc = contact_jacobian(robot, q);
    let h = bias(robot, q, dq);
    let a = contact_bias(robot, q, dq);
    let mut k = SMatrix::<f64, 5, 5>::zeros();
    k.fixed_view_mut::<3, 3>(0, 0).copy_from(&m);
    k.fixed_view_mut::<3, 2>(0, 3).copy_from(&(-jc.transpose()));
    k.fixed_view_mut::<2, 3>(3, 0).copy_from(&jc);
    let rhs =
        SVector::<f64, 5>::from_column_slice(&[-h[0], tau[0] - h[1], tau[1] - h[2], -a[0], -a[1]]);
    let sol = k.lu().solve(&rhs)?;
    Some((Vector3::new(sol[0], sol[1], sol[2]), [sol[3], sol[4]]))
}

/// Unconstrained (flight) dynamics: `ddx = M^-1 (S^T tau - h)`.
pub fn flight_forward_dynamics(
    robot: &Robot,
    q: [f64; 2],
    dq: [f64; 2],
    tau: [f64; 2],
) -> Option<Vector3<f64>> {
    let rhs = Vector3::new(0.0, tau[0], tau[1]) - bias(robot, q, dq);
    mass_matrix(robot, q).cholesky().map(|c| c.solve(&rhs))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::inverse;

    fn robots() -> Vec<Robot> {
        let mut unequal = Robot::seed();
        unequal.thigh.length = 0.25;
        unequal.calf.length = 0.21;
        unequal.calf.com = 0.08;
        unequal.effects.extra_base_mass = 0.4;
        vec![Robot::seed(), Robot::authors(), unequal]
    }

    #[test]
    fn off_ground_torques_invert_the_flight_and_held_dynamics() {
        for r in robots() {
            let (q, dq, tau) = ([0.7, -1.1], [1.3, -2.0], [1.5, -0.8]);
            // free base: the inverse of flight_forward_dynamics
            let ddx = flight_forward_dynamics(&r, q, dq, tau).expect("mass matrix positive");
            let back = off_ground_joint_torques(&r, q, dq, [ddx[1], ddx[2]], false);
            assert!(
                (back[0] - tau[0]).abs() < 1e-9 && (back[1] - tau[1]).abs() < 1e-9,
                "{back:?}"
            );
            // held base at rest: the gravity torques
            let g = gravity_forces(&r, q);
            let held = off_ground_joint_torques(&r, q, [0.0, 0.0], [0.0, 0.0], true);
            assert!((held[0] - g[1]).abs() < 1e-12 && (held[1] - g[2]).abs() < 1e-12);
            // held base in motion: the joint block of M ddq + h
            let ddq = [3.0, -4.0];
            let m = mass_matrix(&r, q);
            let h = bias(&r, q, dq);
            let t = off_ground_joint_torques(&r, q, dq, ddq, true);
            assert!((t[0] - (m[(1, 1)] * ddq[0] + m[(1, 2)] * ddq[1] + h[1])).abs() < 1e-12);
            assert!((t[1] - (m[(2, 1)] * ddq[0] + m[(2, 2)] * ddq[1] + h[2])).abs() < 1e-12);
        }
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite() {
        for r in robots() {
            for q in [[0.3, -0.6], [1.0, -2.1], [-0.4, 0.9], [0.0, 0.0]] {
                let m = mass_matrix(&r, q);
                assert!((m - m.transpose()).norm() < 1e-15);
                let eig = m.symmetric_eigenvalues();
                assert!(eig.iter().all(|&e| e > 0.0), "{eig}");
                assert!((m[(0, 0)] - r.total_mass()).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn gravity_is_gradient_of_potential() {
        for r in robots() {
            let x = [0.3, 0.8, -1.4];
            let g = gravity_forces(&r, [x[1], x[2]]);
            let eps = 1e-6;
            for k in 0..3 {
                let mut p = x;
                let mut m = x;
                p[k] += eps;
                m[k] -= eps;
                let fd = (potential_energy(&r, p[0], [p[1], p[2]])
                    - potential_energy(&r, m[0], [m[1], m[2]]))
                    / (2.0 * eps);
                assert!((fd - g[k]).abs() < 1e-7, "g[{k}] {fd} vs {}", g[k]);
            }
            assert!((g[0] - r.weight()).abs() < 1e-12);
        }
    }

    #[test]
    fn coriolis_matches_finite_difference_lagrangian() {
        // C dx = dM/dt dx - 1/2 d/dx (dx^T M dx), from finite differences of M.
        for r in robots() {
            let q = [0.7, -1.3];
            let dx = Vector3::new(0.2, 1.7, -2.9);
            let eps = 1e-6;
            let dm = |k: usize| {
                let mut p = [0.0, q[0], q[1]];
                let mut m = p;
                p[k] += eps;
                m[k] -= eps;
                (mass_matrix(&r, [p[1], p[2]]) - mass_matrix(&r, [m[1], m[2]])) / (2.0 * eps)
            };
            let dms: Vec<Matrix3<f64>> = (0..3).map(dm).collect();
            let mdot = dms[0] * dx[0] + dms[1] * dx[1] + dms[2] * dx[2];
            let grad = Vector3::new(
                dx.dot(&(dms[0] * dx)),
                dx.dot(&(dms[1] * dx)),
                dx.dot(&(dms[2] * dx)),
            );
            let c_dx = mdot * dx - 0.5 * grad;
            let h = bias(&r, q, [dx[1], dx[2]]) - gravity_forces(&r, q);
            assert!((c_dx - h).norm() < 1e-7, "{c_dx} vs {h}");
            // dM/dt - 2C is skew: dx^T (dM/dt - 2C) dx = 0 <=> dx^T C dx = dx^T dM/dt dx / 2.
            assert!((dx.dot(&h) - 0.5 * dx.dot(&(mdot * dx))).abs() < 1e-7);
        }
    }

    fn rk4_flight(r: &Robot, x: &mut [f64; 3], v: &mut Vector3<f64>, dt: f64) {
        let f = |x: [f64; 3], v: Vector3<f64>| {
            flight_forward_dynamics(r, [x[1], x[2]], [v[1], v[2]], [0.0, 0.0]).unwrap()
        };
        let add = |x: [f64; 3], d: Vector3<f64>, s: f64| {
            [x[0] + s * d[0], x[1] + s * d[1], x[2] + s * d[2]]
        };
        let k1v = f(*x, *v);
        let k1x = *v;
        let k2v = f(add(*x, k1x, dt / 2.0), *v + k1v * (dt / 2.0));
        let k2x = *v + k1v * (dt / 2.0);
        let k3v = f(add(*x, k2x, dt / 2.0), *v + k2v * (dt / 2.0));
        let k3x = *v + k2v * (dt / 2.0);
        let k4v = f(add(*x, k3x, dt), *v + k3v * dt);
        let k4x = *v + k3v * dt;
        *x = add(*x, k1x + k2x * 2.0 + k3x * 2.0 + k4x, dt / 6.0);
        *v += (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (dt / 6.0);
    }

    #[test]
    fn passive_flight_conserves_energy() {
        for r in robots() {
            let mut x = [1.0, 0.5, -1.0];
            let mut v = Vector3::new(0.0, 6.0, -9.0);
            let energy = |x: &[f64; 3], v: &Vector3<f64>| {
                kinetic_energy(&r, [x[1], x[2]], *v) + potential_energy(&r, x[0], [x[1], x[2]])
            };
            let e0 = energy(&x, &v);
            for _ in 0..5000 {
                rk4_flight(&r, &mut x, &mut v, 1e-4);
            }
            let e1 = energy(&x, &v);
            assert!((e1 - e0).abs() < 1e-8 * e0.abs().max(1.0), "{e0} -> {e1}");
        }
    }

    #[test]
    fn static_stance_grf_is_total_weight() {
        for r in robots() {
            let q = inverse(&r, 0.25).unwrap();
            // Torques that hold the leg still: from the constrained statics with fx = 0.
            let g = gravity_forces(&r, q);
            let jq = joint_block(&r, q);
            let fz = r.weight();
            let tau = [g[1] - jq[(1, 0)] * fz, g[2] - jq[(1, 1)] * fz];
            let f = implied_grf_joint(&r, q, [0.0; 2], [0.0; 2], tau);
            assert!(f[0].abs() < 1e-9, "fx {}", f[0]);
            assert!((f[1] - fz).abs() < 1e-9, "fz {}", f[1]);
            let fm = implied_grf_momentum(&r, q, [0.0; 2], [0.0; 2]);
            assert!((fm - r.weight()).abs() < 1e-12);
            // The constrained dynamics with those torques stays at rest and carries the weight.
            let (ddx, fd) = stance_forward_dynamics(&r, q, [0.0; 2], tau).unwrap();
            assert!(ddx.norm() < 1e-9, "{ddx}");
            assert!((fd[1] - fz).abs() < 1e-9 && fd[0].abs() < 1e-9);
        }
    }

    #[test]
    fn views_agree_with_constrained_dynamics_on_a_consistent_motion() {
        // Drive the rolling-ball stance dynamics with a PD tracking a sinusoidal height and
        // check that both views recover the constraint force from (q, dq, ddq, tau).
        for r in robots() {
            let mut q = inverse(&r, 0.25).unwrap();
            let mut dq = [0.0, 0.0];
            let dt = 1e-4;
            let mut worst = [0.0f64; 3];
            let mut swing = (f64::INFINITY, f64::NEG_INFINITY);
            for i in 0..20_000 {
                let t = i as f64 * dt;
                let hd = 0.25 + 0.06 * (2.0 * std::f64::consts::PI * 1.5 * t).sin();
                let qd = inverse(&r, hd).unwrap();
                let tau = [
                    r.gains.kp * (qd[0] - q[0]) - r.gains.kd * dq[0],
                    r.gains.kp * (qd[1] - q[1]) - r.gains.kd * dq[1],
                ];
                let (ddx, f) = stance_forward_dynamics(&r, q, dq, tau).unwrap();
                let ddq = [ddx[1], ddx[2]];
                let fj = implied_grf_joint(&r, q, dq, ddq, tau);
                let fm = implied_grf_momentum(&r, q, dq, ddq);
                worst[0] = worst[0].max((fj[0] - f[0]).abs());
                worst[1] = worst[1].max((fj[1] - f[1]).abs());
                worst[2] = worst[2].max((fm - f[1]).abs());
                swing = (swing.0.min(f[1]), swing.1.max(f[1]));
                // semi-implicit Euler on the joints (the base follows from the constraint)
                dq = [dq[0] + ddq[0] * dt, dq[1] + ddq[1] * dt];
                q = [q[0] + dq[0] * dt, q[1] + dq[1] * dt];
            }
            assert!(swing.1 - swing.0 > 1.0, "the motion is dynamic: {swing:?}");
            assert!(worst.iter().all(|&w| w < 1e-8), "{worst:?}");
        }
    }

    #[test]
    fn torque_map_is_the_torque_part_of_the_joint_view() {
        let r = Robot::authors();
        // First sample of the authors' nearly static raisim-valid1.csv.
        let q = [1.056841, -2.142881];
        let tau = [-0.675034, 3.394038];
        let f = torque_to_grf(&r, q, tau);
        let fj = implied_grf_joint(&r, q, [0.0; 2], [0.0; 2], tau);
        let g = gravity_forces(&r, q);
        let fg = solve_transpose(&r, q, Vector2::new(g[1], g[2]));
        assert!((fj[0] - (f[0] + fg[0])).abs() < 1e-9 && (fj[1] - (f[1] + fg[1])).abs() < 1e-9);
        // Their recorded GRF there is 19.670 N; the weight is 19.708 N.
        assert!((fj[1] - 19.67).abs() < 0.5, "{fj:?}");
    }
}
