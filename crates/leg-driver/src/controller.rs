//! The controller stage of a tick: from the supervisor's mode, the hardware state and the
//! reference to the motor commands and the joint torques they mean. The control laws
//! themselves are the pure functions of [`crate::control`]; this stage picks one per mode:
//!
//! - Homing and Running, `host_pd`: the PD law on the host, `tau = g (Kp (q_d - q) + Kd (dq_d -
//!   dq))` with `g` the soft start's gain ramp, limited in joint and motor torque and sent as
//!   feed-forward torque with zero motor gains; zero torque when the state holds NaN.
//! - Homing and Running, `motor_pd`: targets and transmission-scaled gains for the motors' own
//!   law, bounded so that it stays within the torque limits over the states the motors may see;
//!   with NaN in the state, damping instead.
//! - Damping: the motor-side damping command; a torque-only motor (RMD-X) gets the same law
//!   on the host from its last reply (no torque for a motor silent past the watchdog).
//! - Off (and before the loop): Disable.

use crate::config::{Config, ControlMode};
use crate::control::{
    Limits, damping_command, host_pd, limit_torques, motor_gains, motor_pd_commands, torque_command,
};
use crate::hardware::{Commands, HardwareState};
use crate::protocol::{MotorCommand, MotorRanges};
use crate::record::{Mode, fault};
use crate::safety::{Seen, Steps, Window};
use crate::setpoints::Setpoint;
use crate::transmission::Transmission;

/// What the controller decided for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// What to send.
    pub commands: Commands,
    /// The joint torques the commands mean at the state read (hip, knee), N m.
    pub tau: [f64; 2],
    /// Fault bits ([`fault::TORQUE_CLIPPED`]).
    pub faults: u32,
}

/// The controller's fixed settings.
#[derive(Debug, Clone)]
pub struct Controller {
    control: ControlMode,
    kp: f64,
    kd: f64,
    motor_gains: [(f64, f64); 2],
    steps: [Steps; 2],
    damping_kd: f64,
    limits: Limits,
    transmission: Transmission,
    ranges: [MotorRanges; 2],
    host_damping: [bool; 2],
    timeout_ticks: u64,
    period: f64,
}

impl Controller {
    /// The controller of `config` for motors with value ranges `ranges` (hip, knee), where
    /// `motor_side_gains[i]` tells whether motor `i` runs its own PD law.
    pub fn new(config: &Config, ranges: [MotorRanges; 2], motor_side_gains: [bool; 2]) -> Self {
        let tr = config.file.transmission;
        let period = config.period;
        let w = &config.file.watchdog;
        Self {
            control: config.file.motors.control,
            kp: config.pd.kp,
            kd: config.pd.kd,
            motor_gains: motor_gains(config.pd.kp, config.pd.kd, &tr),
            steps: [
                Steps::of(&config.hip_ranges),
                Steps::of(&config.knee_ranges),
            ],
            damping_kd: w.damping_kd,
            limits: Limits::new(
                &config.file.limits,
                [&config.hip_ranges, &config.knee_ranges],
                &tr,
            ),
            transmission: tr,
            ranges,
            host_damping: motor_side_gains.map(|m| !m),
            timeout_ticks: ((w.motor_timeout.get() / period).round().max(0.0) as u64).max(1),
            period,
        }
    }

    /// The motor-side damping command of the safe stop.
    pub fn damping(&self) -> MotorCommand {
        damping_command(self.damping_kd, &self.limits)
    }

    /// The commands for `mode` at the state `hw`, towards `r` with the gains scaled by `gain`
    /// (0..=1, the soft start's ramp); `state_ok` false when the state holds NaN.
    /// Allocation-free.
    pub fn compute(
        &self,
        mode: Mode,
        hw: &HardwareState,
        r: &Setpoint,
        gain: f64,
        state_ok: bool,
    ) -> ControlOutput {
        match mode {
            Mode::Homing | Mode::Running => match self.control {
                ControlMode::HostPd => self.host_pd(hw, r, gain, state_ok),
                ControlMode::MotorPd if state_ok => self.motor_pd(hw, r, gain),
                ControlMode::MotorPd => {
                    let d = self.damping();
                    ControlOutput {
                        commands: Commands::Motors([d, d]),
                        tau: [0.0; 2],
                        faults: 0,
                    }
                }
            },
            Mode::Damping => self.damp(hw),
            Mode::Off | Mode::Unconfigured | Mode::Inactive => ControlOutput {
                commands: Commands::Disable,
                tau: [0.0; 2],
                faults: 0,
            },
        }
    }

    fn host_pd(&self, hw: &HardwareState, r: &Setpoint, g: f64, state_ok: bool) -> ControlOutput {
        let tau = if state_ok {
            host_pd(hw.q, hw.dq, r.q_d, r.dq_d, g * self.kp, g * self.kd)
        } else {
            [0.0; 2]
        };
        let (tj, tm, clipped) = limit_torques(tau, &self.limits, &self.transmission);
        ControlOutput {
            commands: Commands::Motors([torque_command(tm[0]), torque_command(tm[1])]),
            tau: tj,
            faults: if clipped && state_ok {
                fault::TORQUE_CLIPPED
            } else {
                0
            },
        }
    }

    fn motor_pd(&self, hw: &HardwareState, r: &Setpoint, g: f64) -> ControlOutput {
        let seen = hw.motors.map(|m| Seen {
            pos: m.position,
            vel: m.velocity,
        });
        let windows = [0, 1].map(|i| Window::around(&seen[i], &self.steps[i], self.period));
        let gains = self.motor_gains.map(|(kp, kd)| (g * kp, g * kd));
        let (cmds, tj, clipped) = motor_pd_commands(
            seen,
            r.q_d,
            r.dq_d,
            gains,
            windows,
            [&self.ranges[0], &self.ranges[1]],
            &self.limits,
            &self.transmission,
        );
        ControlOutput {
            commands: Commands::Motors(cmds),
            tau: tj,
            faults: if clipped { fault::TORQUE_CLIPPED } else { 0 },
        }
    }

    #[allow(clippy::needless_range_loop)] // hip/knee arrays indexed in parallel
    fn damp(&self, hw: &HardwareState) -> ControlOutput {
        let d = self.damping();
        let mut tm = [-d.kd * hw.motors[0].velocity, -d.kd * hw.motors[1].velocity];
        let mut cmds = [d, d];
        let host = self.host_damping;
        if host[0] || host[1] {
            // A torque-only protocol (RMD-X): the same damping law on the host, from the last
            // reply, within the joint limits; a motor silent past the watchdog gets no torque.
            for i in 0..2 {
                if hw.motors[i].silent_ticks > self.timeout_ticks || !tm[i].is_finite() {
                    tm[i] = 0.0;
                }
            }
            let want = self.transmission.joint_torques(tm);
            let (_, limited, _) = limit_torques(want, &self.limits, &self.transmission);
            for i in 0..2 {
                if host[i] {
                    tm[i] = limited[i];
                    cmds[i] = torque_command(tm[i]);
                }
            }
        }
        ControlOutput {
            commands: Commands::Motors(cmds),
            tau: self.transmission.joint_torques(tm),
            faults: 0,
        }
    }
}
