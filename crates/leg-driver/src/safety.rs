//! The output guard: the last stage between the controller and the bus.
//!
//! Every command frame is decoded exactly as the motor will decode it, and the torque the motor
//! will apply is computed from what it decodes: the feed-forward plus its own gains on the
//! state it sees, `tau_m = kp (p_des - p) + kd (v_des - v) + t_ff` (motor side, N m), mapped to
//! joint torques through the transmission. The host does not know the state the motor will
//! see, only the one it last reported, so the guard bounds the law over a [`Window`] around the
//! reported state: the reply's resolution in position and velocity, plus the motion at the
//! reported speed over [`HORIZON_PERIODS`] control periods (a reply is up to a period old, and
//! the command acts for a period). The firmware's saturation at its torque range is not relied
//! on (the bound is of the law before it).
//!
//! [`guard_commands`] refuses to let a frame through whose joint torque bound exceeds a joint's
//! torque limit: it sends the command scaled down until it fits (gains on an unknown state
//! zeroed), or, when no scaled command fits (a motor model whose encoding step is coarser than
//! the limit), a Disable frame to both motors. The caller raises a latched fault whenever the
//! guard had to act: the controller upstream bounds its commands so that the guard never acts
//! in a correct run.

use crate::can::CanFrame;
use crate::protocol::{MotorCommand, MotorProtocol, MotorRanges, Special};
use crate::transmission::Transmission;

/// Control periods over which the motor's position may move away from its last report.
pub const HORIZON_PERIODS: f64 = 2.0;

/// Relative slack on the torque limit for floating-point rounding (not for quantisation).
const SLACK: f64 = 1e-9;

/// What the host knows of one motor when it commands it: its last reported state (motor side).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Seen {
    /// Reported position, rad (NaN when unknown).
    pub pos: f64,
    /// Reported velocity, rad/s (NaN when unknown).
    pub vel: f64,
}

/// Encoding steps of a motor model's fields (MIT widths: 16-bit position, 12-bit velocity,
/// gains and torque), motor side, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Steps {
    /// Position step, rad.
    pub p: f64,
    /// Velocity step, rad/s.
    pub v: f64,
    /// Position-gain step, N m/rad.
    pub kp: f64,
    /// Velocity-gain step, N m s/rad.
    pub kd: f64,
    /// Torque step, N m.
    pub t: f64,
}

impl Steps {
    /// The steps of `r`'s ranges.
    pub fn of(r: &MotorRanges) -> Self {
        Self {
            p: (r.p_max - r.p_min) / 65535.0,
            v: (r.v_max - r.v_min) / 4095.0,
            kp: r.kp_max / 4095.0,
            kd: r.kd_max / 4095.0,
            t: (r.t_max - r.t_min) / 4095.0,
        }
    }
}

/// The states the motor may see while a command acts, around its last report: position within
/// `dp`, velocity within `dv` (motor side).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Half-width in position, rad.
    pub dp: f64,
    /// Half-width in velocity, rad/s.
    pub dv: f64,
}

impl Window {
    /// The window around `seen` for a motor with encoding `steps` at control period `period` s.
    pub fn around(seen: &Seen, steps: &Steps, period: f64) -> Self {
        Self {
            dp: steps.p + (seen.vel.abs() + steps.v) * HORIZON_PERIODS * period,
            dv: steps.v,
        }
    }
}

/// Bounds `(lo, hi)` of the torque (motor side, N m) the motor law gives for `c` at every state
/// in the window around `seen`; infinite when a gain acts on an unknown state.
pub fn motor_torque_bounds(c: &MotorCommand, seen: &Seen, w: &Window) -> (f64, f64) {
    let mut mid = c.t_ff;
    let mut radius = 0.0;
    for (gain, target, state, half) in [
        (c.kp, c.p_des, seen.pos, w.dp),
        (c.kd, c.v_des, seen.vel, w.dv),
    ] {
        if gain == 0.0 {
            continue;
        }
        if !(state.is_finite() && half.is_finite()) {
            return (f64::NEG_INFINITY, f64::INFINITY);
        }
        mid += gain * (target - state);
        radius += gain.abs() * half;
    }
    if !mid.is_finite() {
        return (f64::NEG_INFINITY, f64::INFINITY);
    }
    (mid - radius, mid + radius)
}

