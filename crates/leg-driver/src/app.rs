//! Assembling a run from configuration and command-line options: the real robot (SocketCAN,
//! serial load cell) or the simulator behind the mock bus. The binary is a thin layer over
//! [`prepare`] and [`execute`].

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use leg_model::{Trajectory, trajectory};
use thiserror::Error;

use crate::can::CanBus;
use crate::can::mock::{MockBus, MockControl, mock_pair};
use crate::can::socket::SocketBus;
use crate::clock::Clock;
use crate::config::{Config, ConfigError};
use crate::driver::{Driver, DriverError, DriverParts, ExitReason, LoopStats};
use crate::estimators::{EstimatorError, EstimatorSet, ObserverFactory, build_estimators};
use crate::hardware::HardwareInterface;
use crate::hardware::can::CanHardware;
use crate::loadcell::{LoadCell, LoadCellError};
use crate::mcaplog::{LogError, LogProducer, LogReport, LogWriter, start_log};
use crate::reference::{self, Reference};
use crate::rt::{RealtimeStatus, make_realtime};
use crate::sensors::Sensors;
use crate::sim::{LegSimPlant, SimMotorsSetup, SimPlant, SimShared, spawn_sim_motors};

/// Trajectory kinds of `--trajectory`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TrajectoryKind {
    /// One sinusoid of the configured mean, amplitude and frequency, from rest at its top.
    Sine,
    /// Rest-to-rest cubic moves between `h0` and `h1`, back and forth.
    Cubic,
    /// Sinusoids over a grid of amplitudes and frequencies, each from rest at its top, with
    /// rest-to-rest moves between them.
    SineGrid,
    /// Hold `h0`.
    Hold,
    /// A trajectory file ([`crate::reference`]): a hip-height trajectory, or joint references
    /// with `--lifted`.
    File(PathBuf),
}

impl std::str::FromStr for TrajectoryKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "sine" => Self::Sine,
            "cubic" => Self::Cubic,
            "sine-grid" => Self::SineGrid,
            "hold" => Self::Hold,
            _ if s.contains('.') || s.contains('/') || std::path::Path::new(s).exists() => {
                Self::File(PathBuf::from(s))
            }
            _ => {
                return Err(format!(
                    "unknown trajectory `{s}` (sine, cubic, sine-grid, hold, or a trajectory file such as experiment_lifted.toml)"
                ));
            }
        })
    }
}

/// The reference of a run: the trajectory of a named kind, or a trajectory file read and
/// checked ([`check_reference`]). A joint-space file needs `lifted`.
pub fn build_reference(
    cfg: &Config,
    kind: &TrajectoryKind,
    duration: f64,
    lifted: bool,
) -> Result<Reference, AppError> {
    let r = match kind {
        TrajectoryKind::File(path) => {
            let r = reference::load(path).map_err(|e| AppError::Usage(e.to_string()))?;
            if matches!(r, Reference::Joints(_)) && !lifted {
                return Err(AppError::Usage(format!(
                    "--trajectory {}: a joint-space trajectory needs --lifted (the leg held off the ground: with the foot down the joints cannot follow independent references)",
                    path.display()
                )));
            }
            check_reference(cfg, &r, duration)
                .map_err(|e| AppError::Usage(format!("--trajectory {}: {e}", path.display())))?;
            r
        }
        _ => Reference::Height(build_trajectory(cfg, kind.clone(), duration)),
    };
    Ok(r)
}

/// Check a reference against the configured joint limits and the robot's own (the narrower of
/// the two), its rates against the configured velocity limits, and its length against the run's
/// `duration` s, at the control period.
pub fn check_reference(cfg: &Config, r: &Reference, duration: f64) -> Result<(), String> {
    let l = &cfg.file.limits;
    let rb = &cfg.robot;
    let lower = [
        l.hip.lower.get().max(rb.hip.lower),
        l.knee.lower.get().max(rb.knee.lower),
    ];
    let upper = [
        l.hip.upper.get().min(rb.hip.upper),
        l.knee.upper.get().min(rb.knee.upper),
    ];
    let velocity = [l.hip.velocity.get(), l.knee.velocity.get()];
    r.check(rb, cfg.period, duration, lower, upper, velocity)
}

