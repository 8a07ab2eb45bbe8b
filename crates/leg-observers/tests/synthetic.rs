//! Observers on a synthetic, dynamically consistent stance trajectory (inverse dynamics of the
//! free-floating model along a sinusoidal hip-height motion with the foot on the ground).

use grf_infer::GrfEstimator;
use leg_model::{JointState, Robot, kinematics};
use leg_observers::{
    FloatingLeg, MomentumGains, MomentumObserver, Observer, SlidingModeObserver, SmoGains,
};

struct Sample {
    s: JointState,
    fz: f64,
    /// Predicted fz error of a joint-torque observer that ignores knee Coulomb friction `fc`
    /// (per N m of fc), N.
    friction_gain: f64,
}

/// Joint angles for hip height h(t) = h0 + a sin(w t) (foot under the hip).
fn q_of(robot: &Robot, t: f64) -> [f64; 2] {
    let w = 2.0 * std::f64::consts::PI * 1.5;
    kinematics::inverse(robot, 0.30 + 0.07 * (w * t).sin()).unwrap()
}

fn trajectory(robot: &Robot, seconds: f64, knee_coulomb: f64) -> Vec<Sample> {
    let leg = FloatingLeg::new(robot);
    let dt = robot.control_period;
    let e = 1e-4;
    let dq_of = |t: f64| {
        let (a, b) = (q_of(robot, t + e), q_of(robot, t - e));
        [(a[0] - b[0]) / (2.0 * e), (a[1] - b[1]) / (2.0 * e)]
    };
    let p_of = |t: f64| leg.terms(q_of(robot, t), dq_of(t)).momentum;
    // Height of the system's centre of mass with the ball centre at r above the ground.
    let zcom = |t: f64| {
        let q = q_of(robot, t);
        let h = kinematics::hip_height(robot, q);
        let (th, ca) = (&robot.thigh, &robot.calf);
        let zl = -(th.mass * th.com * q[0].cos()
            + ca.mass * (th.length * q[0].cos() + ca.com * (q[0] + q[1]).cos()));
        robot.foot_radius + h + zl / robot.total_mass()
    };
    let n = (seconds / dt) as usize;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * dt;
        let q = q_of(robot, t);
        let dq = dq_of(t);
        let terms = leg.terms(q, dq);
        // The torque is held over [t, t + dt]: use the mid-period value of the continuous law.
        let tm = t + 0.5 * dt;
        let tm_terms = leg.terms(q_of(robot, tm), dq_of(tm));
        let fz_of = |t: f64| {
            let acc = (zcom(t + e) - 2.0 * zcom(t) + zcom(t - e)) / (e * e);
            robot.total_mass() * (acc + robot.gravity)
        };
        let fx = 8.0 * (3.0 * tm).sin();
        let fz = fz_of(tm);
        let (pp, pm) = (p_of(tm + e), p_of(tm - e));
        let jt = tm_terms.jacobian;
        let mut tau = [0.0; 2];
        for i in 0..2 {
            let dp = (pp[i] - pm[i]) / (2.0 * e);
            tau[i] = dp - tm_terms.velocity_torque[i] - (jt[0][i] * fx + jt[1][i] * fz);
        }
        // Unmodelled knee Coulomb friction: the motor must command fc more along the motion.
        let dq2m = dq_of(tm)[1];
        tau[1] += knee_coulomb * dq2m.signum();
        // Predicted fz error per N m of friction: the observer sees an extra external knee
        // torque of -fc sign(dq2), mapped through Je^-T.
        let unit =
            FloatingLeg::grf_from_torque(&terms.jacobian, [0.0, -dq[1].signum()], 1e-6).unwrap()[1];
        out.push(Sample {
            s: JointState { q, dq, tau },
            fz: fz_of(t),
            friction_gain: unit,
        });
    }
    out
}