/// Bounds of the joint torques (N m) produced by motor torques within `motor` bounds, through
/// the transmission (interval arithmetic on its linear map).
pub fn joint_torque_bounds(motor: [(f64, f64); 2], tr: &Transmission) -> [(f64, f64); 2] {
    let cols = [tr.joint_torques([1.0, 0.0]), tr.joint_torques([0.0, 1.0])];
    let mut out = [(0.0, 0.0); 2];
    for (j, o) in out.iter_mut().enumerate() {
        for (i, &(lo, hi)) in motor.iter().enumerate() {
            let a = cols[i][j];
            if a == 0.0 {
                continue;
            }
            let (x, y) = (a * lo, a * hi);
            o.0 += x.min(y);
            o.1 += x.max(y);
        }
        if o.0.is_nan() || o.1.is_nan() {
            *o = (f64::NEG_INFINITY, f64::INFINITY);
        }
    }
    out
}

/// What the guard did to a pair of frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Both frames were within the limits and went out unchanged.
    Within,
    /// A frame exceeded a limit; scaled-down commands (factor given) were sent instead.
    Limited(f64),
    /// No scaled command fitted; both motors were sent Disable.
    Disabled,
}

impl Verdict {
    /// True when the guard had to act (a fault).
    pub fn acted(self) -> bool {
        !matches!(self, Verdict::Within)
    }
}

/// The decoded command of a frame as the motor will take it; `None` when it is not one.
fn decoded(p: &dyn MotorProtocol, f: &CanFrame) -> Option<MotorCommand> {
    p.decode_command(f).map(|(_, c)| c)
}

/// Largest joint torque bound relative to its limit (`<= 1` fits), from the decoded commands.
#[allow(clippy::needless_range_loop)] // hip/knee arrays indexed in parallel
fn worst_ratio(cmds: &[MotorCommand; 2], ctx: &GuardContext) -> f64 {
    let m = [0, 1].map(|i| motor_torque_bounds(&cmds[i], &ctx.seen[i], &ctx.windows[i]));
    let j = joint_torque_bounds(m, ctx.transmission);
    let mut worst: f64 = 0.0;
    for i in 0..2 {
        let peak = j[i].0.abs().max(j[i].1.abs());
        let r = peak / ctx.limit[i];
        worst = if r.is_nan() {
            f64::INFINITY
        } else {
            worst.max(r)
        };
    }
    worst
}

/// Everything the guard checks a pair of frames against.
#[derive(Debug, Clone, Copy)]
pub struct GuardContext<'a> {
    /// The leg's transmission.
    pub transmission: &'a Transmission,
    /// Joint torque limits, N m (hip, knee).
    pub limit: [f64; 2],
    /// The motors' last reported states (motor side).
    pub seen: [Seen; 2],
    /// The state windows (see [`Window::around`]).
    pub windows: [Window; 2],
}

