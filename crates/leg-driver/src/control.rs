//! The control law and the safety checks of one tick, as pure functions (property-tested).

use crate::config::LimitsConfig;
use crate::protocol::{MotorCommand, MotorRanges};
use crate::record::fault;
use crate::safety::{Seen, Steps, Window};
use crate::transmission::Transmission;

/// Limits of one joint in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointBounds {
    /// Lowest angle, rad.
    pub lower: f64,
    /// Highest angle, rad.
    pub upper: f64,
    /// Largest speed, rad/s.
    pub velocity: f64,
    /// Largest joint torque, N m.
    pub torque: f64,
}

/// Everything the safety layer checks against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Hip and knee joint limits.
    pub joints: [JointBounds; 2],
    /// Largest motor torque per motor, N m (the motor model's range, both signs).
    pub motor_torque: [f64; 2],
    /// Largest motor-side damping gain that keeps torque within limits at the velocity limit,
    /// N m s/rad.
    pub max_damping_kd: f64,
    /// Joint torque one encoding step of the motors' torque fields can add, N m (hip, knee):
    /// the host clips to the limit less this, so the torque the motor decodes stays within it.
    pub torque_step: [f64; 2],
}

impl Limits {
    /// Limits from the configuration and the motor models.
    pub fn new(cfg: &LimitsConfig, ranges: [&MotorRanges; 2], tr: &Transmission) -> Self {
        let j = |l: &crate::config::JointLimits| JointBounds {
            lower: l.lower.get(),
            upper: l.upper.get(),
            velocity: l.velocity.get(),
            torque: l.torque.get(),
        };
        let joints = [j(&cfg.hip), j(&cfg.knee)];
        let motor_torque = [
            ranges[0].t_max.min(-ranges[0].t_min),
            ranges[1].t_max.min(-ranges[1].t_min),
        ];
        // Motor-side damping at the fastest allowed motor speed must stay within the joint
        // torque limits.
        let vmax = tr
            .motor_rates([joints[0].velocity, joints[1].velocity])
            .iter()
            .map(|v| v.abs())
            .fold(0.0, f64::max)
            .max(1e-9);
        let tmin = joints[0]
            .torque
            .min(joints[1].torque)
            .min(motor_torque[0])
            .min(motor_torque[1]);
        let t_steps = [Steps::of(ranges[0]).t, Steps::of(ranges[1]).t];
        let cols = [tr.joint_torques([1.0, 0.0]), tr.joint_torques([0.0, 1.0])];
        let torque_step =
            [0, 1].map(|j| cols[0][j].abs() * t_steps[0] + cols[1][j].abs() * t_steps[1]);
        Self {
            joints,
            motor_torque,
            max_damping_kd: 0.5 * tmin / vmax,
            torque_step,
        }
    }
}

/// `tau = Kp (q_d - q) + Kd (dq_d - dq)`, N m.
pub fn host_pd(
    q: [f64; 2],
    dq: [f64; 2],
    q_d: [f64; 2],
    dq_d: [f64; 2],
    kp: f64,
    kd: f64,
) -> [f64; 2] {
    [
        kp * (q_d[0] - q[0]) + kd * (dq_d[0] - dq[0]),
        kp * (q_d[1] - q[1]) + kd * (dq_d[1] - dq[1]),
    ]
}

/// Clamp joint references into the position limits (NaN becomes the midpoint of the range).
pub fn clamp_reference(q_d: [f64; 2], limits: &Limits) -> [f64; 2] {
    let c = |v: f64, b: &JointBounds| {
        if v.is_nan() {
            0.5 * (b.lower + b.upper)
        } else {
            v.clamp(b.lower, b.upper)
        }
    };
    [c(q_d[0], &limits.joints[0]), c(q_d[1], &limits.joints[1])]
}

/// Fault bits of a measured state: NaN, position and velocity limits.
pub fn check_state(q: [f64; 2], dq: [f64; 2], limits: &Limits) -> u32 {
    let mut f = 0;
    for i in 0..2 {
        let b = &limits.joints[i];
        if !q[i].is_finite() || !dq[i].is_finite() {
            f |= fault::NAN_INPUT;
            continue;
        }
        if q[i] < b.lower || q[i] > b.upper {
            f |= fault::POSITION_LIMIT;
        }
        if dq[i].abs() > b.velocity {
            f |= fault::VELOCITY_LIMIT;
        }
    }
    f
}

