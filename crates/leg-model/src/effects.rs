//! The vocabulary of physical effects a robot model may include.
//!
//! Each effect is off by default (zero, or 1 for `torque_scale`) and has an SI parameter.
//! The simulator applies them, domain randomisation samples them, and close-the-loop identifies
//! them from measured data. Names are stable: they appear in robot TOML files, on command lines
//! (`--effect knee_coulomb=0.4`) and in reports.

use serde::{Deserialize, Serialize};

use crate::error::ModelError;

/// Physical effects beyond the nominal rigid-body model. All fields are SI.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Effects {
    /// Coulomb friction on the hip joint, N m (opposes hip velocity).
    pub hip_coulomb: f64,
    /// Coulomb friction on the knee joint, N m (opposes knee velocity).
    pub knee_coulomb: f64,
    /// Viscous friction on the hip joint, N m s/rad.
    pub hip_viscous: f64,
    /// Viscous friction on the knee joint, N m s/rad.
    pub knee_viscous: f64,
    /// Coulomb friction on the vertical linear guide, N (opposes base vertical velocity).
    pub guide_friction: f64,
    /// Delay of the joint states seen by the controller and the log, s; a whole number of
    /// control periods.
    pub state_delay: f64,
    /// Applied joint torque = `torque_scale` * commanded torque (dimensionless, default 1).
    pub torque_scale: f64,
    /// Mass added to the base carriage, kg.
    pub extra_base_mass: f64,
    /// Time constant of a first-order lag on the measured GRF (load cell), s.
    pub sensor_lag: f64,
    /// Standard deviation of white noise on the measured joint angles, rad.
    pub encoder_noise: f64,
    /// Standard deviation of white noise on the measured GRF (load cell), N. A nuisance, not an
    /// effect close-the-loop identifies.
    pub grf_noise: f64,
    /// Total backlash (dead band) of the knee transmission, rad. Outside the identification
    /// vocabulary on purpose: used to test that unexplained residuals are reported, not
    /// misattributed.
    pub knee_backlash: f64,
    /// Time constant of the motor windings' thermal state, s (0 with a gain: no lag). Each
    /// joint's state `theta` (N^2 m^2) follows its squared commanded torque, the I^2 R heating
    /// (torque is current times the torque constant): `thermal_tau theta' = tau_cmd^2 - theta`,
    /// from a cold start (`theta = 0`) when the plant is built.
    pub thermal_tau: f64,
    /// Fall of the torque per amp with the thermal state, 1/(N m)^2: applied joint torque =
    /// `torque_scale * (1 - thermal_gain * theta) * tau_cmd` (the factor held at 0 or above).
    /// A warm motor gives less torque than the torque reading assumes (0: off).
    pub thermal_gain: f64,
    /// Load-cell zero drift, N (either sign): the reading moves by `loadcell_drift * (1 -
    /// exp(-t / loadcell_drift_tau))` over the run's time `t`, the same at every load, whatever
    /// the robot does (0: off).
    pub loadcell_drift: f64,
    /// Time constant of the load-cell zero drift, s (0: the whole drift from the start).
    pub loadcell_drift_tau: f64,
}

impl Default for Effects {
    fn default() -> Self {
        Self {
            hip_coulomb: 0.0,
            knee_coulomb: 0.0,
            hip_viscous: 0.0,
            knee_viscous: 0.0,
            guide_friction: 0.0,
            state_delay: 0.0,
            torque_scale: 1.0,
            extra_base_mass: 0.0,
            sensor_lag: 0.0,
            encoder_noise: 0.0,
            grf_noise: 0.0,
            knee_backlash: 0.0,
            thermal_tau: 0.0,
            thermal_gain: 0.0,
            loadcell_drift: 0.0,
            loadcell_drift_tau: 0.0,
        }
    }
}

/// Names of all effects, in a stable order.
pub const EFFECT_NAMES: [&str; 16] = [
    "hip_coulomb",
    "knee_coulomb",
    "hip_viscous",
    "knee_viscous",
    "guide_friction",
    "state_delay",
    "torque_scale",
    "extra_base_mass",
    "sensor_lag",
    "encoder_noise",
    "grf_noise",
    "knee_backlash",
    "thermal_tau",
    "thermal_gain",
    "loadcell_drift",
    "loadcell_drift_tau",
];

/// Effects whose value may be negative (every other one is non-negative, `torque_scale`
/// positive).
pub const SIGNED_EFFECTS: [&str; 1] = ["loadcell_drift"];

