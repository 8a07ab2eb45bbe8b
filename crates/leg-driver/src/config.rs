//! The driver's configuration file (`robot.toml`): CAN interface, motors and their models,
//! transmission, limits, load cell, watchdog, estimator, logging, homing, trajectory and
//! simulation settings, plus the robot model (a built-in name, a path, or an inline table).
//!
//! Loading refuses bad files at start with a message naming the field: missing fields and
//! wrong units (from the TOML parser, with the line), limits out of order, unknown motor models.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use leg_model::Robot;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::loadcell::LoadCellConfig;
use crate::protocol::{MotorRanges, ProtocolKind, builtin_motor_models};
use crate::transmission::Transmission;
use crate::units::{Metres, NewtonMetres, RadPerSec, Radians, Seconds};

/// The built-in simulation config (`config/sim.toml`): the seed robot behind the mock bus.
pub const SIM_CONFIG: &str = include_str!("../config/sim.toml");

/// A configuration that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("config {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The TOML does not parse or does not match the schema (the message names line and field).
    #[error("config {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message.
        message: String,
    },
    /// A field has an invalid value.
    #[error("config {path}: field `{field}`: {reason}")]
    Field {
        /// The file.
        path: String,
        /// Dotted path of the field.
        field: String,
        /// What is wrong.
        reason: String,
    },
}

/// Where the robot model comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum RobotSpec {
    /// `"seed"`, or a path to a `leg_model` robot TOML file (relative to the config file).
    Name(String),
    /// The robot model inline.
    Inline(Box<Robot>),
}

/// `[can]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanConfig {
    /// SocketCAN interface name, e.g. `can0`.
    pub interface: String,
}

/// How the PD law is split between host and motor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlMode {
    /// The paper's way: the host computes `tau = Kp (q_d - q) + Kd (dq_d - dq)` and sends it as
    /// feed-forward torque with motor gains `kp = kd = 0`.
    HostPd,
    /// The motor runs the PD on its own encoder: the host sends `p_des, v_des, kp, kd`.
    MotorPd,
}

/// One motor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorConfig {
    /// CAN id of the motor controller (1..=127).
    pub id: u8,
    /// Motor model name: a built-in (`seed`, `mini_cheetah`, `ak80_9` for `mit`;
    /// `rmd_x10_v3_7`, `rmd_x8_pro_9` for `rmdx_v3`) or one from `[motor_models.NAME]`.
    pub model: String,
}

/// `[motors]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorsConfig {
    /// Wire protocol: `mit` or `rmdx_v3` (MyActuator RMD-X, V3 driver, torque command; needs
    /// `control = "host_pd"` and motor models with `torque_constant` and `gear_ratio`).
    pub protocol: ProtocolKind,
    /// Host-side or motor-side PD.
    #[serde(default = "default_control")]
    pub control: ControlMode,
    /// Hip motor.
    pub hip: MotorConfig,
    /// Knee motor (coaxial with the hip, belt to the knee).
    pub knee: MotorConfig,
}

fn default_control() -> ControlMode {
    ControlMode::HostPd
}

/// Limits of one joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    /// Lowest allowed joint angle, rad.
    pub lower: Radians,
    /// Highest allowed joint angle, rad.
    pub upper: Radians,
    /// Largest allowed joint speed, rad/s.
    pub velocity: RadPerSec,
    /// Largest joint torque ever commanded, N m.
    pub torque: NewtonMetres,
}

/// `[limits]`
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    /// Hip joint.
    pub hip: JointLimits,
    /// Knee joint.
    pub knee: JointLimits,
}

/// `[pd]`: joint PD gains (default: the robot model's gains).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdConfig {
    /// Proportional gain, N m/rad.
    pub kp: f64,
    /// Derivative gain, N m s/rad.
    pub kd: f64,
}

/// What stale load-cell data does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StaleAction {
    /// Nothing (the age is logged anyway).
    Ignore,
    /// Set the fault flag in the log.
    Flag,
    /// Flag and go to damping (when the run depends on the load cell).
    Damp,
}

