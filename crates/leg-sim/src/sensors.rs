//! Sensing effects between the true plant state and what the controller and the log see.
//!
//! - `state_delay` (s): joint states reach the reader that many whole control periods late
//!   (a ring buffer, allocated once; the delay is rounded to the nearest whole period).
//! - `encoder_noise` (rad, std): seeded white Gaussian noise on the measured joint angles.
//! - `sensor_lag` (s): first-order lag on the measured GRF (the load cell),
//!   backward-Euler discretised: `y += dt / (lag + dt) * (x - y)`.
//! - `grf_noise` (N, std): seeded white Gaussian noise on the measured GRF, after the lag.
//! - `loadcell_drift` (N), `loadcell_drift_tau` (s): the load cell's zero moving by
//!   `loadcell_drift (1 - exp(-t / loadcell_drift_tau))`, `t` the time since the sensors were
//!   built (counted in GRF readings, one per control period), added after the lag.
//!
//! [`Sensors::measure`] does no allocation and no I/O.

use leg_model::Effects;

use crate::error::SimError;
use crate::plant::PlantState;
use leg_model::rng::Rng;

/// What the controller and the log see at one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Measured {
    /// Measured joint angles, rad.
    pub q: [f64; 2],
    /// Measured joint rates, rad/s.
    pub dq: [f64; 2],
    /// Measured vertical GRF (load cell), N.
    pub grf: f64,
}

/// Sensor model state. Create one per run.
#[derive(Debug, Clone)]
pub struct Sensors {
    delay: usize,
    ring: Vec<([f64; 2], [f64; 2])>,
    head: usize,
    filled: bool,
    encoder_noise: f64,
    grf_noise: f64,
    lag_alpha: f64,
    grf_filtered: Option<f64>,
    zero_drift: f64,
    zero_decay: f64,
    zero_left: f64,
    rng: Rng,
}

