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
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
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