/// `[watchdog]`
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogConfig {
    /// A motor silent for longer than this sends the loop to damping, s.
    #[serde(default = "default_motor_timeout")]
    pub motor_timeout: Seconds,
    /// Time in damping before the motors are switched off, s.
    #[serde(default = "default_grace")]
    pub grace: Seconds,
    /// Motor-side velocity gain used while damping, N m s/rad.
    #[serde(default = "default_damping_kd")]
    pub damping_kd: f64,
    /// Load-cell data older than this is stale, s.
    #[serde(default = "default_loadcell_stale")]
    pub loadcell_stale: Seconds,
    /// What stale load-cell data does.
    #[serde(default = "default_stale_action")]
    pub on_stale_loadcell: StaleAction,
    /// Consecutive ticks with a NaN input before the loop goes to damping.
    #[serde(default = "default_nan_ticks")]
    pub nan_ticks: u32,
}

fn default_motor_timeout() -> Seconds {
    Seconds::si(0.005)
}
fn default_grace() -> Seconds {
    Seconds::si(0.5)
}
fn default_damping_kd() -> f64 {
    1.0
}
fn default_loadcell_stale() -> Seconds {
    Seconds::si(0.05)
}
fn default_stale_action() -> StaleAction {
    StaleAction::Flag
}
fn default_nan_ticks() -> u32 {
    3
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            motor_timeout: default_motor_timeout(),
            grace: default_grace(),
            damping_kd: default_damping_kd(),
            loadcell_stale: default_loadcell_stale(),
            on_stale_loadcell: default_stale_action(),
            nan_ticks: default_nan_ticks(),
        }
    }
}

/// `[estimator]`
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Safetensors model (`grf-mlp/1`); none: run without the learned estimate (NaN in the log).
    #[serde(default)]
    pub model: Option<PathBuf>,
    /// Model-based observers logged next to the learned estimate (`smo`, `momentum`).
    #[serde(default)]
    pub observers: Vec<String>,
}

/// `[log]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    /// MCAP file (overridden by `--log`); none: no log.
    #[serde(default)]
    pub path: Option<PathBuf>,
    /// Records the queue between loop and writer holds, [`LogConfig::QUEUE_RANGE`]: it absorbs
    /// the writer's stalls (a slow disk, a loaded machine); a full queue drops records, which
    /// the run reports (and exits non-zero for).
    #[serde(default = "default_queue")]
    pub queue: usize,
    /// Target MCAP chunk size, bytes, [`LogConfig::CHUNK_RANGE`] (what is lost at most after
    /// `kill -9`; chunks are also closed every 250 records).
    #[serde(default = "default_chunk")]
    pub chunk_size: u64,
    /// Compress chunks with zstd.
    #[serde(default = "default_true")]
    pub compress: bool,
}

fn default_queue() -> usize {
    1 << 16
}
fn default_chunk() -> u64 {
    64 * 1024
}
fn default_true() -> bool {
    true
}

impl LogConfig {
    /// Accepted `log.queue`, records: at least about a second at 1 kHz, at most what fits in
    /// memory comfortably (each record is a few hundred bytes, all allocated and locked at
    /// start).
    pub const QUEUE_RANGE: std::ops::RangeInclusive<usize> = 1024..=262_144;
    /// Accepted `log.chunk_size`, bytes.
    pub const CHUNK_RANGE: std::ops::RangeInclusive<u64> = 1024..=(64 << 20);

    /// Check the numbers are in their ranges; the error names the field (`log.queue`, ...).
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if !Self::QUEUE_RANGE.contains(&self.queue) {
            return Err((
                "log.queue",
                format!(
                    "{} records is not in [{}, {}] (the queue must absorb about a second of writer stalls; each record takes {} bytes of memory)",
                    self.queue,
                    Self::QUEUE_RANGE.start(),
                    Self::QUEUE_RANGE.end(),
                    std::mem::size_of::<crate::record::TickRecord>()
                ),
            ));
        }
        if !Self::CHUNK_RANGE.contains(&self.chunk_size) {
            return Err((
                "log.chunk_size",
                format!(
                    "{} bytes is not in [{}, {}]",
                    self.chunk_size,
                    Self::CHUNK_RANGE.start(),
                    Self::CHUNK_RANGE.end()
                ),
            ));
        }
        Ok(())
    }
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            path: None,
            queue: default_queue(),
            chunk_size: default_chunk(),
            compress: true,
        }
    }
}

/// `[homing]`
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomingConfig {
    /// Time of the joint-space move from the start pose to the trajectory's first pose, s.
    #[serde(default = "default_homing_time")]
    pub time: Seconds,
    /// Rest at the first pose before the trajectory starts, s.
    #[serde(default = "default_settle")]
    pub settle: Seconds,
}