fn rms_error_over_swing(est: &[f64], truth: &[f64]) -> f64 {
    let n = est.len() as f64;
    let rms = (est
        .iter()
        .zip(truth)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let max = truth.iter().cloned().fold(f64::MIN, f64::max);
    let min = truth.iter().cloned().fold(f64::MAX, f64::min);
    rms / (max - min)
}

fn run(obs: &mut impl GrfEstimator, data: &[Sample]) -> Vec<f64> {
    data.iter()
        .map(|d| {
            let e = obs.update(&d.s);
            assert!(e.valid);
            e.stage1
        })
        .collect()
}

const SKIP: usize = 300;

#[test]
fn both_observers_track_a_consistent_trajectory() {
    let robot = Robot::seed();
    let data = trajectory(&robot, 3.0, 0.0);
    let truth: Vec<f64> = data[SKIP..].iter().map(|d| d.fz).collect();
    let swing = truth.iter().cloned().fold(f64::MIN, f64::max)
        - truth.iter().cloned().fold(f64::MAX, f64::min);
    assert!(swing > 20.0, "trajectory too gentle: swing {swing} N");
    let mut mo = MomentumObserver::new(&robot, MomentumGains::default()).unwrap();
    let mut smo = SlidingModeObserver::new(&robot, SmoGains::default()).unwrap();
    let m = run(&mut mo, &data);
    let s = run(&mut smo, &data);
    let em = rms_error_over_swing(&m[SKIP..], &truth);
    let es = rms_error_over_swing(&s[SKIP..], &truth);
    println!(
        "swing {swing:.2} N, momentum {:.3} %, smo {:.3} %",
        100.0 * em,
        100.0 * es
    );
    assert!(em < 0.02, "momentum {em}");
    assert!(es < 0.02, "smo {es}");
}

#[test]
fn knee_friction_biases_the_estimate_as_predicted() {
    let robot = Robot::seed();
    let fc = 0.4;
    let data = trajectory(&robot, 3.0, fc);
    let clean = trajectory(&robot, 3.0, 0.0);
    for kind in ["momentum", "smo"] {
        let mut obs = Observer::new(kind, &robot, &[]).unwrap();
        let est = run(&mut obs, &data);
        obs.reset();
        let base = run(&mut obs, &clean);
        // Compare the error with the prediction where the knee has been moving one way for a
        // while (the observer's filter has settled after each reversal).
        let (mut num, mut den, mut n, mut resid) = (0.0, 0.0, 0, 0.0);
        for k in SKIP..data.len() {
            let settled =
                (k - 60..=k).all(|j| data[j].s.dq[1].signum() == data[k].s.dq[1].signum());
            if !settled {
                continue;
            }
            // The effect of friction alone: the same observer with and without it.
            let err = est[k] - base[k];
            let pred = fc * data[k].friction_gain;
            num += err * pred;
            den += pred * pred;
            resid += (err - pred).powi(2);
            n += 1;
        }
        let slope = num / den;
        let pred_rms = (den / n as f64).sqrt();
        let resid_rms = (resid / n as f64).sqrt();
        println!(
            "{kind}: slope {slope:.3}, predicted bias rms {pred_rms:.2} N, residual {resid_rms:.3} N"
        );
        assert!(
            pred_rms > 1.0,
            "friction effect too small to test: {pred_rms}"
        );
        assert!((slope - 1.0).abs() < 0.1, "{kind}: slope {slope}");
        assert!(
            resid_rms < 0.3 * pred_rms,
            "{kind}: residual {resid_rms} vs {pred_rms}"
        );
    }
}

#[test]
fn nan_input_is_flagged_and_the_observer_recovers() {
    let robot = Robot::seed();
    let data = trajectory(&robot, 1.5, 0.0);
    for kind in ["momentum", "smo"] {
        let mut obs = Observer::new(kind, &robot, &[]).unwrap();
        let reference = run(&mut obs, &data);
        obs.reset();
        let mut worst_after: f64 = 0.0;
        for (k, d) in data.iter().enumerate() {
            let mut s = d.s;
            if (700..705).contains(&k) {
                s.dq[1] = f64::NAN;
            }
            let e = obs.update(&s);
            if (700..705).contains(&k) {
                assert!(!e.valid && e.stage1.is_nan(), "{kind} tick {k}");
                continue;
            }
            assert!(e.valid, "{kind} tick {k}");
            if k == 705 {
                assert!(!e.warm, "{kind}: warm right after a gap");
            }
            if k > 900 {
                assert!(e.warm);
                worst_after = worst_after.max((e.stage1 - reference[k]).abs());
            }
        }
        println!(
            "{kind}: worst deviation from the run without gap after recovery {worst_after:.4} N"
        );
        assert!(worst_after < 0.05, "{kind}: {worst_after}");
        // Reset forgets everything and starts over from the static guess.
        obs.reset();
        let e = obs.update(&data[0].s);
        assert!(e.valid && !e.warm);
    }
}

#[test]
fn bad_gains_are_rejected_with_their_name() {
    let robot = Robot::seed();
    let msg = Observer::new("momentum", &robot, &[("bandwidth", 5000.0)])
        .unwrap_err()
        .to_string();
    assert!(msg.contains("bandwidth"), "{msg}");
    let msg = Observer::new("smo", &robot, &[("k2", f64::NAN)])
        .unwrap_err()
        .to_string();
    assert!(msg.contains("k2"), "{msg}");
    let msg = Observer::new("smo", &robot, &[("gain", 1.0)])
        .unwrap_err()
        .to_string();
    assert!(msg.contains("gain") && msg.contains("k1"), "{msg}");
    assert!(Observer::new("kalman", &robot, &[]).is_err());
}

/// The two tuning knobs act as observer theory says: the momentum observer's error falls as its
/// bandwidth rises (its lag is 1/K), and a sliding-mode observer with a high rate chatters
/// unless its boundary layer smooths the switching term.
#[test]
fn observer_gains_act_in_the_direction_theory_says() {
    let robot = Robot::seed();
    let data = trajectory(&robot, 3.0, 0.0);
    let truth: Vec<f64> = data[SKIP..].iter().map(|d| d.fz).collect();
    let momentum = |bandwidth: f64| {
        let gains = MomentumGains {
            bandwidth,
            warmup: 0,
        };
        let mut mo = MomentumObserver::new(&robot, gains).unwrap();
        rms_error_over_swing(&run(&mut mo, &data)[SKIP..], &truth)
    };
    let errors: Vec<f64> = [100.0, 300.0, 1000.0].map(momentum).to_vec();
    assert!(
        errors.windows(2).all(|w| w[1] < 0.7 * w[0]),
        "momentum observer error by bandwidth 100, 300, 1000 rad/s: {errors:?}"
    );
    let smo = |boundary: f64| {
        let mut g = SmoGains::from_rate_bound(1000.0);
        g.boundary = boundary;
        let mut o = SlidingModeObserver::new(&robot, g).unwrap();
        rms_error_over_swing(&run(&mut o, &data)[SKIP..], &truth)
    };
    let (hard, smooth) = (smo(0.0), smo(1e-3));
    assert!(
        smooth < 0.1 * hard,
        "sliding-mode observer at rate 1000: {hard} without a boundary layer, {smooth} with 1e-3"
    );
}