impl Effects {
    /// Mutable access to an effect parameter by name.
    fn slot(&mut self, name: &str) -> Option<&mut f64> {
        Some(match name {
            "hip_coulomb" => &mut self.hip_coulomb,
            "knee_coulomb" => &mut self.knee_coulomb,
            "hip_viscous" => &mut self.hip_viscous,
            "knee_viscous" => &mut self.knee_viscous,
            "guide_friction" => &mut self.guide_friction,
            "state_delay" => &mut self.state_delay,
            "torque_scale" => &mut self.torque_scale,
            "extra_base_mass" => &mut self.extra_base_mass,
            "sensor_lag" => &mut self.sensor_lag,
            "encoder_noise" => &mut self.encoder_noise,
            "grf_noise" => &mut self.grf_noise,
            "knee_backlash" => &mut self.knee_backlash,
            "thermal_tau" => &mut self.thermal_tau,
            "thermal_gain" => &mut self.thermal_gain,
            "loadcell_drift" => &mut self.loadcell_drift,
            "loadcell_drift_tau" => &mut self.loadcell_drift_tau,
            _ => return None,
        })
    }

    /// The value of an effect by name.
    pub fn get(&self, name: &str) -> Result<f64, ModelError> {
        let mut copy = *self;
        copy.slot(name).map(|v| *v).ok_or_else(|| unknown(name))
    }

    /// Set an effect by name, validating its value (finite; non-negative except `torque_scale`,
    /// which must be positive, and the [`SIGNED_EFFECTS`]).
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), ModelError> {
        check_value(name, value)?;
        let slot = self.slot(name).ok_or_else(|| unknown(name))?;
        *slot = value;
        Ok(())
    }

    /// Parse and apply one `name=value` assignment, as given on a command line.
    pub fn apply_assignment(&mut self, text: &str) -> Result<(), ModelError> {
        let (name, value) = text.split_once('=').ok_or_else(|| ModelError::Effect {
            name: text.to_string(),
            reason: "expected name=value, e.g. knee_coulomb=0.4".into(),
        })?;
        let name = name.trim();
        let value: f64 = value.trim().parse().map_err(|_| ModelError::Effect {
            name: name.to_string(),
            reason: format!("`{}` is not a number", value.trim()),
        })?;
        self.set(name, value)
    }

    /// Check every field (used after deserialising a robot file).
    pub fn validate(&self) -> Result<(), ModelError> {
        for name in EFFECT_NAMES {
            check_value(name, self.get(name)?)?;
        }
        Ok(())
    }

    /// True when no effect is active (all at their defaults).
    pub fn is_nominal(&self) -> bool {
        *self == Effects::default()
    }

    /// The effects that differ from their defaults, as (name, value) pairs.
    pub fn active(&self) -> Vec<(&'static str, f64)> {
        let nominal = Effects::default();
        EFFECT_NAMES
            .iter()
            .filter_map(|&n| {
                let v = self.get(n).ok()?;
                (v != nominal.get(n).ok()?).then_some((n, v))
            })
            .collect()
    }
}

fn unknown(name: &str) -> ModelError {
    ModelError::Effect {
        name: name.to_string(),
        reason: format!("unknown effect; known effects: {}", EFFECT_NAMES.join(", ")),
    }
}

fn check_value(name: &str, value: f64) -> Result<(), ModelError> {
    let bad = |reason: &str| ModelError::Effect {
        name: name.to_string(),
        reason: reason.to_string(),
    };
    if !value.is_finite() {
        return Err(bad("value must be finite"));
    }
    if name == "torque_scale" {
        if value <= 0.0 {
            return Err(bad("must be positive"));
        }
    } else if value < 0.0 && !SIGNED_EFFECTS.contains(&name) {
        return Err(bad("must be non-negative"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn assignment_sets_named_effect() {
        let mut e = Effects::default();
        e.apply_assignment("knee_coulomb=0.4").unwrap();
        assert_eq!(e.knee_coulomb, 0.4);
        assert_eq!(e.active(), vec![("knee_coulomb", 0.4)]);
    }

    #[test]
    fn bad_assignments_name_the_problem() {
        let mut e = Effects::default();
        let msg = e
            .apply_assignment("knee_friction=1")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("knee_friction") && msg.contains("unknown"),
            "{msg}"
        );
        let msg = e
            .apply_assignment("hip_coulomb=-1")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("non-negative"), "{msg}");
        let msg = e
            .apply_assignment("torque_scale=abc")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("not a number"), "{msg}");
        assert!(e.apply_assignment("torque_scale").is_err());
    }
}
