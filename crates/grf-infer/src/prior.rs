//! Physics priors: a closed-form term added to the stage-1 network's output, so that the network
//! learns only what the term leaves (metadata key `stage1.prior`, docs/weights-format.md).
//!
//! The one prior is the **static stance map** `fz = [-J_q^-T tau]_z`: the vertical ground force
//! that the joint torques would balance through the leg's contact Jacobian if the leg stood
//! still. In settled stance it carries almost all of the GRF (on the authors' robot the rest has
//! a standard deviation of about 0.16 N against 6 N for the GRF itself); the network adds the
//! link weights and the dynamics. The Jacobian is the rolling-ball contact Jacobian of
//! `leg_model::kinematics::contact_jacobian` (joint columns), so the term equals
//! `leg_model::dynamics::torque_to_grf(robot, q, tau)[1]` for a robot of the same geometry.

use serde::Deserialize;

use crate::error::LoadError;
use crate::features::{Signal, Stage1Features};

/// Smallest `|det J_q|` the static map divides by, m^2. `det J_q = 0` when the calf is vertical
/// (knee straight); there the map is clamped to this determinant (with its sign) instead of
/// going to infinity. For 0.23 m links it corresponds to a knee within about 0.1 degrees of
/// straight, far outside any stance pose.
pub const MIN_DET: f64 = 1e-4;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PriorJson {
    kind: String,
    l1: f64,
    l2: f64,
    #[serde(default)]
    foot_radius: f64,
}

/// The static stance map of a 2-link leg, read from the stage-1 input columns at lag 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaticMapPrior {
    /// Thigh length (hip to knee), m.
    pub l1: f64,
    /// Calf length (knee to foot centre), m.
    pub l2: f64,
    /// Foot ball radius, m (the contact point rolls under the foot centre).
    pub foot_radius: f64,
    /// Input columns of `q1(t)`, `q2(t)`, `tau1(t)`, `tau2(t)`.
    cols: [usize; 4],
}

impl StaticMapPrior {
    /// Parse the `stage1.prior` JSON (`{"kind": "static_map", "l1": m, "l2": m, "foot_radius":
    /// m}`) against the stage-1 features, which must hold q1, q2, tau1 and tau2 at lag 0.
    pub fn parse(json: &str, features: &Stage1Features) -> Result<StaticMapPrior, LoadError> {
        let err = |reason: String| LoadError::Features {
            stage: "stage1".into(),
            reason: format!("stage1.prior: {reason}"),
        };
        let j: PriorJson = serde_json::from_str(json).map_err(|e| err(format!("bad JSON: {e}")))?;
        if j.kind != "static_map" {
            return Err(err(format!(
                "unknown kind {:?} (the one kind is \"static_map\")",
                j.kind
            )));
        }
        for (name, v) in [("l1", j.l1), ("l2", j.l2)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(err(format!("{name} = {v}: must be a positive length in m")));
            }
        }
        if !(j.foot_radius.is_finite() && j.foot_radius >= 0.0) {
            return Err(err(format!(
                "foot_radius = {}: must be a non-negative length in m",
                j.foot_radius
            )));
        }
        let col = |s: Signal| {
            features
                .columns
                .iter()
                .position(|&(sig, lag)| sig == s && lag == 0)
                .ok_or_else(|| err(format!("the features have no {s:?} at lag 0")))
        };
        Ok(StaticMapPrior {
            l1: j.l1,
            l2: j.l2,
            foot_radius: j.foot_radius,
            cols: [
                col(Signal::Q1)?,
                col(Signal::Q2)?,
                col(Signal::Tau1)?,
                col(Signal::Tau2)?,
            ],
        })
    }

    /// Vertical GRF (N, up positive) that joint torques `tau` (N m) balance at joint angles `q`
    /// (rad) with the leg at rest; finite for every finite input (see [`MIN_DET`]).
    #[inline]
    pub fn fz(&self, q: [f64; 2], tau: [f64; 2]) -> f64 {
        let (s1, c1) = sin_cos(q[0]);
        let (s12, c12) = sin_cos(q[0] + q[1]);
        let r = self.foot_radius;
        // Joint block of the contact Jacobian, rows x and z.
        let a = self.l1 * c1 + self.l2 * c12 + r;
        let b = self.l2 * c12 + r;
        let c = self.l1 * s1 + self.l2 * s12;
        let d = self.l2 * s12;
        let det = a * d - b * c;
        let det = if det.abs() < MIN_DET {
            if det < 0.0 { -MIN_DET } else { MIN_DET }
        } else {
            det
        };
        // J_q^T f = -tau  =>  fz = (b tau1 - a tau2) / det.
        (b * tau[0] - a * tau[1]) / det
    }

    /// The term for one stage-1 input row (physical units, the network's column order).
    #[inline]
    pub fn eval(&self, input: &[f32]) -> f64 {
        let v = |k: usize| input.get(self.cols[k]).copied().unwrap_or(f32::NAN) as f64;
        self.fz([v(0), v(1)], [v(2), v(3)])
    }
}