/// Build the hip-height trajectory of `kind` lasting at least `duration` s (a
/// [`TrajectoryKind::File`] is read by [`build_reference`]; here it holds `h0`).
pub fn build_trajectory(cfg: &Config, kind: TrajectoryKind, duration: f64) -> Trajectory {
    let t = &cfg.file.trajectory;
    let h0 = t.h0.get();
    match kind {
        TrajectoryKind::File(_) => Trajectory::Hold { h: h0, duration },
        // From rest at the top (homing goes there): no step in the reference rate, so no
        // torque kick when the motion starts.
        TrajectoryKind::Sine => Trajectory::Sine {
            h0,
            amplitude: t.amplitude.get(),
            frequency: t.frequency,
            phase: trajectory::REST_START,
            duration,
        },
        TrajectoryKind::Hold => Trajectory::Hold { h: h0, duration },
        TrajectoryKind::Cubic => {
            trajectory::shuttle(h0, t.h1.get(), t.move_time.get().max(0.05), 0.5, duration)
        }
        TrajectoryKind::SineGrid => trajectory::session_sine_grid(h0, t.amplitude.get(), duration),
    }
}

/// Options of `leg-driver run` (also its command-line arguments).
#[derive(Debug, Clone, clap::Args)]
pub struct RunOptions {
    /// Driver configuration (robot.toml); with --sim and no --config the built-in sim config.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run against the rapier simulator behind the mock CAN bus (same protocol bytes).
    #[arg(long)]
    pub sim: bool,
    /// With --sim: run as fast as possible instead of real time.
    #[arg(long)]
    pub fast: bool,
    /// Trajectory: sine | cubic | sine-grid | hold, or a trajectory file (TOML, as
    /// `grf-train close-loop` writes its experiments: a hip-height trajectory, or a
    /// `joint_multisine` with --lifted), checked against the joint limits before the start.
    #[arg(long, default_value = "sine")]
    pub trajectory: TrajectoryKind,
    /// The leg lifted: the carriage held on a stop, the foot never touching (joint
    /// identification). With --sim the simulator holds the carriage; on the robot, hoist it
    /// first (the load cell's `nulling = "lifted"` then reads its zero).
    #[arg(long)]
    pub lifted: bool,
    /// Time on the trajectory, s (homing and stopping come on top).
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// MCAP log file.
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Replace an existing log file.
    #[arg(long)]
    pub overwrite: bool,
    /// Estimator model (grf-mlp/1 safetensors); overrides the config.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// With --sim: inject an effect, e.g. knee_coulomb=0.4 (repeatable).
    #[arg(long = "effect")]
    pub effects: Vec<String>,
    /// Do not request SCHED_FIFO and mlockall.
    #[arg(long)]
    pub no_realtime: bool,
    /// Model-based observer logged next to the learned estimate: smo | momentum
    /// (repeatable; replaces the config's estimator.observers).
    #[arg(long = "observer")]
    pub observers: Vec<String>,
    /// A local unix socket an external E-stop script writes to: anything written to it
    /// requests the safe stop (damping, then motors off). Any key on the controlling terminal
    /// does the same when stdin is a terminal.
    #[arg(long)]
    pub stop_socket: Option<PathBuf>,
}