fn default_homing_time() -> Seconds {
    Seconds::si(1.0)
}
fn default_settle() -> Seconds {
    Seconds::si(0.5)
}

impl Default for HomingConfig {
    fn default() -> Self {
        Self {
            time: default_homing_time(),
            settle: default_settle(),
        }
    }
}

/// `[trajectory]`: parameters of the `--trajectory` kinds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryConfig {
    /// Mean (sine), start (cubic) or held hip height, m.
    #[serde(default = "default_h0")]
    pub h0: Metres,
    /// Sine amplitude, m.
    #[serde(default = "default_amplitude")]
    pub amplitude: Metres,
    /// Sine frequency, Hz.
    #[serde(default = "default_frequency")]
    pub frequency: f64,
    /// Cubic target height, m.
    #[serde(default = "default_h1")]
    pub h1: Metres,
    /// Cubic move time, s.
    #[serde(default = "default_move_time")]
    pub move_time: Seconds,
}

fn default_h0() -> Metres {
    Metres::si(0.32)
}
fn default_amplitude() -> Metres {
    Metres::si(0.06)
}
fn default_frequency() -> f64 {
    1.0
}
fn default_h1() -> Metres {
    Metres::si(0.40)
}
fn default_move_time() -> Seconds {
    Seconds::si(1.0)
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        Self {
            h0: default_h0(),
            amplitude: default_amplitude(),
            frequency: default_frequency(),
            h1: default_h1(),
            move_time: default_move_time(),
        }
    }
}

/// `[realtime]`
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the loop thread (1..=99).
    #[serde(default = "default_priority")]
    pub priority: i32,
    /// Control period, s (default: the robot model's).
    #[serde(default)]
    pub period: Option<Seconds>,
}

fn default_priority() -> i32 {
    80
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            priority: default_priority(),
            period: None,
        }
    }
}

/// `[sim]`: settings of `--sim`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Effects injected into the simulated robot, `name=value`.
    #[serde(default)]
    pub effects: Vec<String>,
    /// Seed of the simulator's noise.
    #[serde(default)]
    pub seed: u64,
    /// Simulate the load cell (through the simulator's sensor model).
    #[serde(default = "default_true")]
    pub loadcell: bool,
}

/// The whole file, as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverConfig {
    /// Robot model.
    pub robot: RobotSpec,
    /// CAN bus.
    pub can: CanConfig,
    /// Motors.
    pub motors: MotorsConfig,
    /// Extra motor models by name.
    #[serde(default)]
    pub motor_models: BTreeMap<String, MotorRanges>,
    /// Transmission (gear ratios, directions, zero offsets, knee coupling).
    #[serde(default)]
    pub transmission: Transmission,
    /// Joint limits.
    pub limits: LimitsConfig,
    /// PD gains (default: robot model's).
    #[serde(default)]
    pub pd: Option<PdConfig>,
    /// Load cell (none: no load cell; GRF logged as NaN).
    #[serde(default)]
    pub loadcell: Option<LoadCellConfig>,
    /// Watchdogs.
    #[serde(default)]
    pub watchdog: WatchdogConfig,
    /// Estimators.
    #[serde(default)]
    pub estimator: EstimatorConfig,
    /// Logging.
    #[serde(default)]
    pub log: LogConfig,
    /// Homing.
    #[serde(default)]
    pub homing: HomingConfig,
    /// Trajectory parameters.
    #[serde(default)]
    pub trajectory: TrajectoryConfig,
    /// Real-time settings.
    #[serde(default)]
    pub realtime: RealtimeConfig,
    /// Simulation settings.
    #[serde(default)]
    pub sim: SimConfig,
}

/// A checked configuration with the robot model loaded and motor models resolved.
#[derive(Debug, Clone)]
pub struct Config {
    /// The file as written.
    pub file: DriverConfig,
    /// Where it came from (for messages).
    pub source: String,
    /// The robot model.
    pub robot: Robot,
    /// Ranges of the hip motor's model.
    pub hip_ranges: MotorRanges,
    /// Ranges of the knee motor's model.
    pub knee_ranges: MotorRanges,
    /// PD gains in use.
    pub pd: PdConfig,
    /// Control period, s.
    pub period: f64,
}

