//! The motors' thermal torque-constant drift: a first-order thermal state per joint, heated by
//! the squared commanded torque (the I^2 R copper losses; torque is current times the torque
//! constant), that lowers the torque the motor gives per commanded unit.
//!
//! Per joint `j`, with `a = 1 - exp(-dt / thermal_tau)` (1 when `thermal_tau = 0`):
//! `theta_j += a (tau_cmd_j^2 - theta_j)` (N^2 m^2, from 0 at a cold start), then the applied
//! torque is `(1 - thermal_gain theta_j) tau_cmd_j`, the factor held at 0 or above. The state
//! update uses this step's torque first, as `grf_train.closeloop.drift.first_order` and
//! `grf_infer::drift` do. Off (`thermal_gain = 0`) the factor is exactly 1.

use leg_model::Effects;

/// Thermal state of both joints' motors. No allocation; one per plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thermal {
    alpha: f64,
    gain: f64,
    theta: [f64; 2],
}

impl Thermal {
    /// Cold motors with the thermal effects of `effects` (`thermal_tau` s, `thermal_gain`
    /// 1/(N m)^2) at control period `dt` s.
    pub fn new(effects: &Effects, dt: f64) -> Self {
        let alpha = if effects.thermal_tau > 0.0 {
            -(-dt / effects.thermal_tau).exp_m1()
        } else {
            1.0
        };
        Self {
            alpha,
            gain: effects.thermal_gain,
            theta: [0.0; 2],
        }
    }

    /// Heat by this step's commanded torques (N m) and return the torque factors (hip, knee;
    /// dimensionless, in [0, 1]).
    pub fn step(&mut self, tau_cmd: [f64; 2]) -> [f64; 2] {
        if self.gain == 0.0 {
            return [1.0; 2];
        }
        let mut k = [1.0; 2];
        for (j, t) in tau_cmd.into_iter().enumerate() {
            let u = if t.is_finite() { t * t } else { 0.0 };
            self.theta[j] += self.alpha * (u - self.theta[j]);
            k[j] = (1.0 - self.gain * self.theta[j]).max(0.0);
        }
        k
    }

    /// The thermal state, N^2 m^2 (hip, knee).
    pub fn state(&self) -> [f64; 2] {
        self.theta
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_state_follows_the_squared_torque_with_its_time_constant() {
        let fx = Effects {
            thermal_tau: 2.0,
            thermal_gain: 0.01,
            ..Effects::default()
        };
        let mut th = Thermal::new(&fx, 0.001);
        let mut k = [1.0; 2];
        for _ in 0..2000 {
            k = th.step([0.0, 3.0]);
        }
        // One time constant: 1 - 1/e of the settled state 9 N^2 m^2.
        let expect = 9.0 * (1.0 - (-1.0f64).exp());
        assert!((th.state()[1] - expect).abs() < 1e-2, "{:?}", th.state());
        assert_eq!(th.state()[0], 0.0);
        assert!((k[1] - (1.0 - 0.01 * th.state()[1])).abs() < 1e-12);
        assert_eq!(k[0], 1.0);
        // It cools when the torque goes.
        for _ in 0..20000 {
            th.step([0.0, 0.0]);
        }
        assert!(th.state()[1] < 1e-3);
    }

    #[test]
    fn off_is_exactly_one_and_the_factor_never_reverses_the_torque() {
        let mut th = Thermal::new(&Effects::default(), 0.001);
        assert_eq!(th.step([5.0, -7.0]), [1.0, 1.0]);
        let fx = Effects {
            thermal_gain: 1.0,
            ..Effects::default()
        };
        let mut th = Thermal::new(&fx, 0.001);
        assert_eq!(th.step([3.0, f64::NAN]), [0.0, 1.0]);
    }
}