impl Sensors {
    /// Sensors with the sensing effects of `effects` at control period `dt` s, noise seeded by
    /// `seed`.
    pub fn new(effects: &Effects, dt: f64, seed: u64) -> Result<Self, SimError> {
        effects.validate()?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(SimError::Parameter {
                name: "control_period",
                reason: "must be positive".into(),
            });
        }
        let periods = effects.state_delay / dt;
        let delay = periods.round();
        if (periods - delay).abs() > 1e-6 * periods.max(1.0) {
            return Err(SimError::Parameter {
                name: "state_delay",
                reason: format!(
                    "{} s is not a whole number of control periods ({dt} s)",
                    effects.state_delay
                ),
            });
        }
        let delay = delay as usize;
        Ok(Self {
            delay,
            ring: vec![([0.0; 2], [0.0; 2]); delay + 1],
            head: 0,
            filled: false,
            encoder_noise: effects.encoder_noise,
            grf_noise: effects.grf_noise,
            lag_alpha: dt / (effects.sensor_lag + dt),
            grf_filtered: None,
            zero_drift: effects.loadcell_drift,
            zero_decay: if effects.loadcell_drift_tau > 0.0 {
                (-dt / effects.loadcell_drift_tau).exp()
            } else {
                0.0
            },
            zero_left: 1.0,
            rng: Rng::new(seed),
        })
    }

    /// The state delay in control periods.
    pub fn delay_periods(&self) -> usize {
        self.delay
    }

    /// Feed the true joint state of this tick; returns the measured angles (rad) and rates
    /// (rad/s): delayed by the state delay, angles with encoder noise.
    ///
    /// Before `delay` states have been seen, the first state fed is returned (the plant starts
    /// at rest, so this is the initial state).
    pub fn joints(&mut self, state: &PlantState) -> ([f64; 2], [f64; 2]) {
        let n = self.ring.len();
        if !self.filled {
            for slot in &mut self.ring {
                *slot = (state.q, state.dq);
            }
            self.filled = true;
        }
        self.ring[self.head] = (state.q, state.dq);
        let oldest = (self.head + 1) % n;
        let (mut q, dq) = self.ring[oldest];
        self.head = oldest;
        if self.encoder_noise > 0.0 {
            q[0] += self.encoder_noise * self.rng.normal();
            q[1] += self.encoder_noise * self.rng.normal();
        }
        (q, dq)
    }

    /// Feed the true vertical GRF (N); returns the load-cell reading (lagged, with noise).
    pub fn grf(&mut self, grf_true: f64) -> f64 {
        let y = match self.grf_filtered {
            None => grf_true,
            Some(y) => y + self.lag_alpha * (grf_true - y),
        };
        self.grf_filtered = Some(y);
        // exp(-t / tau) at this reading's time (the first reading at t = 0).
        let y = if self.zero_drift != 0.0 {
            let z = self.zero_drift * (1.0 - self.zero_left);
            self.zero_left *= self.zero_decay;
            y + z
        } else {
            y
        };
        if self.grf_noise > 0.0 {
            y + self.grf_noise * self.rng.normal()
        } else {
            y
        }
    }

    /// Both at once: [`Sensors::joints`] of `state` and [`Sensors::grf`] of its vertical GRF.
    pub fn measure(&mut self, state: &PlantState) -> Measured {
        let (q, dq) = self.joints(state);
        let grf = self.grf(state.grf[1]);
        Measured { q, dq, grf }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn st(v: f64) -> PlantState {
        PlantState {
            q: [v, -v],
            dq: [2.0 * v, 0.0],
            grf: [0.0, 10.0 * v],
            ..PlantState::default()
        }
    }

    #[test]
    fn delay_shifts_by_whole_periods() {
        let mut e = Effects {
            state_delay: 0.003,
            ..Effects::default()
        };
        let mut s = Sensors::new(&e, 0.001, 1).unwrap();
        assert_eq!(s.delay_periods(), 3);
        let out: Vec<f64> = (0..8).map(|k| s.measure(&st(k as f64)).q[0]).collect();
        assert_eq!(out, vec![0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0]);
        e.state_delay = 0.0025;
        assert!(Sensors::new(&e, 0.001, 1).is_err());
    }

    #[test]
    fn no_effects_pass_through() {
        let mut s = Sensors::new(&Effects::default(), 0.001, 1).unwrap();
        for k in 0..5 {
            let m = s.measure(&st(k as f64));
            assert_eq!(m.q, [k as f64, -(k as f64)]);
            assert_eq!(m.grf, 10.0 * k as f64);
        }
    }

    #[test]
    fn lag_is_first_order() {
        let e = Effects {
            sensor_lag: 0.01,
            ..Effects::default()
        };
        let mut s = Sensors::new(&e, 0.001, 1).unwrap();
        s.measure(&st(0.0));
        let mut y = 0.0;
        for _ in 0..10 {
            y = s.measure(&st(1.0)).grf;
        }
        // After one time constant a first-order lag reaches about 1 - 1/e of the step.
        let expected = 10.0 * (1.0 - (1.0f64 - 1.0 / 11.0).powi(10));
        assert!((y - expected).abs() < 1e-9, "{y} vs {expected}");
        assert!(y > 5.5 && y < 6.8, "{y}");
    }

    #[test]
    fn the_zero_drifts_with_time_at_every_load() {
        let e = Effects {
            loadcell_drift: -2.0,
            loadcell_drift_tau: 0.1,
            ..Effects::default()
        };
        let mut s = Sensors::new(&e, 0.001, 1).unwrap();
        let r: Vec<f64> = (0..300)
            .map(|k| s.grf(if k % 2 == 0 { 0.0 } else { 40.0 }))
            .collect();
        assert_eq!(r[0], 0.0);
        // After one time constant: 1 - 1/e of the drift, whatever the load.
        let want = -2.0 * (1.0 - (-1.0f64).exp());
        assert!((r[100] - want).abs() < 1e-9, "{}", r[100]);
        assert!((r[101] - 40.0 - (-2.0 * (1.0 - (-1.01f64).exp()))).abs() < 1e-9);
    }

    #[test]
    fn noise_is_seeded_and_scaled() {
        let e = Effects {
            encoder_noise: 0.01,
            ..Effects::default()
        };
        let run = |seed| {
            let mut s = Sensors::new(&e, 0.001, seed).unwrap();
            (0..2000)
                .map(|_| s.measure(&st(0.0)).q[0])
                .collect::<Vec<f64>>()
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert_ne!(a, run(4));
        let std = (a.iter().map(|x| x * x).sum::<f64>() / a.len() as f64).sqrt();
        assert!((std - 0.01).abs() < 0.001, "{std}");
    }
}