/// Errors of a run.
#[derive(Debug, Error)]
pub enum AppError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Estimators could not be built.
    #[error(transparent)]
    Estimator(#[from] EstimatorError),
    /// Load cell start failed.
    #[error(transparent)]
    LoadCell(#[from] LoadCellError),
    /// Logging failed.
    #[error(transparent)]
    Log(#[from] LogError),
    /// The driver could not start.
    #[error(transparent)]
    Driver(#[from] DriverError),
    /// The CAN bus could not be opened.
    #[error("CAN interface {interface}: {source}")]
    Can {
        /// Interface name.
        interface: String,
        /// The error.
        source: crate::can::CanError,
    },
    /// The simulator could not be built.
    #[error("simulator: {0}")]
    Sim(String),
    /// Options that do not go together.
    #[error("{0}")]
    Usage(String),
}

/// A prepared run: the driver and everything that must live as long as it.
pub struct Prepared<H: HardwareInterface> {
    /// The loop.
    pub driver: Driver<H>,
    /// The log writer thread.
    pub log_writer: Option<LogWriter>,
    /// The log file (removed again when the start fails).
    pub log_path: Option<PathBuf>,
    /// Messages to show before the loop starts (one line each).
    pub notes: Vec<String>,
    /// Simulated motors (simulator runs).
    pub sim: Option<SimHandle>,
    /// The load cell (robot runs).
    pub loadcell: Option<LoadCell>,
    /// Whether to ask for real-time scheduling for the loop thread.
    pub realtime_priority: Option<i32>,
}

/// The simulated motors' thread and its controls.
pub struct SimHandle {
    /// Shared outputs and fault switches.
    pub shared: Arc<SimShared>,
    /// Fault injection on the mock bus.
    pub control: MockControl,
    thread: Option<JoinHandle<()>>,
}

impl SimHandle {
    /// Stop the simulated motors.
    pub fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Either bus, so one driver type serves both runs.
pub enum AnyBus {
    /// SocketCAN.
    Socket(SocketBus),
    /// In-process mock.
    Mock(MockBus),
}

impl CanBus for AnyBus {
    fn send(&mut self, f: &crate::can::CanFrame) -> Result<(), crate::can::CanError> {
        match self {
            AnyBus::Socket(b) => b.send(f),
            AnyBus::Mock(b) => b.send(f),
        }
    }
    fn recv_timeout(
        &mut self,
        t: std::time::Duration,
    ) -> Result<Option<crate::can::CanFrame>, crate::can::CanError> {
        match self {
            AnyBus::Socket(b) => b.recv_timeout(t),
            AnyBus::Mock(b) => b.recv_timeout(t),
        }
    }
    fn state(&self) -> crate::can::BusState {
        match self {
            AnyBus::Socket(b) => b.state(),
            AnyBus::Mock(b) => b.state(),
        }
    }
}

/// Build the simulator run pieces with a given plant (tests pass their own plant); the
/// reference from `opts` ([`build_reference`]).
pub fn prepare_sim_with(
    cfg: Config,
    opts: &RunOptions,
    plant: Box<dyn SimPlant>,
    estimators: EstimatorSet,
    log: Option<LogProducer>,
) -> Result<(Driver<CanHardware<AnyBus>>, SimHandle), AppError> {
    let reference = build_reference(&cfg, &opts.trajectory, opts.duration, opts.lifted)?;
    prepare_sim_following(cfg, opts, reference, plant, estimators, log)
}

/// [`prepare_sim_with`] following `reference`.
fn prepare_sim_following(
    cfg: Config,
    opts: &RunOptions,
    reference: Reference,
    plant: Box<dyn SimPlant>,
    estimators: EstimatorSet,
    log: Option<LogProducer>,
) -> Result<(Driver<CanHardware<AnyBus>>, SimHandle), AppError> {
    let (host, motors, control) = mock_pair(256, cfg.file.sim.seed.wrapping_add(17));
    host.bind_current_thread();
    let shared = Arc::new(SimShared::default());
    let clock = Clock::new(opts.fast);
    let tr = cfg.file.transmission;
    let kind = cfg.file.motors.protocol;
    let setup = SimMotorsSetup {
        bus: motors,
        protocols: [kind.build(cfg.hip_ranges), kind.build(cfg.knee_ranges)],
        ids: [cfg.file.motors.hip.id, cfg.file.motors.knee.id],
        transmission: tr,
        plant,
        period: cfg.period,
        logical_clock: clock.shared(),
        realtime_priority: (!opts.fast && !opts.no_realtime)
            .then_some(cfg.file.realtime.priority.saturating_sub(1)),
        motor_torque: [0.0; 2],
    };
    let thread =
        spawn_sim_motors(setup, shared.clone()).map_err(|e| AppError::Sim(e.to_string()))?;
    let loadcell = cfg.file.sim.loadcell.then(|| shared.loadcell.clone());
    let hardware = CanHardware::new(
        AnyBus::Mock(host),
        [kind.build(cfg.hip_ranges), kind.build(cfg.knee_ranges)],
        &cfg,
        &clock,
    );
    let parts = DriverParts {
        hardware,
        trajectory: reference,
        duration: opts.duration,
        estimators,
        sensors: Sensors {
            loadcell,
            truth: Some(shared.truth.clone()),
        },
        log,
        clock,
        stop: Arc::new(AtomicBool::new(false)),
        config: cfg,
    };
    Ok((
        Driver::new(parts),
        SimHandle {
            shared,
            control,
            thread: Some(thread),
        },
    ))
}

/// Prepare a run from options: config, estimators, log, bus (real or simulated).
pub fn prepare(
    opts: &RunOptions,
    observer_factory: Option<&ObserverFactory>,
) -> Result<Prepared<CanHardware<AnyBus>>, AppError> {
    if opts.fast && !opts.sim {
        return Err(AppError::Usage("--fast needs --sim".into()));
    }
    if !opts.effects.is_empty() && !opts.sim {
        return Err(AppError::Usage("--effect needs --sim".into()));
    }
    if !(opts.duration.is_finite() && opts.duration >= 0.0) {
        return Err(AppError::Usage(
            "--duration must be a non-negative number of seconds".into(),
        ));
    }
    let cfg = match (&opts.config, opts.sim) {
        (Some(p), _) => Config::load(p)?,
        (None, true) => Config::builtin_sim()?,
        (None, false) => {
            return Err(AppError::Usage(
                "--config is required for a robot run (or use --sim)".into(),
            ));
        }
    };
    // A bad trajectory file is refused before anything is started or written.
    let reference = build_reference(&cfg, &opts.trajectory, opts.duration, opts.lifted)?;
    let mut notes = Vec::new();
    let model = opts
        .model
        .clone()
        .or_else(|| cfg.file.estimator.model.clone());
    let observers = if opts.observers.is_empty() {
        &cfg.file.estimator.observers
    } else {
        &opts.observers
    };
    let estimators = build_estimators(&cfg.robot, model.as_deref(), observers, observer_factory)?;
    if let Some(n) = &estimators.note {
        notes.push(n.clone());
    }
    let log_path = opts.log.clone().or_else(|| cfg.file.log.path.clone());
    let observer_names = estimators.observer_names().join(",");
    // The log file is created last, once everything that can fail before the loop has
    // succeeded (a failed start removes it again, see `execute`).
    let start_logging =
        |cfg: &Config| -> Result<(Option<LogProducer>, Option<LogWriter>), AppError> {
            let Some(p) = &log_path else {
                return Ok((None, None));
            };
            let meta = run_metadata(cfg, opts, model.as_deref(), &observer_names)?;
            let (mut prod, writer) = start_log(
                p,
                cfg.file.log.queue,
                cfg.file.log.chunk_size,
                cfg.file.log.compress,
                meta,
                opts.overwrite,
            )?;
            // A --fast run has no deadline: it waits for the writer rather than drop records.
            prod.wait_when_full = opts.fast;
            Ok((Some(prod), Some(writer)))
        };
    if log_path.is_none() {
        notes.push("no --log given: the run is not logged".into());
    }
    let realtime_priority = (!opts.no_realtime && !opts.fast).then_some(cfg.file.realtime.priority);
    if opts.sim {
        let mut robot = cfg.robot.clone();
        for e in cfg.file.sim.effects.iter().chain(opts.effects.iter()) {
            robot
                .effects
                .apply_assignment(e)
                .map_err(|err| AppError::Usage(format!("--effect {e}: {err}")))?;
        }
        let plant = if opts.lifted {
            let q0 = reference
                .first_pose(&robot)
                .map_err(|e| AppError::Usage(format!("--trajectory: {e}")))?;
            notes.push(
                "lifted: the simulated carriage is held on a stop, the foot in the air".into(),
            );
            LegSimPlant::lifted(&robot, q0, cfg.file.sim.seed)
        } else {
            LegSimPlant::new(&robot, reference.first_height(&robot), cfg.file.sim.seed)
        }
        .map_err(|e| AppError::Sim(e.to_string()))?;
        let active = robot.effects.active();
        if !active.is_empty() {
            notes.push(format!(
                "simulated effects: {}",
                active
                    .iter()
                    .map(|(n, v)| format!("{n}={v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
        let (log, log_writer) = start_logging(&cfg)?;
        let prepared =
            prepare_sim_following(cfg, opts, reference, Box::new(plant), estimators, log);
        let (driver, sim) = match prepared {
            Ok(x) => x,
            Err(e) => {
                discard_log(log_writer, log_path.as_deref());
                return Err(e);
            }
        };
        return Ok(Prepared {
            driver,
            log_writer,
            log_path,
            notes,
            sim: Some(sim),
            loadcell: None,
            realtime_priority,
        });
    }
    let bus = SocketBus::open(&cfg.file.can.interface).map_err(|source| AppError::Can {
        interface: cfg.file.can.interface.clone(),
        source,
    })?;
    let loadcell = match &cfg.file.loadcell {
        Some(lc) => Some(LoadCell::start(lc)?),
        None => {
            notes.push("no [loadcell] configured: GRF logged as NaN".into());
            None
        }
    };
    let kind = cfg.file.motors.protocol;
    if opts.lifted {
        notes.push(
            "lifted: the robot must be hoisted with the carriage on its stop and the foot clear of everything it can reach"
                .into(),
        );
    }
    let (log, log_writer) = start_logging(&cfg)?;
    let clock = Clock::Real;
    let hardware = CanHardware::new(
        AnyBus::Socket(bus),
        [kind.build(cfg.hip_ranges), kind.build(cfg.knee_ranges)],
        &cfg,
        &clock,
    );
    let parts = DriverParts {
        hardware,
        trajectory: reference,
        duration: opts.duration,
        estimators,
        sensors: Sensors {
            loadcell: loadcell.as_ref().map(|l| l.latest.clone()),
            truth: None,
        },
        log,
        clock,
        stop: Arc::new(AtomicBool::new(false)),
        config: cfg,
    };
    Ok(Prepared {
        driver: Driver::new(parts),
        log_writer,
        log_path,
        notes,
        sim: None,
        loadcell,
        realtime_priority,
    })
}

/// Finish the writer of a log that holds no run and remove its file.
fn discard_log(writer: Option<LogWriter>, path: Option<&std::path::Path>) {
    if let Some(w) = writer {
        let _ = w.finish(None);
    }
    if let Some(p) = path {
        let _ = std::fs::remove_file(p);
    }
}

/// The run's `run` metadata record: software version, resolved configuration, model file and
/// its SHA-256, wall-clock start, options.
fn run_metadata(
    cfg: &Config,
    opts: &RunOptions,
    model: Option<&std::path::Path>,
    observer_names: &str,
) -> Result<BTreeMap<String, String>, AppError> {
    let mut meta = BTreeMap::new();
    meta.insert("software".into(), "leg-driver".into());
    meta.insert("version".into(), env!("CARGO_PKG_VERSION").into());
    let start = crate::mcaplog::unix_now_ns();
    meta.insert("wall_clock_start_unix_ns".into(), start.to_string());
    meta.insert(
        "wall_clock_start_utc".into(),
        crate::mcaplog::iso_utc(start),
    );
    meta.insert("config_source".into(), cfg.source.clone());
    meta.insert(
        "config".into(),
        toml::to_string(&cfg.file).map_err(|e| {
            AppError::Usage(format!("configuration cannot be written to the log: {e}"))
        })?,
    );
    meta.insert("mode".into(), if opts.sim { "sim" } else { "robot" }.into());
    meta.insert("fast".into(), opts.fast.to_string());
    meta.insert("effects".into(), opts.effects.join(","));
    meta.insert("lifted".into(), opts.lifted.to_string());
    meta.insert(
        "trajectory".into(),
        match &opts.trajectory {
            TrajectoryKind::File(p) => p.display().to_string(),
            k => format!("{k:?}").to_lowercase(),
        },
    );
    meta.insert(
        "model".into(),
        model.map(|m| m.display().to_string()).unwrap_or_default(),
    );
    let sha = match model {
        Some(m) => sha256_file(m)
            .map_err(|e| AppError::Usage(format!("model {}: cannot hash it: {e}", m.display())))?,
        None => String::new(),
    };
    meta.insert("model_sha256".into(), sha);
    meta.insert("observers".into(), observer_names.to_string());
    Ok(meta)
}

/// SHA-256 of a file, lowercase hex.
pub fn sha256_file(path: &std::path::Path) -> std::io::Result<String> {
    use sha2::Digest;
    use std::io::Read;
    let mut f = std::fs::File::open(path)?;
    let mut h = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// What a finished run reports.
#[derive(Debug)]
pub struct Outcome {
    /// Why the loop ended.
    pub exit: ExitReason,
    /// Loop statistics.
    pub stats: LoopStats,
    /// What the log writer reports (written, dropped, lost records; its error), when logging.
    pub log: Option<LogReport>,
    /// Real-time setup result.
    pub realtime: Option<RealtimeStatus>,
}

/// Start the motors, run the loop to its end, finish the log.
pub fn execute<H: HardwareInterface>(
    mut p: Prepared<H>,
    on_note: &mut dyn FnMut(&str),
) -> Result<Outcome, AppError> {
    for n in &p.notes {
        on_note(n);
    }
    if let Err(e) = p.driver.start() {
        // The motors were sent Disable; no log of a run that never ran is left behind (it
        // would also block rerunning the same command).
        if let Some(s) = &mut p.sim {
            s.stop();
        }
        discard_log(p.log_writer.take(), p.log_path.as_deref());
        return Err(e.into());
    }
    on_note("running: Ctrl-C, SIGTERM, SIGHUP or SIGQUIT stops safely (damping, then motors off)");
    let realtime = p.realtime_priority.map(make_realtime);
    if let Some(rt) = &realtime
        && !rt.warning.is_empty()
    {
        on_note(&rt.warning);
    }
    let exit = p.driver.run_guarded();
    let stats = p.driver.stats().clone();
    if let Some(s) = &mut p.sim {
        s.stop();
    }
    if let Some(l) = &mut p.loadcell {
        l.stop();
    }
    // A log that failed is reported in the outcome, not as an error: the run itself ended
    // safely and its summary must still be shown.
    let log = p.log_writer.take().map(|w| w.finish(Some(stats.to_json())));
    Ok(Outcome {
        exit,
        stats,
        log,
        realtime,
    })
}

/// Options of `leg-driver bringup` (also its command-line arguments).
#[derive(Debug, Clone, clap::Args)]
pub struct BringupOptions {
    /// Driver configuration (robot.toml); with --sim and no --config the built-in sim config.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Bring up the simulator behind the mock CAN bus instead of the robot.
    #[arg(long)]
    pub sim: bool,
    /// Seconds of live encoder read-back, motors commanded zero torque with zero gains.
    #[arg(long, default_value_t = 3.0)]
    pub watch: f64,
    /// Set the current pose as the motors' zero (MIT set-zero), after the operator types
    /// `zero`; then read back again.
    #[arg(long)]
    pub set_zero: bool,
    /// Read back only: switch the motors off instead of the soft start into homing.
    #[arg(long)]
    pub no_move: bool,
    /// Do not request SCHED_FIFO and mlockall.
    #[arg(long)]
    pub no_realtime: bool,
    /// As for `run`: a local unix socket whose writes request the safe stop.
    #[arg(long)]
    pub stop_socket: Option<PathBuf>,
}

/// Bring-up of a robot (or the simulator): bus check; Enable and read back the encoders with
/// zero torque and zero gains, printed every 0.1 s against the joint limits and refused when
/// outside them; MIT set-zero only with `--set-zero` and `confirm` returning true; then the
/// soft start (gains ramped from zero at the current pose) into homing and settling, and the
/// safe stop. Lines for the operator go to `out`.
pub fn bringup(
    o: &BringupOptions,
    out: &mut dyn FnMut(&str),
    confirm: &mut dyn FnMut(&str) -> bool,
) -> Result<LoopStats, AppError> {
    if !(o.watch.is_finite() && o.watch > 0.0 && o.watch <= 600.0) {
        return Err(AppError::Usage(
            "--watch must be in (0, 600] seconds".into(),
        ));
    }
    let run = RunOptions {
        config: o.config.clone(),
        sim: o.sim,
        fast: false,
        trajectory: TrajectoryKind::Hold,
        lifted: false,
        duration: 0.0,
        log: None,
        overwrite: false,
        model: None,
        effects: vec![],
        no_realtime: o.no_realtime,
        observers: vec![],
        stop_socket: None,
    };
    let mut p = prepare(&run, None)?;
    let state = p.driver.bus_state();
    match state {
        crate::can::BusState::Active | crate::can::BusState::Warning => {
            out(&format!("bus: {state:?}"))
        }
        _ => {
            return Err(AppError::Usage(format!(
                "bus check: the CAN controller is {state:?} (wiring, termination, bitrate?)"
            )));
        }
    }
    p.driver.start()?;
    out("motors answer; the pose read back is within the joint limits");
    let lim = *p.driver.limits();
    let deg = |x: f64| x.to_degrees();
    let line = |t: f64, q: [f64; 2], dq: [f64; 2]| {
        format!(
            "t {t:5.2} s  hip {:+8.2} deg [{:+.1}, {:+.1}]  knee {:+8.2} deg [{:+.1}, {:+.1}]  rates {:+.2} {:+.2} rad/s",
            deg(q[0]),
            deg(lim.joints[0].lower),
            deg(lim.joints[0].upper),
            deg(q[1]),
            deg(lim.joints[1].lower),
            deg(lim.joints[1].upper),
            dq[0],
            dq[1]
        )
    };
    p.driver
        .read_back(o.watch, 0.1, &mut |t, q, dq| out(&line(t, q, dq)))?;
    if o.set_zero {
        if confirm("set the current pose as the zero of both motors? type `zero` and Enter") {
            p.driver.set_zero()?;
            out("zero set; reading back again");
            p.driver
                .read_back(0.5, 0.1, &mut |t, q, dq| out(&line(t, q, dq)))?;
        } else {
            out("not zeroed");
        }
    }
    let stats = if o.no_move {
        p.driver.disable();
        out("read-back only (--no-move): motors off");
        p.driver.stats().clone()
    } else {
        out("soft start into homing");
        if let Some(prio) = p.realtime_priority {
            let rt = make_realtime(prio);
            if !rt.warning.is_empty() {
                out(&rt.warning);
            }
        }
        p.driver.run_guarded();
        p.driver.stats().clone()
    };
    if let Some(s) = &mut p.sim {
        s.stop();
    }
    Ok(stats)
}