/// Decode the two command frames (hip, knee) as the motors will, and replace them by limited
/// commands when the torque they make the motors apply can exceed a joint's torque limit.
/// `frames` must hold command frames encoded by `protocols` for motors `ids`; a frame that is
/// not a command counts as unbounded. Does not allocate.
#[allow(clippy::needless_range_loop)] // hip/knee arrays indexed in parallel
pub fn guard_commands(
    protocols: [&dyn MotorProtocol; 2],
    ids: [u8; 2],
    frames: &mut [CanFrame; 2],
    ctx: &GuardContext,
) -> Verdict {
    let (Some(a), Some(b)) = (
        decoded(protocols[0], &frames[0]),
        decoded(protocols[1], &frames[1]),
    ) else {
        disable(protocols, ids, frames);
        return Verdict::Disabled;
    };
    let mut cmds = [a, b];
    if worst_ratio(&cmds, ctx) <= 1.0 + SLACK {
        return Verdict::Within;
    }
    // Gains acting on an unknown state cannot be bounded: drop them, keep the feed-forward.
    for i in 0..2 {
        let m = motor_torque_bounds(&cmds[i], &ctx.seen[i], &ctx.windows[i]);
        if !(m.0.is_finite() && m.1.is_finite()) {
            cmds[i].kp = 0.0;
            cmds[i].kd = 0.0;
            if !cmds[i].t_ff.is_finite() {
                cmds[i].t_ff = 0.0;
            }
        }
    }
    // The law is linear in (kp, kd, t_ff) together: scale them, re-encode, check what decodes.
    let mut scale = 1.0;
    for _ in 0..12 {
        let r = worst_ratio(&cmds, ctx);
        if !r.is_finite() {
            break;
        }
        let s = if r > 0.0 { (1.0 / r).min(1.0) } else { 1.0 } * 0.995;
        scale *= s;
        let mut fits = true;
        for i in 0..2 {
            let c = MotorCommand {
                kp: cmds[i].kp * s,
                kd: cmds[i].kd * s,
                t_ff: cmds[i].t_ff * s,
                ..cmds[i]
            };
            let f = protocols[i].encode_command(ids[i], &c);
            match decoded(protocols[i], &f) {
                Some(back) => {
                    frames[i] = f;
                    cmds[i] = back;
                }
                None => fits = false,
            }
        }
        if fits && worst_ratio(&cmds, ctx) <= 1.0 + SLACK {
            return Verdict::Limited(scale);
        }
    }
    disable(protocols, ids, frames);
    Verdict::Disabled
}