impl Config {
    /// Load and check a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_str(&text, &path.display().to_string(), path.parent())
    }

    /// The built-in simulation config.
    pub fn builtin_sim() -> Result<Self, ConfigError> {
        Self::from_str(SIM_CONFIG, "<built-in sim config>", None)
    }

    /// Parse and check config text; `base` resolves relative robot paths.
    pub fn from_str(text: &str, source: &str, base: Option<&Path>) -> Result<Self, ConfigError> {
        let file: DriverConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: source.to_string(),
            message: e.to_string(),
        })?;
        let field = |field: &str, reason: String| ConfigError::Field {
            path: source.to_string(),
            field: field.to_string(),
            reason,
        };
        let robot = match &file.robot {
            RobotSpec::Inline(r) => (**r).clone(),
            RobotSpec::Name(n) if n == "seed" || n == "default" => Robot::seed(),
            RobotSpec::Name(p) => {
                let p = match base {
                    Some(b) if Path::new(p).is_relative() => b.join(p),
                    _ => PathBuf::from(p),
                };
                let t = std::fs::read_to_string(&p)
                    .map_err(|e| field("robot", format!("cannot read {}: {e}", p.display())))?;
                toml::from_str::<Robot>(&t)
                    .map_err(|e| field("robot", format!("{}: {e}", p.display())))?
            }
        };
        robot
            .effects
            .validate()
            .map_err(|e| field("robot.effects", e.to_string()))?;
        let mut models: BTreeMap<String, MotorRanges> = builtin_motor_models()
            .iter()
            .map(|(n, r, _)| (n.to_string(), *r))
            .collect();
        for (name, r) in &file.motor_models {
            r.validate(&format!("motor_models.{name}"))
                .map_err(|e| field(&format!("motor_models.{name}"), e))?;
            models.insert(name.clone(), *r);
        }
        let resolve = |which: &str, m: &MotorConfig| -> Result<MotorRanges, ConfigError> {
            if m.id == 0 || m.id > 127 {
                return Err(field(
                    &format!("motors.{which}.id"),
                    format!("{} is not a motor id (1..=127)", m.id),
                ));
            }
            models.get(&m.model).copied().ok_or_else(|| {
                field(
                    &format!("motors.{which}.model"),
                    format!(
                        "unknown motor model `{}` (known: {})",
                        m.model,
                        models.keys().cloned().collect::<Vec<_>>().join(", ")
                    ),
                )
            })
        };
        let hip_ranges = resolve("hip", &file.motors.hip)?;
        let knee_ranges = resolve("knee", &file.motors.knee)?;
        let kind = file.motors.protocol;
        if !kind.motor_side_gains() && file.motors.control == ControlMode::MotorPd {
            return Err(field(
                "motors.control",
                format!(
                    "motor-side PD is not available with protocol {}: its command carries a torque only; use control = \"host_pd\"",
                    kind.name()
                ),
            ));
        }
        for (which, m, r) in [
            ("hip", &file.motors.hip, &hip_ranges),
            ("knee", &file.motors.knee, &knee_ranges),
        ] {
            kind.check_motor(m.id, r).map_err(|e| {
                let custom = file.motor_models.contains_key(&m.model);
                if e.on_motor {
                    field(&format!("motors.{which}.{}", e.field), e.reason)
                } else if custom {
                    field(&format!("motor_models.{}.{}", m.model, e.field), e.reason)
                } else {
                    field(
                        &format!("motors.{which}.model"),
                        format!(
                            "built-in model `{}` does not fit protocol {}: {}: {}",
                            m.model,
                            kind.name(),
                            e.field,
                            e.reason
                        ),
                    )
                }
            })?;
        }
        if file.motors.hip.id == file.motors.knee.id {
            return Err(field(
                "motors.knee.id",
                format!("same id as motors.hip.id ({})", file.motors.hip.id),
            ));
        }
        for (name, l) in [("hip", &file.limits.hip), ("knee", &file.limits.knee)] {
            let f = |k: &str| format!("limits.{name}.{k}");
            for (k, v) in [
                ("lower", l.lower.get()),
                ("upper", l.upper.get()),
                ("velocity", l.velocity.get()),
                ("torque", l.torque.get()),
            ] {
                if !v.is_finite() {
                    return Err(field(&f(k), "must be finite".into()));
                }
            }
            if l.lower.get() >= l.upper.get() {
                return Err(field(
                    &f("upper"),
                    format!(
                        "limits out of order: lower = {} rad must be below upper = {} rad",
                        l.lower.get(),
                        l.upper.get()
                    ),
                ));
            }
            if l.velocity.get() <= 0.0 {
                return Err(field(&f("velocity"), "must be positive".into()));
            }
            if l.torque.get() <= 0.0 {
                return Err(field(&f("torque"), "must be positive".into()));
            }
        }
        for (name, ax) in [
            ("transmission.hip", &file.transmission.hip),
            ("transmission.knee", &file.transmission.knee),
        ] {
            if !(ax.gear_ratio.is_finite() && ax.gear_ratio > 0.0) {
                return Err(field(
                    &format!("{name}.gear_ratio"),
                    "must be positive".into(),
                ));
            }
            if ax.direction != 1.0 && ax.direction != -1.0 {
                return Err(field(
                    &format!("{name}.direction"),
                    "must be 1 or -1".into(),
                ));
            }
            if !ax.zero_offset.is_finite() {
                return Err(field(
                    &format!("{name}.zero_offset"),
                    "must be finite".into(),
                ));
            }
        }
        if !file.transmission.knee_coupling.is_finite() {
            return Err(field("transmission.knee_coupling", "must be finite".into()));
        }
        let w = &file.watchdog;
        if !(w.motor_timeout.get() > 0.0 && w.motor_timeout.get() < 1.0) {
            return Err(field(
                "watchdog.motor_timeout",
                format!("{} s is not in (0, 1) s", w.motor_timeout.get()),
            ));
        }
        if !(w.grace.get() >= 0.0 && w.grace.get() < 60.0) {
            return Err(field("watchdog.grace", "must be in [0, 60) s".into()));
        }
        if !(w.damping_kd >= 0.0 && w.damping_kd.is_finite()) {
            return Err(field("watchdog.damping_kd", "must be non-negative".into()));
        }
        if let Some(lc) = &file.loadcell
            && (!lc.slope.is_finite() || lc.slope == 0.0)
        {
            return Err(field(
                "loadcell.slope",
                "must be finite and non-zero".into(),
            ));
        }
        file.log.validate().map_err(|(f, why)| field(f, why))?;
        for o in &file.estimator.observers {
            if o != "smo" && o != "momentum" {
                return Err(field(
                    "estimator.observers",
                    format!("unknown observer `{o}` (known: smo, momentum)"),
                ));
            }
        }
        for e in &file.sim.effects {
            let mut fx = leg_model::Effects::default();
            fx.apply_assignment(e)
                .map_err(|err| field("sim.effects", err.to_string()))?;
        }
        let pd = file.pd.unwrap_or(PdConfig {
            kp: robot.gains.kp,
            kd: robot.gains.kd,
        });
        if !(pd.kp >= 0.0 && pd.kd >= 0.0 && pd.kp.is_finite() && pd.kd.is_finite()) {
            return Err(field("pd", "gains must be finite and non-negative".into()));
        }
        let period = file
            .realtime
            .period
            .map(|p| p.get())
            .unwrap_or(robot.control_period);
        if !(1e-4..=0.1).contains(&period) {
            return Err(field(
                "realtime.period",
                format!("{period} s is not in [0.1 ms, 100 ms]"),
            ));
        }
        let h = &file.trajectory;
        for (k, v) in [("h0", h.h0.get()), ("h1", h.h1.get())] {
            if !(v > 0.0 && v < robot.reach()) {
                return Err(field(
                    &format!("trajectory.{k}"),
                    format!("{v} m is not a reachable hip height (0, {})", robot.reach()),
                ));
            }
        }
        Ok(Self {
            file,
            source: source.to_string(),
            robot,
            hip_ranges,
            knee_ranges,
            pd,
            period,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../config/robot.example.toml");

    fn err(text: &str) -> String {
        Config::from_str(text, "t.toml", None)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn shipped_configs_load() {
        let c = Config::builtin_sim().unwrap();
        assert_eq!(c.robot.name, "seed");
        assert_eq!(c.file.watchdog.motor_timeout.get(), 0.05);
        let e = Config::from_str(EXAMPLE, "example", None).unwrap();
        assert_eq!(e.file.watchdog.motor_timeout.get(), 0.005);
        assert_eq!(e.file.can.interface, "can0");
        assert!(e.file.loadcell.is_some());
    }

    #[test]
    fn bad_configs_name_the_field() {
        let missing = EXAMPLE.replace("interface = \"can0\"\n", "");
        let m = err(&missing);
        assert!(m.contains("interface"), "{m}");

        let units = EXAMPLE.replace("motor_timeout = \"5 ms\"", "motor_timeout = \"5 kg\"");
        let m = err(&units);
        assert!(
            m.contains("motor_timeout") && m.contains("wrong unit `kg`"),
            "{m}"
        );

        let order = EXAMPLE.replace("lower = \"-170 deg\"", "lower = \"200 deg\"");
        let m = err(&order);
        assert!(
            m.contains("limits.hip.upper") && m.contains("out of order"),
            "{m}"
        );

        let model = EXAMPLE.replace("model = \"seed\"", "model = \"warp_drive\"");
        let m = err(&model);
        assert!(
            m.contains("motors.hip.model") && m.contains("warp_drive"),
            "{m}"
        );

        let unknown = format!("{EXAMPLE}\n[bogus]\nx = 1\n");
        let m = err(&unknown);
        assert!(m.contains("bogus"), "{m}");

        let custom_bad = format!(
            "{EXAMPLE}\n[motor_models.mine]\np_min = 1.0\np_max = -1.0\nv_min = -1.0\nv_max = 1.0\nt_min = -1.0\nt_max = 1.0\nkp_max = 1.0\nkd_max = 1.0\n"
        );
        let m = err(&custom_bad);
        assert!(
            m.contains("motor_models.mine") && m.contains("p_max"),
            "{m}"
        );
    }

    fn rmdx(example: &str) -> String {
        example
            .replace("protocol = \"mit\"", "protocol = \"rmdx_v3\"")
            .replace("model = \"seed\"", "model = \"rmd_x10_v3_7\"")
    }

    #[test]
    fn rmdx_configs_load_and_bad_ones_name_the_field() {
        let shipped = include_str!("../config/robot.rmdx.example.toml");
        let c = Config::from_str(shipped, "robot.rmdx.example.toml", None).unwrap();
        assert_eq!(c.file.motors.protocol, ProtocolKind::RmdxV3);
        assert_eq!(c.knee_ranges.torque_constant, Some(0.32));
        let c = Config::from_str(&rmdx(EXAMPLE), "t.toml", None).unwrap();
        assert_eq!(c.file.motors.protocol, ProtocolKind::RmdxV3);
        assert_eq!(c.hip_ranges.gear_ratio, Some(7.0));

        let motor_pd = rmdx(EXAMPLE).replace("control = \"host_pd\"", "control = \"motor_pd\"");
        let m = err(&motor_pd);
        assert!(
            m.contains("motors.control") && m.contains("rmdx_v3") && m.contains("host_pd"),
            "{m}"
        );

        let mit_model = EXAMPLE
            .replace("protocol = \"mit\"", "protocol = \"rmdx_v3\"")
            .replacen("model = \"seed\"", "model = \"rmd_x10_v3_7\"", 1);
        let m = err(&mit_model);
        assert!(
            m.contains("motors.knee.model") && m.contains("torque_constant"),
            "{m}"
        );

        let far_id = rmdx(EXAMPLE).replacen("id = 2", "id = 40", 1);
        let m = err(&far_id);
        assert!(m.contains("motors.knee.id") && m.contains("1..=32"), "{m}");

        let custom = format!(
            "{}\n[motor_models.mine]\np_min = -10.0\np_max = 10.0\nv_min = -10.0\nv_max = 10.0\nt_min = -9.0\nt_max = 9.0\nkp_max = 1.0\nkd_max = 1.0\ntorque_constant = 0.3\n",
            rmdx(EXAMPLE).replace("model = \"rmd_x10_v3_7\"", "model = \"mine\"")
        );
        let m = err(&custom);
        assert!(m.contains("motor_models.mine.gear_ratio"), "{m}");
        let fixed = custom.replace(
            "torque_constant = 0.3\n",
            "torque_constant = 0.3\ngear_ratio = 6.0\n",
        );
        let c = Config::from_str(&fixed, "t.toml", None).unwrap();
        assert!((c.knee_ranges.output_torque_per_amp().unwrap() - 1.8).abs() < 1e-12);
        let negative = fixed.replace("gear_ratio = 6.0", "gear_ratio = -6.0");
        let m = err(&negative);
        assert!(m.contains("motor_models.mine.gear_ratio"), "{m}");
    }
}