/// Arguments up to this magnitude (rad) take [`sin_cos`]'s own reduction; larger ones (and
/// non-finite ones) the standard library's.
const REDUCE_MAX: f64 = 1e5;

/// `(sin x, cos x)` for the static map, within 1 ulp of the standard library's on
/// `|x| <= REDUCE_MAX` and equal to it beyond. It runs on every stage-1 tick, where the library
/// call's cost is not hidden behind the network: `x = k pi/2 + r` with the nearest integer
/// `k` (Cody and Waite's reduction with fdlibm's two parts of `pi/2`; `k pi/2`'s first part is
/// exact for `|k| < 2^20`), then fdlibm's minimax polynomials for `sin r` and `cos r` on `|r| <=
/// pi/4`, swapped and signed by `k mod 4`.
#[inline]
// fdlibm's constants as it prints them (each rounds to the double it stands for).
#[allow(clippy::excessive_precision)]
fn sin_cos(x: f64) -> (f64, f64) {
    // fdlibm (e_rem_pio2.c, k_sin.c, k_cos.c).
    const PIO2_1: f64 = 1.570_796_326_734_125_614_17;
    const PIO2_1T: f64 = 6.077_100_506_506_192_249_32e-11;
    const S: [f64; 6] = [
        -1.666_666_666_666_663_243_48e-1,
        8.333_333_333_322_489_461_24e-3,
        -1.984_126_982_985_794_931_34e-4,
        2.755_731_370_707_006_767_89e-6,
        -2.505_076_025_340_686_341_95e-8,
        1.589_690_995_211_550_102_21e-10,
    ];
    const C: [f64; 6] = [
        4.166_666_666_666_660_190_37e-2,
        -1.388_888_888_887_410_957_49e-3,
        2.480_158_728_947_672_941_78e-5,
        -2.755_731_435_139_066_330_35e-7,
        2.087_572_321_298_174_827_90e-9,
        -1.135_964_755_778_819_482_65e-11,
    ];
    /// `1.5 * 2^52`: adding and subtracting it rounds to the nearest integer.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    if x.is_nan() || x.abs() > REDUCE_MAX {
        return x.sin_cos();
    }
    let k = (x * std::f64::consts::FRAC_2_PI + ROUND) - ROUND;
    let r = (x - k * PIO2_1) - k * PIO2_1T;
    let z = r * r;
    let ps = S[1] + z * (S[2] + z * (S[3] + z * (S[4] + z * S[5])));
    let pc = C[0] + z * (C[1] + z * (C[2] + z * (C[3] + z * (C[4] + z * C[5]))));
    let s = r + z * r * (S[0] + z * ps);
    let c = 1.0 - (0.5 * z - z * z * pc);
    match (k as i64) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use leg_model::Robot;

    fn authors_prior() -> StaticMapPrior {
        let json = r#"{"kind": "static_map", "l1": 0.23, "l2": 0.23, "foot_radius": 0.015}"#;
        StaticMapPrior::parse(json, &Stage1Features::authors()).unwrap()
    }

    #[test]
    fn equals_leg_model_static_map() {
        let robot = Robot::authors();
        let p = StaticMapPrior::parse(
            &format!(
                r#"{{"kind": "static_map", "l1": {}, "l2": {}, "foot_radius": {}}}"#,
                robot.thigh.length, robot.calf.length, robot.foot_radius
            ),
            &Stage1Features::authors(),
        )
        .unwrap();
        for (q, tau) in [
            ([1.0568, -2.1429], [-0.675, 3.394]),
            ([0.6, -1.2], [2.0, -1.5]),
            ([1.4, -2.7], [-4.5, 1.3]),
        ] {
            let want = leg_model::dynamics::torque_to_grf(&robot, q, tau)[1];
            let got = p.fz(q, tau);
            assert!(
                (got - want).abs() < 1e-9 * want.abs().max(1.0),
                "{got} vs {want}"
            );
        }
    }

    #[test]
    fn reads_lag_zero_columns_of_the_authors_layout() {
        let p = authors_prior();
        let mut row = [0.0f32; 14];
        row[0] = 1.0568; // q1(t)
        row[1] = 0.3; // q1(t - 20 ms): must be ignored
        row[3] = -2.1429; // q2(t)
        row[12] = -0.675;
        row[13] = 3.394;
        let direct = p.fz(
            [1.0568f32 as f64, -2.1429f32 as f64],
            [-0.675f32 as f64, 3.394f32 as f64],
        );
        assert_eq!(p.eval(&row), direct);
        // The authors' RaiSim rest pose: about the robot's weight less the links' share.
        assert!((18.0..21.0).contains(&direct), "{direct}");
    }

    #[test]
    fn sin_cos_matches_the_standard_library() {
        let mut xs: Vec<f64> = (-400_000..=400_000).map(|i| i as f64 * 5e-5).collect();
        // Near the quadrant edges, large arguments, the fallback's side of its bound.
        for k in -40..=40 {
            let edge = k as f64 * std::f64::consts::FRAC_PI_4;
            xs.extend([
                edge,
                edge + 1e-12,
                edge - 1e-12,
                edge.next_up(),
                edge.next_down(),
            ]);
        }
        xs.extend([
            1e3 + 0.1,
            -7777.7,
            99_999.9,
            1e5,
            1e5 + 1.0,
            3e7,
            -1e300,
            0.0,
            -0.0,
        ]);
        let mut worst = 0.0f64;
        for x in xs {
            let (s, c) = sin_cos(x);
            let (rs, rc) = x.sin_cos();
            let err = (s - rs).abs().max((c - rc).abs());
            worst = worst.max(err);
            assert!(
                err <= 4.5e-16,
                "sin_cos({x}) = ({s}, {c}), std ({rs}, {rc})"
            );
        }
        eprintln!("sin_cos: max difference from std {worst:.2e}");
        for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (s, c) = sin_cos(x);
            assert!(s.is_nan() && c.is_nan(), "{x}");
        }
    }

    #[test]
    fn static_map_matches_the_standard_library_form() {
        let p = authors_prior();
        let by_std = |q: [f64; 2], tau: [f64; 2]| {
            let (s1, c1) = q[0].sin_cos();
            let (s12, c12) = (q[0] + q[1]).sin_cos();
            let r = p.foot_radius;
            let (a, b) = (p.l1 * c1 + p.l2 * c12 + r, p.l2 * c12 + r);
            let (c, d) = (p.l1 * s1 + p.l2 * s12, p.l2 * s12);
            let det = a * d - b * c;
            let det = if det.abs() < MIN_DET {
                MIN_DET.copysign(if det < 0.0 { -1.0 } else { 1.0 })
            } else {
                det
            };
            (b * tau[0] - a * tau[1]) / det
        };
        for i in 0..2000 {
            let t = i as f64 * 0.37;
            let q = [1.05 + 0.6 * t.sin(), -2.1 + 0.9 * (1.3 * t).cos()];
            let tau = [3.0 * (0.7 * t).sin(), 5.0 * (0.3 * t).cos()];
            let (got, want) = (p.fz(q, tau), by_std(q, tau));
            assert!(
                (got - want).abs() <= 1e-12 * want.abs().max(1.0),
                "q {q:?} tau {tau:?}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn straight_knee_stays_finite() {
        let p = authors_prior();
        let f = p.fz([0.0, 0.0], [1.0, 1.0]);
        assert!(f.is_finite());
    }

    #[test]
    fn bad_specs_are_named() {
        let f = Stage1Features::authors();
        let msg = |j: &str| StaticMapPrior::parse(j, &f).unwrap_err().to_string();
        assert!(msg(r#"{"kind": "dynamic", "l1": 0.2, "l2": 0.2}"#).contains("unknown kind"));
        assert!(msg(r#"{"kind": "static_map", "l1": -1, "l2": 0.2}"#).contains("l1"));
        assert!(
            msg(r#"{"kind": "static_map", "l1": 0.2, "l2": 0.2, "extra": 1}"#).contains("bad JSON")
        );
        let no_tau = Stage1Features::parse(r#"{"signals": ["q1", "q2"], "lags_ms": [0]}"#).unwrap();
        let e = StaticMapPrior::parse(r#"{"kind": "static_map", "l1": 0.2, "l2": 0.2}"#, &no_tau)
            .unwrap_err()
            .to_string();
        assert!(e.contains("Tau1"), "{e}");
    }
}
