//! The bridge's slow-drift correction (`bridge.drift`): a first-order thermal state driven by
//! the stage-1 estimate, and the correction it carries.
//!
//! Over a session the load cell's force against the stage-1 estimate drifts: the motors warm
//! with their copper losses `I^2 R`, and a warm motor gives less torque per amp than the torque
//! reading assumes. No window of stage-1 outputs a few hundred ms long sees that. The state is
//! the standard first-order copper model, driven by the squared stage-1 estimate (stance force
//! is carried by the joint torques, torque by current), from a cold start:
//!
//! ```text
//! u     = (max(x, 0) / ref_n)^2
//! theta = theta + alpha (u - theta),       alpha = 1 - exp(-period / tau_s),  theta(0-) = 0
//! delta = theta (gain (x - centre_n) + offset_n)                                    [N]
//! ```
//!
//! `delta` is added to the bridge's output while its stance gate is open (the two-stage
//! estimate is stage 1's otherwise). The state is updated on every finite stage-1 value and
//! held over invalid samples; it is f64 (the Python reference `grf_train.drift` computes the
//! same recursion in f64 from the same f32 stage-1 values). One update is a handful of flops
//! and no allocation.

use serde::Deserialize;

use crate::error::LoadError;

/// The metadata key this drift is stored under.
pub const KEY: &str = "bridge.drift";

/// Parameters of the thermal drift correction (module doc), as stored in `bridge.drift`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalDrift {
    /// Time constant of the state, s (> 0).
    pub tau_s: f64,
    /// Stage-1 force that heats at the rate 1, N (> 0).
    pub ref_n: f64,
    /// Change of the force's slope against stage 1 per unit state (N/N).
    pub gain: f64,
    /// Change of the force at `x = centre_n` per unit state, N.
    pub offset_n: f64,
    /// Stage-1 force the offset is taken at, N.
    pub centre_n: f64,
    /// Per-tick update fraction `1 - exp(-period / tau_s)`, from the bridge's period.
    alpha: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DriftJson {
    kind: String,
    #[serde(default = "driver")]
    driver: String,
    tau_s: f64,
    ref_n: f64,
    gain: f64,
    offset_n: f64,
    centre_n: f64,
}

fn driver() -> String {
    "stage1_squared".into()
}

impl ThermalDrift {
    /// Build from values, for a bridge updated every `period_ms`; errors name the bad value.
    pub fn new(
        tau_s: f64,
        ref_n: f64,
        gain: f64,
        offset_n: f64,
        centre_n: f64,
        period_ms: u64,
    ) -> Result<ThermalDrift, LoadError> {
        let err = |reason: String| LoadError::Metadata {
            key: KEY.into(),
            reason,
        };
        for (name, v) in [
            ("tau_s", tau_s),
            ("ref_n", ref_n),
            ("gain", gain),
            ("offset_n", offset_n),
            ("centre_n", centre_n),
        ] {
            if !v.is_finite() {
                return Err(err(format!("{name} {v} is not finite")));
            }
        }
        if tau_s <= 0.0 {
            return Err(err(format!("tau_s {tau_s} must be positive (s)")));
        }
        if ref_n <= 0.0 {
            return Err(err(format!("ref_n {ref_n} must be positive (N)")));
        }
        let alpha = -(-(period_ms as f64) * 1e-3 / tau_s).exp_m1();
        Ok(ThermalDrift {
            tau_s,
            ref_n,
            gain,
            offset_n,
            centre_n,
            alpha,
        })
    }

    /// Parse the `bridge.drift` JSON object for a bridge updated every `period_ms`.
    pub fn parse(json: &str, period_ms: u64) -> Result<ThermalDrift, LoadError> {
        let err = |reason: String| LoadError::Metadata {
            key: KEY.into(),
            reason,
        };
        let d: DriftJson = serde_json::from_str(json).map_err(|e| err(e.to_string()))?;
        if d.kind != "thermal" {
            return Err(err(format!(
                "kind {:?}: the one kind is \"thermal\"",
                d.kind
            )));
        }
        if d.driver != "stage1_squared" {
            return Err(err(format!(
                "driver {:?}: the one driver is \"stage1_squared\"",
                d.driver
            )));
        }
        ThermalDrift::new(d.tau_s, d.ref_n, d.gain, d.offset_n, d.centre_n, period_ms)
    }

    /// Per-tick update fraction of the state.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// Advance the state `theta` by one tick with the stage-1 value `x` (N; finite). No
    /// allocation.
    #[inline]
    pub fn step(&self, theta: &mut f64, x: f32) {
        let u = (x.max(0.0) as f64) / self.ref_n;
        *theta += self.alpha * (u * u - *theta);
    }

    /// The correction at state `theta` and newest stage-1 value `x`, N.
    #[inline]
    pub fn correction(&self, theta: f64, x: f32) -> f64 {
        theta * (self.gain * (x as f64 - self.centre_n) + self.offset_n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(tau: f64) -> String {
        format!(
            r#"{{"kind":"thermal","driver":"stage1_squared","tau_s":{tau},"ref_n":40.0,"gain":-0.05,"offset_n":-1.0,"centre_n":42.0}}"#
        )
    }

    #[test]
    fn parses_and_settles_at_the_mean_heating() {
        let d = ThermalDrift::parse(&spec(2.0), 1).expect("valid spec");
        let mut th = 0.0;
        for _ in 0..20_000 {
            d.step(&mut th, 80.0);
        }
        // u = (80 / 40)^2 = 4; after 10 time constants within e^-10 of it
        assert!((th - 4.0).abs() < 4.0 * 1e-4, "{th}");
        // one time constant: 1 - 1/e of the step
        let mut th = 0.0;
        for _ in 0..2000 {
            d.step(&mut th, 80.0);
        }
        assert!((th / 4.0 - (1.0 - (-1.0f64).exp())).abs() < 1e-3, "{th}");
        // negative forces do not heat
        let mut th = 0.0;
        d.step(&mut th, -50.0);
        assert_eq!(th, 0.0);
        assert!((d.correction(2.0, 42.0) - -2.0).abs() < 1e-12);
        assert!((d.correction(1.0, 52.0) - (-0.5 - 1.0)).abs() < 1e-12);
    }

    #[test]
    fn refuses_bad_values_naming_them() {
        for (text, what) in [
            (spec(0.0), "tau_s"),
            (spec(-1.0), "tau_s"),
            (spec(2.0).replace("thermal", "linear"), "kind"),
            (spec(2.0).replace("stage1_squared", "torque"), "driver"),
            (
                spec(2.0).replace("\"ref_n\":40.0", "\"ref_n\":0.0"),
                "ref_n",
            ),
            (spec(2.0).replace("}", ",\"extra\":1}"), "extra"),
            ("not json".to_string(), "expected"),
        ] {
            let e = ThermalDrift::parse(&text, 1).expect_err(&text).to_string();
            assert!(e.contains(what) && e.contains(KEY), "{e}");
        }
    }
}