fn disable(protocols: [&dyn MotorProtocol; 2], ids: [u8; 2], frames: &mut [CanFrame; 2]) {
    for i in 0..2 {
        frames[i] = protocols[i].encode_special(ids[i], Special::Disable);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::builtin_motor_models;
    use crate::protocol::mit::MitProtocol;
    use crate::transmission::MotorAxis;

    fn ctx<'a>(tr: &'a Transmission, seen: [Seen; 2], r: &MotorRanges) -> GuardContext<'a> {
        let st = Steps::of(r);
        GuardContext {
            transmission: tr,
            limit: [13.0, 13.0],
            seen,
            windows: seen.map(|s| Window::around(&s, &st, 0.001)),
        }
    }

    #[test]
    fn a_far_target_with_motor_gains_is_limited_and_a_coarse_model_is_disabled() {
        let r = builtin_motor_models()[0].1;
        let p = MitProtocol::new(r);
        let tr = Transmission::default();
        let seen = [Seen { pos: 0.0, vel: 0.0 }; 2];
        let c = ctx(&tr, seen, &r);
        let cmd = MotorCommand {
            p_des: 1.0,
            v_des: 0.0,
            kp: 100.0,
            kd: 1.0,
            t_ff: 0.0,
        };
        let mut frames = [p.encode_command(1, &cmd), p.encode_command(2, &cmd)];
        let v = guard_commands([&p, &p], [1, 2], &mut frames, &c);
        assert!(matches!(v, Verdict::Limited(s) if s < 0.2), "{v:?}");
        let d = [0, 1].map(|i| p.decode_command(&frames[i]).unwrap().1);
        assert!(worst_ratio(&d, &c) <= 1.0 + SLACK);
        // kp, kd and the feed-forward scale together (to the encoding's steps, once a round).
        let Verdict::Limited(s) = v else { panic!() };
        let st = Steps::of(&r);
        for k in d {
            assert!((k.kp - 100.0 * s).abs() <= 12.0 * st.kp, "{k:?} {s}");
            assert!((k.kd - s).abs() <= 12.0 * st.kd, "{k:?} {s}");
            assert_eq!(k.p_des, d[0].p_des);
        }
        // A small command passes untouched.
        let small = MotorCommand {
            t_ff: 1.0,
            ..Default::default()
        };
        let mut frames = [p.encode_command(1, &small), p.encode_command(2, &small)];
        let before = frames;
        assert_eq!(
            guard_commands([&p, &p], [1, 2], &mut frames, &c),
            Verdict::Within
        );
        assert_eq!(frames, before);
        // Torque range in mN m: one step is 22 N m, the zero command decodes to -11 N m on both
        // motors, -22 N m at the hip through the coupling: nothing fits, both are disabled.
        let coarse = MotorRanges {
            t_min: -45000.0,
            t_max: 45000.0,
            ..r
        };
        let pc = MitProtocol::new(coarse);
        let mut frames = [pc.encode_command(1, &small), pc.encode_command(2, &small)];
        let v = guard_commands([&pc, &pc], [1, 2], &mut frames, &ctx(&tr, seen, &coarse));
        assert_eq!(v, Verdict::Disabled);
        assert_eq!(pc.decode_special(&frames[0]), Some((1, Special::Disable)));
        assert_eq!(pc.decode_special(&frames[1]), Some((2, Special::Disable)));
    }

    #[test]
    fn gains_on_an_unknown_state_are_dropped() {
        let r = builtin_motor_models()[0].1;
        let p = MitProtocol::new(r);
        let tr = Transmission::default();
        let seen = [
            Seen {
                pos: f64::NAN,
                vel: 0.0,
            },
            Seen { pos: 0.0, vel: 0.0 },
        ];
        let c = ctx(&tr, seen, &r);
        let cmd = MotorCommand {
            p_des: 0.1,
            kp: 10.0,
            t_ff: 0.5,
            ..Default::default()
        };
        let mut frames = [p.encode_command(1, &cmd), p.encode_command(2, &cmd)];
        assert!(guard_commands([&p, &p], [1, 2], &mut frames, &c).acted());
        let hip = p.decode_command(&frames[0]).unwrap().1;
        assert_eq!((hip.kp, hip.kd), (0.0, 0.0));
        // The feed-forward stays (scaled at most), the gains on a known state too.
        assert!(
            hip.t_ff > 0.4 && hip.t_ff <= 0.5 + Steps::of(&r).t,
            "{}",
            hip.t_ff
        );
        let knee = p.decode_command(&frames[1]).unwrap().1;
        assert!(knee.kp > 9.0, "{knee:?}");
    }

    #[test]
    fn joint_bounds_follow_the_coupling_and_directions() {
        let tr = Transmission {
            hip: MotorAxis {
                gear_ratio: 2.0,
                direction: -1.0,
                zero_offset: 0.3,
            },
            knee: MotorAxis::default(),
            knee_coupling: 1.0,
        };
        // hip joint = -2 t_hip + t_knee, knee joint = t_knee.
        let b = joint_torque_bounds([(1.0, 2.0), (-1.0, 0.5)], &tr);
        assert_eq!(b[0], (-5.0, -1.5));
        assert_eq!(b[1], (-1.0, 0.5));
    }

    #[test]
    fn steps_and_windows_of_an_asymmetric_model() {
        let r = MotorRanges {
            p_min: -2.0,
            p_max: 10.0,
            v_min: -5.0,
            v_max: 20.0,
            t_min: -3.0,
            t_max: 9.0,
            kp_max: 100.0,
            kd_max: 4.0,
            torque_constant: None,
            gear_ratio: None,
        };
        let st = Steps::of(&r);
        assert_eq!(
            st,
            Steps {
                p: 12.0 / 65535.0,
                v: 25.0 / 4095.0,
                kp: 100.0 / 4095.0,
                kd: 4.0 / 4095.0,
                t: 12.0 / 4095.0,
            }
        );
        // dp: one position step plus the reported speed and one velocity step over two
        // periods; dv: one velocity step.
        let st = Steps {
            p: 0.01,
            v: 0.2,
            ..st
        };
        let w = Window::around(
            &Seen {
                pos: 1.0,
                vel: -3.0,
            },
            &st,
            0.002,
        );
        assert!((w.dp - (0.01 + 3.2 * 2.0 * 0.002)).abs() < 1e-15, "{w:?}");
        assert_eq!(w.dv, 0.2);
    }

    #[test]
    fn motor_torque_bounds_of_the_law_over_the_window() {
        let c = MotorCommand {
            p_des: 0.5,
            v_des: -1.0,
            kp: 10.0,
            kd: 2.0,
            t_ff: 2.0,
        };
        let seen = Seen { pos: 0.2, vel: 1.0 };
        let w = Window { dp: 0.01, dv: 0.1 };
        // mid 2 + 10 (0.3) + 2 (-2) = 1; radius 10 (0.01) + 2 (0.1) = 0.3.
        let (lo, hi) = motor_torque_bounds(&c, &seen, &w);
        assert!(
            (lo - 0.7).abs() < 1e-12 && (hi - 1.3).abs() < 1e-12,
            "{lo} {hi}"
        );
        // A gain of zero ignores its state, even an unknown one.
        let no_kp = MotorCommand { kp: 0.0, ..c };
        let unknown_pos = Seen {
            pos: f64::NAN,
            ..seen
        };
        let (lo, hi) = motor_torque_bounds(&no_kp, &unknown_pos, &w);
        assert!(
            (lo - (-2.2)).abs() < 1e-12 && (hi - (-1.8)).abs() < 1e-12,
            "{lo} {hi}"
        );
        // A gain on an unknown state, an unbounded window or a non-finite torque: unbounded.
        let unbounded = (f64::NEG_INFINITY, f64::INFINITY);
        assert_eq!(motor_torque_bounds(&c, &unknown_pos, &w), unbounded);
        let wide = Window {
            dp: f64::INFINITY,
            ..w
        };
        assert_eq!(motor_torque_bounds(&c, &seen, &wide), unbounded);
        let undefined = Window { dp: f64::NAN, ..w };
        assert_eq!(motor_torque_bounds(&c, &seen, &undefined), unbounded);
        let inf_t = MotorCommand {
            t_ff: f64::INFINITY,
            ..c
        };
        assert_eq!(motor_torque_bounds(&inf_t, &seen, &w), unbounded);
        let nan_t = MotorCommand {
            t_ff: f64::NAN,
            ..c
        };
        assert_eq!(motor_torque_bounds(&nan_t, &seen, &w), unbounded);
    }

    #[test]
    fn joint_bounds_with_an_end_undefined_are_unbounded() {
        let tr = Transmission::default();
        // hip joint = t_hip + t_knee: -inf + inf at its lower end is undefined.
        let b = joint_torque_bounds(
            [(f64::INFINITY, f64::INFINITY), (f64::NEG_INFINITY, 0.0)],
            &tr,
        );
        assert_eq!(b[0], (f64::NEG_INFINITY, f64::INFINITY));
        assert_eq!(b[1], (f64::NEG_INFINITY, 0.0));
        // A motor that does not reach a joint adds nothing to it, even unbounded.
        let direct = Transmission {
            knee_coupling: 0.0,
            ..tr
        };
        let b = joint_torque_bounds([(1.0, 2.0), (f64::NEG_INFINITY, f64::INFINITY)], &direct);
        assert_eq!(b[0], (1.0, 2.0));
    }

    #[test]
    fn a_command_exactly_at_the_limit_goes_out_untouched() {
        let r = builtin_motor_models()[0].1;
        let p = MitProtocol::new(r);
        let tr = Transmission::default();
        let seen = [Seen { pos: 0.0, vel: 0.0 }; 2];
        let cmd = MotorCommand {
            t_ff: 5.0,
            ..Default::default()
        };
        let mut frames = [p.encode_command(1, &cmd), p.encode_command(2, &cmd)];
        let sent = [0, 1].map(|i| p.decode_command(&frames[i]).unwrap().1);
        // The hip joint gets both feed-forwards: make that exactly its limit.
        let peak = (sent[0].t_ff + sent[1].t_ff).abs();
        let c = GuardContext {
            limit: [peak, 13.0],
            ..ctx(&tr, seen, &r)
        };
        let before = frames;
        assert_eq!(
            guard_commands([&p, &p], [1, 2], &mut frames, &c),
            Verdict::Within
        );
        assert_eq!(frames, before);
    }

    #[test]
    fn a_scaled_command_that_decodes_exactly_onto_the_limit_is_sent() {
        use crate::protocol::mit::uint_to_float;
        // The knee joint takes the knee motor's torque alone. Its limit is the torque of code
        // 1956 (2.011 N m in the seed model's 45 N m range): 0.995 of it decodes back onto
        // that code, so the scaled command sits exactly at the limit, which fits.
        let r = builtin_motor_models()[0].1;
        let p = MitProtocol::new(r);
        let tr = Transmission::default();
        let seen = [Seen { pos: 0.0, vel: 0.0 }; 2];
        let lim = -uint_to_float(1956, r.t_min, r.t_max, 12);
        let c = GuardContext {
            limit: [13.0, lim],
            ..ctx(&tr, seen, &r)
        };
        let knee = MotorCommand {
            t_ff: -5.0,
            ..Default::default()
        };
        let mut frames = [
            p.encode_command(1, &MotorCommand::default()),
            p.encode_command(2, &knee),
        ];
        let v = guard_commands([&p, &p], [1, 2], &mut frames, &c);
        assert!(matches!(v, Verdict::Limited(_)), "{v:?}");
        assert_eq!(p.decode_command(&frames[1]).unwrap().1.t_ff, -lim);
    }

    #[test]
    fn a_feed_forward_over_the_limit_is_scaled_to_just_within_it() {
        let r = builtin_motor_models()[0].1;
        let p = MitProtocol::new(r);
        let tr = Transmission::default();
        let seen = [Seen { pos: 0.0, vel: 0.0 }; 2];
        let c = ctx(&tr, seen, &r);
        // 20 N m on each motor: the hip joint gets 40 N m against its 13 N m limit.
        let cmd = MotorCommand {
            t_ff: 20.0,
            ..Default::default()
        };
        let mut frames = [p.encode_command(1, &cmd), p.encode_command(2, &cmd)];
        let sent = [0, 1].map(|i| p.decode_command(&frames[i]).unwrap().1);
        let hip = sent[0].t_ff + sent[1].t_ff;
        let v = guard_commands([&p, &p], [1, 2], &mut frames, &c);
        let Verdict::Limited(s) = v else {
            panic!("{v:?}")
        };
        assert!(v.acted());
        assert!((s - 0.995 * 13.0 / hip).abs() < 1e-12, "{s}");
        let back = [0, 1].map(|i| p.decode_command(&frames[i]).unwrap().1);
        let t = back[0].t_ff + back[1].t_ff;
        assert!(t <= 13.0 && t > 12.9, "{t}");
        for (b, id) in back.iter().zip([1, 2]) {
            assert_eq!((b.kp, b.kd), (0.0, 0.0));
            assert!(
                (b.t_ff - 20.0 * s).abs() <= Steps::of(&r).t,
                "{id}: {}",
                b.t_ff
            );
        }
        assert!(!Verdict::Within.acted() && Verdict::Disabled.acted());
        // A frame that is no command cannot be bounded: both motors are disabled.
        let mut frames = [
            p.encode_command(1, &cmd),
            p.encode_special(2, Special::Enable),
        ];
        assert_eq!(
            guard_commands([&p, &p], [1, 2], &mut frames, &c),
            Verdict::Disabled
        );
        assert_eq!(p.decode_special(&frames[0]), Some((1, Special::Disable)));
    }
}