/// Joint torques within the joint limits, and the motor torques that produce them within the
/// motor limits (scaling both together so the direction of the joint torque is kept).
/// Returns `(joint torques, motor torques, clipped)`; NaN input gives zero torque, clipped.
#[allow(clippy::needless_range_loop)] // hip/knee arrays indexed in parallel
pub fn limit_torques(
    tau: [f64; 2],
    limits: &Limits,
    tr: &Transmission,
) -> ([f64; 2], [f64; 2], bool) {
    let mut clipped = false;
    let mut t = [0.0; 2];
    for i in 0..2 {
        let lim = (limits.joints[i].torque - limits.torque_step[i]).max(0.0);
        t[i] = if tau[i].is_nan() {
            clipped = true;
            0.0
        } else {
            let c = tau[i].clamp(-lim, lim);
            clipped |= c != tau[i];
            c
        };
    }
    let m = tr.motor_torques(t);
    let mut scale: f64 = 1.0;
    for i in 0..2 {
        let lim = limits.motor_torque[i];
        if m[i].abs() > lim {
            scale = scale.min(lim / m[i].abs());
        }
    }
    if scale < 1.0 || !scale.is_finite() {
        clipped = true;
        let s = if scale.is_finite() { scale } else { 0.0 };
        t = [t[0] * s, t[1] * s];
        let m = tr.motor_torques(t);
        return (t, m, clipped);
    }
    (t, m, clipped)
}

/// The host-PD command: feed-forward torque only, motor gains zero.
pub fn torque_command(t_motor: f64) -> MotorCommand {
    MotorCommand {
        p_des: 0.0,
        v_des: 0.0,
        kp: 0.0,
        kd: 0.0,
        t_ff: t_motor,
    }
}

/// Motor-side gains `(kp, kd)` per motor for joint-space gains: the axis stiffness of a motor
/// with gear ratio `g` is `g^2` times its own, so the joint gains are divided by `g^2`. The motor
/// law is diagonal in the motor axes: with a knee coupling `c != 0` the joint-space stiffness is
/// `Kp A^T A` (see [`crate::transmission`]), not `Kp`; the torque bound below holds either way.
pub fn motor_gains(kp: f64, kd: f64, tr: &Transmission) -> [(f64, f64); 2] {
    [tr.hip.gear_ratio, tr.knee.gear_ratio].map(|g| (kp / (g * g), kd / (g * g)))
}

/// Motor-side PD commands towards the joint references `q_d` (rad), `dq_d` (rad/s) with
/// motor gains `gains` (see [`motor_gains`]), bounded so that the motor's own law, at every
/// state in each motor's window around its reported state `seen`, keeps the joint torques
/// within the limits (with one encoding step of every field of the motor models `ranges` to
/// spare; targets clamped into their encodable ranges). The position and
/// velocity targets are moved towards the reported state by a common factor until the
/// torque fits; with no room left they equal the reported state, and when even then the gains
/// on the motion the window allows would exceed a limit, the gains are scaled down too. Returns the commands, the
/// joint torques they give at the reported state (N m) and whether the targets were pulled in.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)] // hip/knee in parallel
pub fn motor_pd_commands(
    seen: [Seen; 2],
    q_d: [f64; 2],
    dq_d: [f64; 2],
    gains: [(f64, f64); 2],
    windows: [Window; 2],
    ranges: [&MotorRanges; 2],
    limits: &Limits,
    tr: &Transmission,
) -> ([MotorCommand; 2], [f64; 2], bool) {
    // Targets the motors can decode (the encoder would clamp them anyway, changing the torque).
    let mut mp = tr.motor_angles(q_d);
    let mut mv = tr.motor_rates(dq_d);
    let steps = ranges.map(Steps::of);
    for i in 0..2 {
        mp[i] = mp[i].clamp(ranges[i].p_min, ranges[i].p_max);
        mv[i] = mv[i].clamp(ranges[i].v_min, ranges[i].v_max);
    }
    let mut ep = [0.0; 2];
    let mut ev = [0.0; 2];
    let mut u = [0.0; 2];
    // Bound radius per motor: the part that scales with the gains (the state window and the
    // targets' encoding steps) and the part that does not (gain and torque encoding steps).
    let mut r_gain = [0.0; 2];
    let mut r_fixed = [0.0; 2];
    for i in 0..2 {
        let (kp, kd) = gains[i];
        let st = &steps[i];
        ep[i] = mp[i] - seen[i].pos;
        ev[i] = mv[i] - seen[i].vel;
        u[i] = kp * ep[i] + kd * ev[i];
        r_gain[i] = kp * (windows[i].dp + st.p) + kd * (windows[i].dv + st.v);
        r_fixed[i] = st.kp * ep[i].abs() + st.kd * ev[i].abs() + st.t;
    }
    let cols = [tr.joint_torques([1.0, 0.0]), tr.joint_torques([0.0, 1.0])];
    let at_joint = |j: usize, x: [f64; 2]| cols[0][j].abs() * x[0] + cols[1][j].abs() * x[1];
    // s: how far towards the references the targets go; f: what is kept of the gains, below 1
    // only when the gains alone, on the motion the window allows, would exceed a limit.
    let mut s: f64 = 1.0;
    let mut f: f64 = 1.0;
    for j in 0..2 {
        let centre = cols[0][j] * u[0] + cols[1][j] * u[1];
        let lim = limits.joints[j].torque;
        let room = lim - at_joint(j, r_gain) - at_joint(j, r_fixed);
        if !(room > 0.0 && centre.is_finite()) {
            s = 0.0;
        } else if centre.abs() > room {
            s = s.min(room / centre.abs());
        }
        let g = at_joint(j, r_gain);
        let spare = lim - at_joint(j, r_fixed);
        if g > 0.0 && g > spare {
            f = f.min((spare / g).max(0.0) * (1.0 - 1e-9));
        }
    }
    if !f.is_finite() {
        f = 0.0;
    }
    let cmds = [0, 1].map(|i| MotorCommand {
        p_des: seen[i].pos + s * ep[i],
        v_des: seen[i].vel + s * ev[i],
        kp: f * gains[i].0,
        kd: f * gains[i].1,
        t_ff: 0.0,
    });
    let s = s * f;
    let tau = tr.joint_torques([s * u[0], s * u[1]]);
    (cmds, tau, s < 1.0)
}

