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
    /// What [`Robot::load`] takes (`"seed"`, `"default"`, `"authors"`, or a path to a
    /// `leg_model` robot `.toml` or a `.urdf` file), a relative path taken relative to the
    /// config file ([`Robot::load_relative`]).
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
    /// Soft start before homing: the pose read back at start is held while the PD gains ramp
    /// from zero to their value over this time, s.
    #[serde(default = "default_soft_start")]
    pub soft_start: Seconds,
    /// Time of the joint-space move from the start pose to the trajectory's first pose, s.
    #[serde(default = "default_homing_time")]
    pub time: Seconds,
    /// Rest at the first pose before the trajectory starts, s.
    #[serde(default = "default_settle")]
    pub settle: Seconds,
}

fn default_soft_start() -> Seconds {
    Seconds::si(0.5)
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
            soft_start: default_soft_start(),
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

/// The message for a robot spec that [`Robot::load_relative`] refuses. A TOML parser message
/// quotes the offending line; a wrong path (say a system file) must not be echoed, so the
/// quoted source lines are left out and only the position and the reason stay.
fn robot_load_error(spec: &str, e: &leg_model::ModelError) -> String {
    use leg_model::ModelError;
    match e {
        ModelError::Toml { path, message } => {
            let kept: Vec<&str> = message
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty() && !l.contains('|'))
                .collect();
            format!(
                "{path} is not a robot model TOML file: {}",
                if kept.is_empty() {
                    "parse error".to_string()
                } else {
                    kept.join(": ")
                }
            )
        }
        ModelError::Io { path, source } => format!("cannot read {path}: {source}"),
        ModelError::InvalidField { field, .. } if field == "robot" => format!(
            "{spec} is not a robot model (expected seed, default, authors, or a .toml or .urdf file)"
        ),
        other => other.to_string(),
    }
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
            RobotSpec::Name(spec) => Robot::load_relative(spec, base)
                .map_err(|e| field("robot", robot_load_error(spec, &e)))?,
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
            check_model(r)
                .map_err(|(f, reason)| field(&format!("motor_models.{name}.{f}"), reason))?;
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
        check_ranges(&file, &robot, [&hip_ranges, &knee_ranges], &pd, period)
            .map_err(|(f, reason)| field(&f, reason))?;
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

/// Documented physical ranges of the numeric fields, SI units. `leg-driver check` (and every
/// run) refuses a value outside them, naming the field. They bound what a leg of this kind can
/// physically use, so a slip of units (mN m for N m, ms for s) or a stray digit is caught.
pub mod range {
    use std::f64::consts::TAU;
    /// `limits.*.lower`, `limits.*.upper`: within one turn either way, rad.
    pub const JOINT_ANGLE: (f64, f64) = (-TAU, TAU);
    /// `limits.*.velocity`: (0, 200] rad/s.
    pub const JOINT_VELOCITY: (f64, f64) = (0.0, 200.0);
    /// `limits.*.torque`: (0, 1000] N m (and at most the joint's motor peak).
    pub const JOINT_TORQUE: (f64, f64) = (0.0, 1000.0);
    /// `pd.kp`: [0, 10000] N m/rad (and in `motor_pd` within the motor model's `kp_max`).
    pub const KP: (f64, f64) = (0.0, 1e4);
    /// `pd.kd`, `watchdog.damping_kd`: [0, 100] N m s/rad (and within the model's `kd_max`
    /// where the motor applies it).
    pub const KD: (f64, f64) = (0.0, 100.0);
    /// `watchdog.motor_timeout`: [one control period, 100 ms], s.
    pub const MOTOR_TIMEOUT_MAX: f64 = 0.1;
    /// `watchdog.loadcell_stale`: (0, 10] s.
    pub const LOADCELL_STALE: (f64, f64) = (0.0, 10.0);
    /// `watchdog.nan_ticks`: 1..=1000 ticks.
    pub const NAN_TICKS: (u32, u32) = (1, 1000);
    /// `realtime.priority`: SCHED_FIFO priorities 1..=99.
    pub const PRIORITY: (i32, i32) = (1, 99);
    /// `homing.time`: (0, 60] s; `homing.settle`, `homing.soft_start`: [0, 60] s.
    pub const HOMING_TIME: (f64, f64) = (0.0, 60.0);
    /// `trajectory.frequency`: (0, 20] Hz.
    pub const FREQUENCY: (f64, f64) = (0.0, 20.0);
    /// `trajectory.move_time`: (0, 600] s.
    pub const MOVE_TIME: (f64, f64) = (0.0, 600.0);
    /// `transmission.*.gear_ratio`: [0.01, 1000].
    pub const GEAR_RATIO: (f64, f64) = (0.01, 1000.0);
    /// `transmission.knee_coupling`: [-5, 5].
    pub const KNEE_COUPLING: (f64, f64) = (-5.0, 5.0);
    /// `transmission.*.zero_offset`: [-100, 100] rad.
    pub const ZERO_OFFSET: (f64, f64) = (-100.0, 100.0);
    /// `loadcell.baud`: 300..=4000000 baud.
    pub const BAUD: (u32, u32) = (300, 4_000_000);
    /// `loadcell.null_samples`: 1..=100000.
    pub const NULL_SAMPLES: (u32, u32) = (1, 100_000);
    /// `loadcell.start_timeout`: (0, 600] s.
    pub const START_TIMEOUT: (f64, f64) = (0.0, 600.0);
    /// `loadcell.slope`: 0 < |slope| <= 1e6 N per count; `bias`, `known_load`: |x| <= 1e6 N.
    pub const LOADCELL_FORCE: f64 = 1e6;
    /// Motor models: |p_min|, |p_max| <= 1e4 rad; |v_min|, |v_max| <= 1e4 rad/s;
    /// `kp_max` <= 1e5 N m/rad; `kd_max` <= 1e3 N m s/rad.
    pub const MODEL_P: f64 = 1e4;
    /// See [`MODEL_P`].
    pub const MODEL_V: f64 = 1e4;
    /// See [`MODEL_P`].
    pub const MODEL_KP: f64 = 1e5;
    /// See [`MODEL_P`].
    pub const MODEL_KD: f64 = 1e3;
    /// A motor model's torque encoding step, at the joint, may be at most this fraction of the
    /// joint's torque limit.
    pub const TORQUE_STEP_FRACTION: f64 = 0.01;
}

type FieldError = (String, String);

/// `lo < v <= hi` (or `lo <= v` when `closed_low`), with a message naming the range.
fn within(
    name: &str,
    v: f64,
    r: (f64, f64),
    closed_low: bool,
    unit: &str,
) -> Result<(), FieldError> {
    let ok = v.is_finite() && (if closed_low { v >= r.0 } else { v > r.0 }) && v <= r.1;
    if ok {
        Ok(())
    } else {
        Err((
            name.to_string(),
            format!(
                "{v} {unit} is outside the physical range {}{}, {}] {unit}",
                if closed_low { "[" } else { "(" },
                r.0,
                r.1
            ),
        ))
    }
}

fn within_int<T: PartialOrd + std::fmt::Display + Copy>(
    name: &str,
    v: T,
    r: (T, T),
) -> Result<(), FieldError> {
    if v >= r.0 && v <= r.1 {
        Ok(())
    } else {
        Err((
            name.to_string(),
            format!("{v} is outside {}..={}", r.0, r.1),
        ))
    }
}

/// Physical ranges of one custom motor model (field names relative to the model).
fn check_model(r: &MotorRanges) -> Result<(), FieldError> {
    for (k, v, lim, unit) in [
        ("p_min", r.p_min, range::MODEL_P, "rad"),
        ("p_max", r.p_max, range::MODEL_P, "rad"),
        ("v_min", r.v_min, range::MODEL_V, "rad/s"),
        ("v_max", r.v_max, range::MODEL_V, "rad/s"),
        ("kp_max", r.kp_max, range::MODEL_KP, "N m/rad"),
        ("kd_max", r.kd_max, range::MODEL_KD, "N m s/rad"),
    ] {
        if v.abs() > lim {
            return Err((
                k.to_string(),
                format!("{v} {unit} is outside the physical range [-{lim}, {lim}] {unit}"),
            ));
        }
    }
    Ok(())
}

/// Every numeric field against its documented range ([`range`]), and the motor models against
/// the limits they must honour. Errors are `(field, reason)`.
fn check_ranges(
    f: &DriverConfig,
    robot: &Robot,
    models: [&MotorRanges; 2],
    pd: &PdConfig,
    period: f64,
) -> Result<(), FieldError> {
    use crate::safety::Steps;
    let tr = &f.transmission;
    for (name, ax) in [
        ("transmission.hip", &tr.hip),
        ("transmission.knee", &tr.knee),
    ] {
        within(
            &format!("{name}.gear_ratio"),
            ax.gear_ratio,
            range::GEAR_RATIO,
            true,
            "",
        )?;
        within(
            &format!("{name}.zero_offset"),
            ax.zero_offset,
            range::ZERO_OFFSET,
            true,
            "rad",
        )?;
    }
    within(
        "transmission.knee_coupling",
        tr.knee_coupling,
        range::KNEE_COUPLING,
        true,
        "",
    )?;
    let joints = [("hip", &f.limits.hip), ("knee", &f.limits.knee)];
    for (n, l) in joints {
        within(
            &format!("limits.{n}.lower"),
            l.lower.get(),
            range::JOINT_ANGLE,
            true,
            "rad",
        )?;
        within(
            &format!("limits.{n}.upper"),
            l.upper.get(),
            range::JOINT_ANGLE,
            true,
            "rad",
        )?;
        within(
            &format!("limits.{n}.velocity"),
            l.velocity.get(),
            range::JOINT_VELOCITY,
            false,
            "rad/s",
        )?;
        within(
            &format!("limits.{n}.torque"),
            l.torque.get(),
            range::JOINT_TORQUE,
            false,
            "N m",
        )?;
    }
    let motors = [("hip", &f.motors.hip), ("knee", &f.motors.knee)];
    let model_field = |i: usize, k: &str| {
        let m = &motors[i].1.model;
        let custom = if f.motor_models.contains_key(m) {
            format!("[motor_models.{m}]")
        } else {
            "built-in".to_string()
        };
        (
            format!("motors.{}.model.{k}", motors[i].0),
            format!("model `{m}` ({custom})"),
        )
    };
    // Torque: the encoding step small against the limit, the limit within the motor's peak.
    let cols = [tr.joint_torques([1.0, 0.0]), tr.joint_torques([0.0, 1.0])];
    for i in 0..2 {
        let step = Steps::of(models[i]).t;
        for (j, (jn, l)) in joints.iter().enumerate() {
            let at_joint = cols[i][j].abs() * step;
            if at_joint > range::TORQUE_STEP_FRACTION * l.torque.get() {
                let (fname, what) = model_field(i, "t_max");
                return Err((
                    fname,
                    format!(
                        "{what}: one step of its 12-bit torque field (t_max - t_min)/4095 is {at_joint:.4} N m at the {jn} joint, more than {}% of limits.{jn}.torque = {} N m (a torque range written in mN m?)",
                        range::TORQUE_STEP_FRACTION * 100.0,
                        l.torque.get()
                    ),
                ));
            }
        }
        let r = models[i];
        let peak = r.t_max.min(-r.t_min).max(0.0) * cols[i][i].abs();
        let (jn, l) = joints[i];
        if l.torque.get() > peak {
            let (_, what) = model_field(i, "t_max");
            return Err((
                format!("limits.{jn}.torque"),
                format!(
                    "{} N m is above what the {jn} motor can apply at the joint ({peak} N m: {what} peak through the transmission)",
                    l.torque.get()
                ),
            ));
        }
    }
    // Angles and speeds the motors' replies can report at the joint limits.
    let lo = [f.limits.hip.lower.get(), f.limits.knee.lower.get()];
    let hi = [f.limits.hip.upper.get(), f.limits.knee.upper.get()];
    for (a, b) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
        let q = [[lo[0], hi[0]][a], [lo[1], hi[1]][b]];
        let m = tr.motor_angles(q);
        for i in 0..2 {
            let r = models[i];
            if !(r.p_min..=r.p_max).contains(&m[i]) {
                let side = if [a, b][i] == 0 { "lower" } else { "upper" };
                let (_, what) = model_field(i, "p_max");
                return Err((
                    format!("limits.{}.{side}", motors[i].0),
                    format!(
                        "at the joint limits the {} motor is at {:.3} rad, outside the position range its replies can report ({what}: [{}, {}] rad)",
                        motors[i].0, m[i], r.p_min, r.p_max
                    ),
                ));
            }
        }
    }
    for (j, (jn, l)) in joints.iter().enumerate() {
        let mut dq = [0.0; 2];
        dq[j] = l.velocity.get();
        let mv = tr.motor_rates(dq);
        for i in 0..2 {
            let r = models[i];
            let vmax = r.v_max.min(-r.v_min);
            if mv[i].abs() > vmax {
                let (_, what) = model_field(i, "v_max");
                return Err((
                    format!("limits.{jn}.velocity"),
                    format!(
                        "{} rad/s makes the {} motor turn at {:.3} rad/s, beyond what its replies can report ({what}: {vmax} rad/s)",
                        l.velocity.get(),
                        motors[i].0,
                        mv[i].abs()
                    ),
                ));
            }
        }
    }
    // Gains: physical, and encodable where the motor applies them.
    within("pd.kp", pd.kp, range::KP, true, "N m/rad")?;
    within("pd.kd", pd.kd, range::KD, true, "N m s/rad")?;
    within(
        "watchdog.damping_kd",
        f.watchdog.damping_kd,
        range::KD,
        true,
        "N m s/rad",
    )?;
    if f.motors.protocol.motor_side_gains() {
        let g = [tr.hip.gear_ratio, tr.knee.gear_ratio];
        for i in 0..2 {
            let r = models[i];
            let (kp_m, kd_m) = (pd.kp / (g[i] * g[i]), pd.kd / (g[i] * g[i]));
            if f.motors.control == ControlMode::MotorPd {
                for (name, v, max, k) in [
                    ("pd.kp", kp_m, r.kp_max, "kp_max"),
                    ("pd.kd", kd_m, r.kd_max, "kd_max"),
                ] {
                    if v > max {
                        let (_, what) = model_field(i, k);
                        return Err((
                            name.to_string(),
                            format!(
                                "{v} at the {} motor (joint gain / gear_ratio^2) is beyond its encodable range ({what}: {k} = {max})",
                                motors[i].0
                            ),
                        ));
                    }
                }
            }
            if f.watchdog.damping_kd > r.kd_max {
                let (_, what) = model_field(i, "kd_max");
                return Err((
                    "watchdog.damping_kd".to_string(),
                    format!(
                        "{} N m s/rad is beyond the {} motor's encodable range ({what}: kd_max = {})",
                        f.watchdog.damping_kd, motors[i].0, r.kd_max
                    ),
                ));
            }
        }
    }
    // Watchdog, real time, homing, trajectory, load cell.
    let w = &f.watchdog;
    within(
        "watchdog.motor_timeout",
        w.motor_timeout.get(),
        (period - 1e-12, range::MOTOR_TIMEOUT_MAX),
        true,
        "s",
    )
    .map_err(|(n, r)| (n, format!("{r} (one control period to 100 ms)")))?;
    within(
        "watchdog.loadcell_stale",
        w.loadcell_stale.get(),
        range::LOADCELL_STALE,
        false,
        "s",
    )?;
    within_int("watchdog.nan_ticks", w.nan_ticks, range::NAN_TICKS)?;
    within_int("realtime.priority", f.realtime.priority, range::PRIORITY)?;
    within(
        "homing.time",
        f.homing.time.get(),
        range::HOMING_TIME,
        false,
        "s",
    )?;
    within(
        "homing.settle",
        f.homing.settle.get(),
        range::HOMING_TIME,
        true,
        "s",
    )?;
    within(
        "homing.soft_start",
        f.homing.soft_start.get(),
        range::HOMING_TIME,
        true,
        "s",
    )?;
    let t = &f.trajectory;
    within(
        "trajectory.frequency",
        t.frequency,
        range::FREQUENCY,
        false,
        "Hz",
    )?;
    within(
        "trajectory.move_time",
        t.move_time.get(),
        range::MOVE_TIME,
        false,
        "s",
    )?;
    let (h0, a) = (t.h0.get(), t.amplitude.get());
    if !(a.is_finite() && a >= 0.0 && h0 - a > 0.0 && h0 + a < robot.reach()) {
        return Err((
            "trajectory.amplitude".to_string(),
            format!(
                "{a} m about h0 = {h0} m leaves the reachable hip heights (0, {}) m",
                robot.reach()
            ),
        ));
    }
    if let Some(lc) = &f.loadcell {
        within_int("loadcell.baud", lc.baud, range::BAUD)?;
        within_int(
            "loadcell.null_samples",
            lc.null_samples,
            range::NULL_SAMPLES,
        )?;
        within(
            "loadcell.start_timeout",
            lc.start_timeout.get(),
            range::START_TIMEOUT,
            false,
            "s",
        )?;
        if lc.slope.abs() > range::LOADCELL_FORCE {
            return Err((
                "loadcell.slope".into(),
                format!("{} N per count is outside 0 < |slope| <= 1e6", lc.slope),
            ));
        }
        for (k, v) in [("bias", lc.bias), ("known_load", lc.known_load)] {
            if !(v.is_finite() && v.abs() <= range::LOADCELL_FORCE) {
                return Err((
                    format!("loadcell.{k}"),
                    format!("{v} N is outside [-1e6, 1e6] N"),
                ));
            }
        }
    }
    if f.can.interface.is_empty() || f.can.interface.len() > 15 {
        return Err((
            "can.interface".into(),
            format!(
                "`{}` is not a network interface name (1 to 15 characters)",
                f.can.interface
            ),
        ));
    }
    Ok(())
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

    #[test]
    fn numbers_outside_their_physical_range_are_refused_naming_the_field() {
        let mn_m = format!(
            "{}\n[motor_models.mnm]\np_min = -12.5\np_max = 12.5\nv_min = -45.0\nv_max = 45.0\nt_min = -45000.0\nt_max = 45000.0\nkp_max = 500.0\nkd_max = 5.0\n",
            EXAMPLE.replacen("model = \"seed\"", "model = \"mnm\"", 1)
        );
        let motor_pd = EXAMPLE.replace("control = \"host_pd\"", "control = \"motor_pd\"");
        let cases: Vec<(String, &str)> = vec![
            (EXAMPLE.replace("kp = 70.0", "kp = 1e9"), "pd.kp"),
            (EXAMPLE.replace("kd = 2.5", "kd = 1e9"), "pd.kd"),
            (motor_pd.replace("kp = 70.0", "kp = 600.0"), "pd.kp"),
            (
                EXAMPLE.replacen("velocity = \"30 rad/s\"", "velocity = 1e9", 1),
                "limits.hip.velocity",
            ),
            (
                EXAMPLE.replacen("lower = \"-170 deg\"", "lower = -1e6", 1),
                "limits.hip.lower",
            ),
            (
                EXAMPLE.replacen("upper = \"160 deg\"", "upper = 1e6", 1),
                "limits.knee.upper",
            ),
            (
                EXAMPLE.replacen("torque = \"13 N m\"", "torque = 1e9", 1),
                "limits.hip.torque",
            ),
            (
                EXAMPLE.replacen("torque = \"13 N m\"", "torque = 50.0", 1),
                "limits.hip.torque",
            ),
            (
                EXAMPLE.replace("damping_kd = 1.0", "damping_kd = 1e9"),
                "watchdog.damping_kd",
            ),
            (
                EXAMPLE.replace("priority = 80", "priority = 0"),
                "realtime.priority",
            ),
            (
                EXAMPLE.replace("priority = 80", "priority = 1000"),
                "realtime.priority",
            ),
            (
                EXAMPLE.replace("loadcell_stale = \"50 ms\"", "loadcell_stale = -1.0"),
                "watchdog.loadcell_stale",
            ),
            (
                EXAMPLE.replace("nan_ticks = 3", "nan_ticks = 0"),
                "watchdog.nan_ticks",
            ),
            (
                EXAMPLE.replace("nan_ticks = 3", "nan_ticks = 4000000000"),
                "watchdog.nan_ticks",
            ),
            (
                EXAMPLE.replace("motor_timeout = \"5 ms\"", "motor_timeout = \"999 ms\""),
                "watchdog.motor_timeout",
            ),
            (
                EXAMPLE.replace("\ntime = \"1 s\"", "\ntime = \"-1 s\""),
                "homing.time",
            ),
            (
                EXAMPLE.replace("amplitude = \"0.06 m\"", "amplitude = \"5 m\""),
                "trajectory.amplitude",
            ),
            (
                EXAMPLE.replace("frequency = 1.0", "frequency = nan"),
                "trajectory.frequency",
            ),
            (
                EXAMPLE.replace("hip = { gear_ratio = 1.0", "hip = { gear_ratio = 1e-9"),
                "transmission.hip.gear_ratio",
            ),
            (
                EXAMPLE.replace("knee_coupling = 1.0", "knee_coupling = 1e9"),
                "transmission.knee_coupling",
            ),
            (
                EXAMPLE.replace("baud = 115200", "baud = 0"),
                "loadcell.baud",
            ),
            (mn_m, "motors.hip.model.t_max"),
        ];
        for (text, name) in cases {
            assert_ne!(text, EXAMPLE, "{name}: the edit did not apply");
            let m = err(&text);
            assert!(m.contains(&format!("field `{name}`")), "{name}: {m}");
        }
    }

    #[test]
    fn a_robot_path_that_is_not_a_robot_file_is_not_echoed() {
        let dir = tempfile::tempdir().unwrap();
        let secret = dir.path().join("secret");
        std::fs::write(&secret, "hunter2:x:0:0:do-not-print:/root:/bin/sh\n").unwrap();
        let text = EXAMPLE.replace(
            "robot = \"seed\"",
            &format!("robot = \"{}\"", secret.display()),
        );
        let m = err(&text);
        assert!(
            m.contains("field `robot`") && m.contains("not a robot model"),
            "{m}"
        );
        assert!(!m.contains("hunter2") && !m.contains("do-not-print"), "{m}");
    }

    #[test]
    fn a_robot_toml_that_does_not_parse_is_not_echoed() {
        let dir = tempfile::tempdir().unwrap();
        let secret = dir.path().join("secret.toml");
        std::fs::write(&secret, "hunter2:x:0:0:do-not-print:/root:/bin/sh\n").unwrap();
        let text = EXAMPLE.replace(
            "robot = \"seed\"",
            &format!("robot = \"{}\"", secret.display()),
        );
        let m = err(&text);
        assert!(
            m.contains("field `robot`") && m.contains("not a robot model TOML file"),
            "{m}"
        );
        assert!(m.contains("line 1"), "{m}");
        assert!(!m.contains("hunter2") && !m.contains("do-not-print"), "{m}");
    }

    /// The authors' URDF, as the leg-model tests read it.
    const URDF: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/peer/canine_leg_left.urdf"
    );

    #[test]
    fn a_urdf_robot_loads_through_robot_load_relative_to_the_config() {
        if !Path::new(URDF).is_file() {
            eprintln!("skipped: {URDF} not present");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        std::fs::copy(URDF, dir.path().join("leg.urdf")).unwrap();
        let text = EXAMPLE.replace("robot = \"seed\"", "robot = \"leg.urdf\"");
        let c = Config::from_str(&text, "robot.toml", Some(dir.path())).unwrap();
        assert_eq!(c.robot, Robot::load(URDF).unwrap());
        // the same file by absolute path, and the built-in the URDF describes
        let text = EXAMPLE.replace("robot = \"seed\"", &format!("robot = \"{URDF}\""));
        assert_eq!(
            Config::from_str(&text, "t.toml", None).unwrap().robot,
            c.robot
        );
        let text = EXAMPLE.replace("robot = \"seed\"", "robot = \"authors\"");
        let authors = Config::from_str(&text, "t.toml", Some(dir.path()))
            .unwrap()
            .robot;
        assert_eq!(authors, Robot::authors());
    }

    #[test]
    fn a_relative_robot_toml_resolves_against_the_config_directory() {
        let dir = tempfile::tempdir().unwrap();
        let mut robot = Robot::seed();
        robot.name = "mine".into();
        robot.save_toml(dir.path().join("mine.toml")).unwrap();
        let text = EXAMPLE.replace("robot = \"seed\"", "robot = \"mine.toml\"");
        let c = Config::from_str(&text, "robot.toml", Some(dir.path())).unwrap();
        assert_eq!(c.robot, robot);
        let m = err(&EXAMPLE.replace("robot = \"seed\"", "robot = \"no-such-robot.toml\""));
        assert!(
            m.contains("field `robot`") && m.contains("cannot read"),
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
            "{}\n[motor_models.mine]\np_min = -10.0\np_max = 10.0\nv_min = -40.0\nv_max = 40.0\nt_min = -20.0\nt_max = 20.0\nkp_max = 1.0\nkd_max = 1.0\ntorque_constant = 0.3\n",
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