/// Motor-side damping: `tau = kd (0 - v)` in the motor, no position gain, no torque.
pub fn damping_command(kd: f64, limits: &Limits) -> MotorCommand {
    MotorCommand {
        p_des: 0.0,
        v_des: 0.0,
        kp: 0.0,
        kd: kd.clamp(0.0, limits.max_damping_kd),
        t_ff: 0.0,
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::protocol::{MotorProtocol, mit::MitProtocol};
    use proptest::prelude::*;

    fn setup() -> (Limits, Transmission, MotorRanges) {
        let c = Config::builtin_sim().unwrap();
        let tr = c.file.transmission;
        (
            Limits::new(&c.file.limits, [&c.hip_ranges, &c.knee_ranges], &tr),
            tr,
            c.hip_ranges,
        )
    }

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => -100.0..100.0f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => -1e12..1e12f64,
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20_000))]
        /// Whatever the state and references, the frames sent decode to torques within the
        /// joint and motor limits (to one quantisation step) with zero motor gains.
        #[test]
        fn a_command_outside_limits_is_never_sent(
            q in prop::array::uniform2(any_f64()),
            dq in prop::array::uniform2(any_f64()),
            qd in prop::array::uniform2(any_f64()),
            dqd in prop::array::uniform2(any_f64()),
            kp in 0.0..500.0f64,
            kd in 0.0..10.0f64,
        ) {
            let (limits, tr, ranges) = setup();
            let proto = MitProtocol::new(ranges);
            let qd = clamp_reference(qd, &limits);
            let tau = host_pd(q, dq, qd, dqd, kp, kd);
            let (tj, tm, _) = limit_torques(tau, &limits, &tr);
            let lsb = (ranges.t_max - ranges.t_min) / 4095.0;
            for i in 0..2 {
                prop_assert!(tj[i].abs() <= limits.joints[i].torque + 1e-9);
                prop_assert!(tm[i].abs() <= limits.motor_torque[i] + 1e-9);
                let f = proto.encode_command(1, &torque_command(tm[i]));
                let (_, c) = proto.decode_command(&f).unwrap();
                prop_assert_eq!(c.kp, 0.0);
                prop_assert_eq!(c.kd, 0.0);
                prop_assert!((c.t_ff - tm[i]).abs() <= lsb);
            }
            // The joint torques the motors will produce are within the joint limits.
            let back = tr.joint_torques(tm);
            for i in 0..2 {
                prop_assert!(back[i].abs() <= limits.joints[i].torque + 2.0 * lsb);
            }
        }
    }

    /// A random leg that `leg-driver check` would accept: MIT motor model, transmission,
    /// limits within the model's reach, gains within its encodable range.
    #[derive(Debug, Clone)]
    struct Leg {
        ranges: [MotorRanges; 2],
        tr: Transmission,
        limits: Limits,
        kp: f64,
        kd: f64,
    }

    fn any_leg() -> impl Strategy<Value = Leg> {
        let model = (
            5.0..100.0f64,
            10.0..1000.0f64,
            0.5..10.0f64,
            5.0..20.0f64,
            20.0..100.0f64,
        )
            .prop_map(|(t, kp, kd, p, v)| MotorRanges {
                p_min: -p,
                p_max: p,
                v_min: -v,
                v_max: v,
                t_min: -t,
                t_max: t,
                kp_max: kp,
                kd_max: kd,
                torque_constant: None,
                gear_ratio: None,
            });
        let axis = (
            prop_oneof![Just(1.0), 1.0..10.0f64],
            prop_oneof![Just(1.0), Just(-1.0)],
            -0.5..0.5f64,
        )
            .prop_map(|(gear_ratio, direction, zero_offset)| {
                crate::transmission::MotorAxis {
                    gear_ratio,
                    direction,
                    zero_offset,
                }
            });
        (
            prop_oneof![Just(None), model.prop_map(Some)],
            axis.clone(),
            axis,
            prop_oneof![Just(1.0), Just(0.0), -1.5..1.5f64],
            prop::array::uniform2((0.3..2.5f64, 0.3..2.5f64, 1.0..30.0f64, 0.05..1.0f64)),
            (0.0..1.0f64, 0.0..1.0f64),
        )
            .prop_filter_map(
                "a config check refuses",
                |(m, hip, knee, c, lim, (fkp, fkd))| {
                    let r = m.unwrap_or(crate::protocol::builtin_motor_models()[0].1);
                    let tr = Transmission {
                        hip,
                        knee,
                        knee_coupling: c,
                    };
                    let cols = [tr.joint_torques([1.0, 0.0]), tr.joint_torques([0.0, 1.0])];
                    let peak = [0, 1].map(|i| r.t_max * cols[i][i].abs());
                    let cfg = LimitsConfig {
                        hip: limits_of(lim[0], peak[0]),
                        knee: limits_of(lim[1], peak[1]),
                    };
                    let limits = Limits::new(&cfg, [&r, &r], &tr);
                    // The motors' replies can report every state within the joint limits.
                    for q in [
                        [-lim[0].0, -lim[1].0],
                        [-lim[0].0, lim[1].1],
                        [lim[0].1, -lim[1].0],
                        [lim[0].1, lim[1].1],
                    ] {
                        if tr.motor_angles(q).iter().any(|m| m.abs() > r.p_max) {
                            return None;
                        }
                    }
                    let g2 = tr.hip.gear_ratio.powi(2).min(tr.knee.gear_ratio.powi(2));
                    Some(Leg {
                        ranges: [r, r],
                        tr,
                        limits,
                        kp: fkp * r.kp_max * g2,
                        kd: fkd * r.kd_max * g2,
                    })
                },
            )
    }

    fn limits_of(l: (f64, f64, f64, f64), peak: f64) -> crate::config::JointLimits {
        use crate::units::{NewtonMetres, RadPerSec, Radians};
        crate::config::JointLimits {
            lower: Radians::si(-l.0),
            upper: Radians::si(l.1),
            velocity: RadPerSec::si(l.2),
            torque: NewtonMetres::si((l.3 * peak).max(0.5)),
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4_000))]
        /// Over random valid legs, states and references, in host-side PD, motor-side PD and
        /// damping: the frames that leave the guard, decoded as the motor decodes them, make the
        /// motor law apply joint torques within the limits at every state the motors may see;
        /// and the controller's own commands never need the guard.
        #[test]
        fn no_frame_makes_the_motors_exceed_a_joint_torque_limit(
            leg in any_leg(),
            u in prop::array::uniform4(-1.2..1.2f64),
            refs in prop::array::uniform4(-1.0..1.0f64),
            corner in prop::array::uniform2(-1.0..1.0f64),
        ) {
            use crate::safety::{GuardContext, Seen, Steps, Window, guard_commands};
            let Leg { ranges, tr, limits, kp, kd } = leg;
            let proto = [MitProtocol::new(ranges[0]), MitProtocol::new(ranges[1])];
            let j = &limits.joints;
            let lerp = |b: &JointBounds, x: f64| 0.5 * (b.lower + b.upper) + x * 0.5 * (b.upper - b.lower);
            // The true joint state (up to 20 % past the limits), the motors' view of it through
            // their replies, and references inside the limits.
            let q = [lerp(&j[0], u[0]), lerp(&j[1], u[1])];
            let dq = [u[2] * j[0].velocity * 1.5, u[3] * j[1].velocity * 1.5];
            let (mp, mv) = (tr.motor_angles(q), tr.motor_rates(dq));
            let seen = [0, 1].map(|i| {
                let f = proto[i].encode_reply(&crate::protocol::MotorReply {
                    motor_id: 1, position: mp[i], velocity: mv[i], torque: 0.0, temperature: f64::NAN, fault: 0,
                });
                let r = proto[i].decode_reply(&f).unwrap();
                Seen { pos: r.position, vel: r.velocity }
            });
            let steps = [Steps::of(&ranges[0]), Steps::of(&ranges[1])];
            let windows = [0, 1].map(|i| Window::around(&seen[i], &steps[i], 0.001));
            let qs = tr.joint_angles([seen[0].pos, seen[1].pos]);
            let dqs = tr.joint_rates([seen[0].vel, seen[1].vel]);
            let q_d = clamp_reference([lerp(&j[0], refs[0]), lerp(&j[1], refs[1])], &limits);
            let dq_d = [refs[2] * j[0].velocity, refs[3] * j[1].velocity];
            let host = {
                let (_, tm, _) = limit_torques(host_pd(qs, dqs, q_d, dq_d, kp, kd), &limits, &tr);
                [torque_command(tm[0]), torque_command(tm[1])]
            };
            let gains = motor_gains(kp, kd, &tr);
            let (motor, _, _) = motor_pd_commands(seen, q_d, dq_d, gains, windows, [&ranges[0], &ranges[1]], &limits, &tr);
            let damp = damping_command(1.0, &limits);
            let ctx = GuardContext {
                transmission: &tr,
                limit: [j[0].torque, j[1].torque],
                seen,
                windows,
            };
            for (name, cmds, upstream) in [("host_pd", host, true), ("motor_pd", motor, true), ("damping", [damp, damp], false)] {
                let mut frames = [proto[0].encode_command(1, &cmds[0]), proto[1].encode_command(2, &cmds[1])];
                let v = guard_commands([&proto[0], &proto[1]], [1, 2], &mut frames, &ctx);
                if upstream {
                    prop_assert!(!v.acted(), "{name}: the guard had to act: {v:?}");
                }
                // The motor law, written out, at a state inside the window and at its corners.
                for (sp, sv) in [(corner[0], corner[1]), (-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                    let mut tm = [0.0; 2];
                    for i in 0..2 {
                        if let Some((_, c)) = proto[i].decode_command(&frames[i]) {
                            let p = seen[i].pos + sp * windows[i].dp;
                            let v = seen[i].vel + sv * windows[i].dv;
                            tm[i] = c.kp * (c.p_des - p) + c.kd * (c.v_des - v) + c.t_ff;
                        } else {
                            prop_assert!(proto[i].decode_special(&frames[i]).is_some());
                        }
                    }
                    let tj = tr.joint_torques(tm);
                    for k in 0..2 {
                        prop_assert!(
                            tj[k].abs() <= j[k].torque * (1.0 + 1e-9) + 1e-12,
                            "{name}: joint {k} torque {} over the limit {}", tj[k], j[k].torque
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn damping_gain_is_capped_and_state_checks_flag_faults() {
        let (limits, _, _) = setup();
        let d = damping_command(100.0, &limits);
        assert!(d.kd <= limits.max_damping_kd && d.kp == 0.0 && d.t_ff == 0.0);
        assert_eq!(check_state([0.0, 0.0], [0.0, 0.0], &limits), 0);
        assert_eq!(
            check_state([f64::NAN, 0.0], [0.0, 0.0], &limits),
            fault::NAN_INPUT
        );
        assert_eq!(
            check_state([10.0, 0.0], [0.0, 0.0], &limits),
            fault::POSITION_LIMIT
        );
        assert_eq!(
            check_state([0.0, 0.0], [0.0, 99.0], &limits),
            fault::VELOCITY_LIMIT
        );
    }

    /// Limits written out: hip [-1, 2] rad, knee [-2.5, -0.5] rad, 10 / 8 rad/s, 13 / 9 N m,
    /// motors 5 N m, torque steps 0.1 / 0.2 N m.
    fn plain_limits() -> Limits {
        Limits {
            joints: [
                JointBounds {
                    lower: -1.0,
                    upper: 2.0,
                    velocity: 10.0,
                    torque: 13.0,
                },
                JointBounds {
                    lower: -2.5,
                    upper: -0.5,
                    velocity: 8.0,
                    torque: 9.0,
                },
            ],
            motor_torque: [5.0, 5.0],
            max_damping_kd: 0.3,
            torque_step: [0.1, 0.2],
        }
    }

    #[test]
    fn host_pd_and_the_commands_it_sends() {
        // hip 10 (0.3 - 0.1) + 2 (0.5 - 1) = 1; knee 10 (0.1 + 0.2) + 2 (0.5 + 1) = 6.
        let tau = host_pd([0.1, -0.2], [1.0, -1.0], [0.3, 0.1], [0.5, 0.5], 10.0, 2.0);
        assert!(
            (tau[0] - 1.0).abs() < 1e-12 && (tau[1] - 6.0).abs() < 1e-12,
            "{tau:?}"
        );
        let c = torque_command(-2.5);
        assert_eq!(
            c,
            MotorCommand {
                p_des: 0.0,
                v_des: 0.0,
                kp: 0.0,
                kd: 0.0,
                t_ff: -2.5,
            }
        );
        let l = plain_limits();
        assert_eq!(damping_command(0.1, &l).kd, 0.1);
        assert_eq!(damping_command(1.0, &l).kd, 0.3);
        assert_eq!(damping_command(-1.0, &l).kd, 0.0);
        let d = damping_command(0.1, &l);
        assert_eq!((d.p_des, d.v_des, d.kp, d.t_ff), (0.0, 0.0, 0.0, 0.0));
        let tr = Transmission {
            hip: crate::transmission::MotorAxis {
                gear_ratio: 2.0,
                ..Default::default()
            },
            knee: crate::transmission::MotorAxis {
                gear_ratio: 3.0,
                ..Default::default()
            },
            knee_coupling: 1.0,
        };
        assert_eq!(motor_gains(36.0, 18.0, &tr), [(9.0, 4.5), (4.0, 2.0)]);
    }

    #[test]
    fn references_clamp_into_the_limits_and_nan_goes_to_the_middle() {
        let l = plain_limits();
        assert_eq!(clamp_reference([5.0, -3.0], &l), [2.0, -2.5]);
        assert_eq!(clamp_reference([-5.0, 0.0], &l), [-1.0, -0.5]);
        assert_eq!(clamp_reference([0.25, -1.0], &l), [0.25, -1.0]);
        assert_eq!(clamp_reference([f64::NAN, f64::NAN], &l), [0.5, -1.5]);
    }

    #[test]
    fn state_checks_at_their_boundaries() {
        use fault::{NAN_INPUT, POSITION_LIMIT, VELOCITY_LIMIT};
        let l = plain_limits();
        // On a limit is within it; past it is a fault, on either joint, either side.
        assert_eq!(check_state([-1.0, -0.5], [10.0, -8.0], &l), 0);
        assert_eq!(check_state([2.0, -2.5], [-10.0, 8.0], &l), 0);
        assert_eq!(check_state([2.01, -1.0], [0.0, 0.0], &l), POSITION_LIMIT);
        assert_eq!(check_state([-1.01, -1.0], [0.0, 0.0], &l), POSITION_LIMIT);
        assert_eq!(check_state([0.0, -0.49], [0.0, 0.0], &l), POSITION_LIMIT);
        assert_eq!(check_state([0.0, -2.51], [0.0, 0.0], &l), POSITION_LIMIT);
        assert_eq!(check_state([0.0, -1.0], [-10.1, 0.0], &l), VELOCITY_LIMIT);
        assert_eq!(check_state([0.0, -1.0], [0.0, 8.1], &l), VELOCITY_LIMIT);
        assert_eq!(
            check_state([3.0, -1.0], [0.0, -9.0], &l),
            POSITION_LIMIT | VELOCITY_LIMIT
        );
        // A joint with a NaN reading is only NaN; the other joint is still checked.
        assert_eq!(check_state([5.0, -1.0], [f64::NAN, 0.0], &l), NAN_INPUT);
        assert_eq!(
            check_state([f64::INFINITY, 0.0], [0.0, 0.0], &l),
            NAN_INPUT | POSITION_LIMIT
        );
        assert_eq!(
            check_state([0.0, -1.0], [20.0, f64::NAN], &l),
            NAN_INPUT | VELOCITY_LIMIT
        );
    }

    #[test]
    fn torques_are_clipped_per_joint_then_scaled_together_for_the_motors() {
        let l = plain_limits();
        let tr = Transmission::default();
        // Within every limit: unchanged (motor hip = tau1 - tau2).
        let (t, m, clipped) = limit_torques([2.0, 1.0], &l, &tr);
        assert_eq!((t, m, clipped), ([2.0, 1.0], [1.0, 1.0], false));
        // The joint limit less one torque step, each joint on its own.
        let (t, _, clipped) = limit_torques(
            [2.0, -50.0],
            &Limits {
                motor_torque: [100.0; 2],
                ..l
            },
            &tr,
        );
        assert!(clipped);
        assert!(
            (t[0] - 2.0).abs() < 1e-12 && (t[1] + 8.8).abs() < 1e-12,
            "{t:?}"
        );
        let (t, _, clipped) = limit_torques(
            [20.0, 0.0],
            &Limits {
                motor_torque: [100.0; 2],
                ..l
            },
            &tr,
        );
        assert!(clipped && (t[0] - 12.9).abs() < 1e-12, "{t:?}");
        // Motor hip 8 - (-4) = 12 N m against 5: both joint torques scaled by 5/12.
        let (t, m, clipped) = limit_torques([8.0, -4.0], &l, &tr);
        assert!(clipped);
        let s = 5.0 / 12.0;
        assert!(
            (t[0] - 8.0 * s).abs() < 1e-12 && (t[1] + 4.0 * s).abs() < 1e-12,
            "{t:?}"
        );
        assert!(
            (m[0] - 5.0).abs() < 1e-12 && (m[1] + 4.0 * s).abs() < 1e-12,
            "{m:?}"
        );
        // Exactly at the motor limit is within it.
        let (t, m, clipped) = limit_torques([5.0, 0.0], &l, &tr);
        assert_eq!((t, m, clipped), ([5.0, 0.0], [5.0, 0.0], false));
        // NaN: zero torque, clipped; infinite: clipped to the limit.
        let (t, m, clipped) = limit_torques([f64::NAN, 1.0], &l, &tr);
        assert!(
            clipped && t == [0.0, 1.0] && m == [-1.0, 1.0],
            "{t:?} {m:?}"
        );
        let (t, _, clipped) = limit_torques([f64::INFINITY, 0.0], &l, &tr);
        assert!(clipped && (t[0] - 5.0).abs() < 1e-12, "{t:?}");
        // A motor limit of zero leaves no torque at all.
        let (t, m, clipped) = limit_torques(
            [1.0, 1.0],
            &Limits {
                motor_torque: [0.0; 2],
                ..l
            },
            &tr,
        );
        assert!(clipped && t == [0.0, 0.0] && m == [0.0, 0.0], "{t:?} {m:?}");
    }

    #[test]
    fn limits_from_the_config_and_the_motor_models() {
        use crate::units::{NewtonMetres, RadPerSec, Radians};
        let j = |lo: f64, hi: f64, v: f64, t: f64| crate::config::JointLimits {
            lower: Radians::si(lo),
            upper: Radians::si(hi),
            velocity: RadPerSec::si(v),
            torque: NewtonMetres::si(t),
        };
        let cfg = LimitsConfig {
            hip: j(-1.0, 2.0, 10.0, 13.0),
            knee: j(-2.5, -0.5, 8.0, 9.0),
        };
        let r = MotorRanges {
            t_min: -20.0,
            t_max: 18.0,
            ..crate::protocol::builtin_motor_models()[1].1
        };
        let r2 = MotorRanges {
            t_min: -4.0,
            t_max: 30.0,
            ..r
        };
        let tr = Transmission::default();
        let l = Limits::new(&cfg, [&r, &r2], &tr);
        assert_eq!(l.joints, plain_limits().joints);
        assert_eq!(l.motor_torque, [18.0, 4.0]);
        // Fastest motor: the knee motor turns at q1' + q2' = 18 rad/s; the smallest torque
        // limit is the knee motor's 4 N m: 0.5 4 / 18.
        assert!((l.max_damping_kd - 0.5 * 4.0 / 18.0).abs() < 1e-15);
        // One torque step of each motor: hip joint = t_hip + t_knee, knee joint = t_knee.
        let (s1, s2) = (38.0 / 4095.0, 34.0 / 4095.0);
        assert!((l.torque_step[0] - (s1 + s2)).abs() < 1e-15);
        assert!((l.torque_step[1] - s2).abs() < 1e-15);
    }

    /// The leg the motor-PD tests command: the default transmission, the encoding steps of
    /// motor model `r`, a reported state per motor and the window one 1 ms period allows.
    fn motor_pd_leg(r: &MotorRanges) -> (Transmission, Steps, [Seen; 2], [Window; 2]) {
        let st = Steps::of(r);
        let seen = [
            Seen { pos: 0.2, vel: 0.5 },
            Seen {
                pos: -0.9,
                vel: 0.0,
            },
        ];
        let windows = seen.map(|s| Window::around(&s, &st, 0.001));
        (Transmission::default(), st, seen, windows)
    }

    #[test]
    fn motor_pd_with_no_room_at_all_sends_no_torque() {
        // A limit below one torque step of the motors: gains and targets all give way, and
        // the torques reported are zero (not undefined).
        let r = crate::protocol::builtin_motor_models()[0].1;
        let mut l = plain_limits();
        l.joints[0].torque = 0.01;
        l.joints[1].torque = 0.01;
        let (tr, _, seen, windows) = motor_pd_leg(&r);
        let (cmds, tau, pulled) = motor_pd_commands(
            seen,
            [0.3, -1.0],
            [0.0; 2],
            [(20.0, 0.5); 2],
            windows,
            [&r, &r],
            &l,
            &tr,
        );
        assert!(pulled);
        assert_eq!(tau, [0.0, 0.0]);
        assert!(cmds.iter().all(|c| c.kp == 0.0 && c.kd == 0.0), "{cmds:?}");
    }

    #[test]
    fn motor_pd_tracks_a_near_reference_and_pulls_a_far_one_in_to_the_limit() {
        let r = crate::protocol::builtin_motor_models()[0].1;
        let l = Limits {
            torque_step: [0.0; 2],
            ..plain_limits()
        };
        let (tr, _, seen, windows) = motor_pd_leg(&r);
        let gains = [(20.0, 0.5), (10.0, 0.2)];
        // Joint references whose motor targets are a small step from the reported state.
        let q_d = [0.25, -1.1];
        let (mp, mv) = (tr.motor_angles(q_d), tr.motor_rates([0.0, 0.0]));
        let (cmds, tau, pulled) =
            motor_pd_commands(seen, q_d, [0.0; 2], gains, windows, [&r, &r], &l, &tr);
        assert!(!pulled);
        let mut u = [0.0; 2];
        for i in 0..2 {
            assert!((cmds[i].p_des - mp[i]).abs() < 1e-12 && (cmds[i].v_des - mv[i]).abs() < 1e-12);
            assert_eq!(
                (cmds[i].kp, cmds[i].kd, cmds[i].t_ff),
                (gains[i].0, gains[i].1, 0.0)
            );
            u[i] = gains[i].0 * (mp[i] - seen[i].pos) + gains[i].1 * (mv[i] - seen[i].vel);
        }
        let expect = tr.joint_torques(u);
        assert!((tau[0] - expect[0]).abs() < 1e-12 && (tau[1] - expect[1]).abs() < 1e-12);
        // A far reference: the targets move in by a common factor until the motor law, at the
        // worst state of the window, reaches a joint's limit less the encoding steps.
        let q_d = [1.9, -2.4];
        let (cmds, tau, pulled) =
            motor_pd_commands(seen, q_d, [0.0; 2], gains, windows, [&r, &r], &l, &tr);
        assert!(pulled);
        let mp = tr.motor_angles(q_d);
        let frac = [0, 1].map(|i| (cmds[i].p_des - seen[i].pos) / (mp[i] - seen[i].pos));
        assert!(
            frac[0] > 0.0 && frac[0] < 1.0 && (frac[0] - frac[1]).abs() < 1e-9,
            "{frac:?}"
        );
        let mut worst = [0.0f64; 2];
        for corner in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
            let tm = [0, 1].map(|i| {
                let p = seen[i].pos + corner.0 * windows[i].dp;
                let v = seen[i].vel + corner.1 * windows[i].dv;
                cmds[i].kp * (cmds[i].p_des - p) + cmds[i].kd * (cmds[i].v_des - v)
            });
            let tj = tr.joint_torques(tm);
            for k in 0..2 {
                worst[k] = worst[k].max(tj[k].abs());
            }
        }
        let ratio = (worst[0] / 13.0).max(worst[1] / 9.0);
        assert!(ratio <= 1.0 && ratio > 0.95, "{worst:?}");
        assert!(
            tau[0].abs() <= 13.0 && tau[1].abs() <= 9.0 && tau[0].abs() > 5.0,
            "{tau:?}"
        );
        // Gains too stiff for the window: scaled down, and the torques returned are still the
        // law of the commands sent, at the reported state.
        let stiff = [(5000.0, 50.0), (4000.0, 40.0)];
        let (cmds, tau, pulled) =
            motor_pd_commands(seen, q_d, [0.0; 2], stiff, windows, [&r, &r], &l, &tr);
        assert!(pulled && cmds[0].kp < 5000.0, "{cmds:?}");
        let law = [0, 1].map(|i| {
            cmds[i].kp * (cmds[i].p_des - seen[i].pos) + cmds[i].kd * (cmds[i].v_des - seen[i].vel)
        });
        let expect = tr.joint_torques(law);
        assert!(
            (tau[0] - expect[0]).abs() < 1e-9 && (tau[1] - expect[1]).abs() < 1e-9,
            "{tau:?} {expect:?}"
        );
    }

    #[test]
    fn motor_pd_scales_stiff_gains_to_just_under_the_limit() {
        // Gains the window cannot take: the scaled gains alone, at the window's worst state,
        // reach the binding joint's limit less the fixed encoding steps, and never pass it
        // (the scale keeps a margin of 1e-9 of it below, not above).
        let r = crate::protocol::builtin_motor_models()[0].1;
        let l = plain_limits();
        let (tr, st, seen, windows) = motor_pd_leg(&r);
        let stiff = [(5000.0, 50.0), (4000.0, 40.0)];
        let q_d = [0.25, -1.1];
        let (cmds, _, pulled) =
            motor_pd_commands(seen, q_d, [0.0; 2], stiff, windows, [&r, &r], &l, &tr);
        assert!(pulled);
        let f = cmds[0].kp / stiff[0].0;
        assert!(f > 0.0 && f < 1.0, "{cmds:?}");
        for i in 0..2 {
            assert!((cmds[i].kp - f * stiff[i].0).abs() <= 1e-12 * stiff[i].0);
            assert!((cmds[i].kd - f * stiff[i].1).abs() <= 1e-12 * stiff[i].1);
        }
        let (mp, mv) = (tr.motor_angles(q_d), tr.motor_rates([0.0; 2]));
        let cols = [tr.joint_torques([1.0, 0.0]), tr.joint_torques([0.0, 1.0])];
        let at_joint = |j: usize, x: [f64; 2]| cols[0][j].abs() * x[0] + cols[1][j].abs() * x[1];
        let r_gain = [0, 1]
            .map(|i| cmds[i].kp * (windows[i].dp + st.p) + cmds[i].kd * (windows[i].dv + st.v));
        let r_fixed = [0, 1].map(|i| {
            st.kp * (mp[i] - seen[i].pos).abs() + st.kd * (mv[i] - seen[i].vel).abs() + st.t
        });
        let fill =
            [0, 1].map(|j| at_joint(j, r_gain) / (l.joints[j].torque - at_joint(j, r_fixed)));
        let binding = fill[0].max(fill[1]);
        assert!(fill.iter().all(|&x| x < 1.0), "{fill:?}");
        assert!(binding > 1.0 - 2e-9, "{fill:?}");
    }
}
