//! Closed-loop runs: the 1 kHz joint PD controller on [`Plant`] + [`Sensors`], and datasets of
//! many runs in parallel (batches of legs in [`PlantBatch`] worlds, one per rayon worker).
//!
//! # Controller
//! Every control period: the desired hip height `h_d(t)` and rate of the trajectory go through
//! [`kinematics::inverse`] / [`kinematics::inverse_velocity`] to reference angles and rates;
//! `tau = Kp (q_d - q_meas) + Kd (dq_d - dq_meas)`, each clipped to its joint's continuous torque
//! limit; `tau` (commanded) goes to the plant, which applies `torque_scale * tau`.
//!
//! Before the first row, the leg stands for [`PRE_ROLL`] s (not logged) so that every run starts
//! settled at its first height.
//!
//! # Rows
//! Row `k` of a run holds the time `t_k`, the *measured* joint state at `t_k` (after state delay
//! and encoder noise), the torque commanded from it, and the GRF over the control period that
//! starts at `t_k` (contact impulse / dt: the force the commanded torque produced), measured
//! (after sensor lag and noise) in `grf` and true in `grf_true`. Columns, in order:
//! `t,q1,q2,dq1,dq2,tau1,tau2,grf,contact,grf_x,z_base,run,h_d,grf_true`. `t` is the time in
//! the dataset (row index * control period; it does not restart per run: use `run`),
//! `z_base` the true base height above the ground at `t_k`, `h_d` the desired hip height.

use leg_log::Log;
use leg_model::{Robot, Trajectory, kinematics};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use rayon::prelude::*;

use crate::error::SimError;
use crate::plant::{Plant, PlantBatch, PlantConfig, PlantState};
use crate::sensors::Sensors;
use leg_model::rng::splitmix64;

/// Column names of simulated logs, in order.
pub const COLUMNS: [&str; 14] = [
    "t", "q1", "q2", "dq1", "dq2", "tau1", "tau2", "grf", "contact", "grf_x", "z_base", "run",
    "h_d", "grf_true",
];

/// Unlogged settling before every run, s: the PD controller holds the first height (with extra
/// damping for the first 80 %) so that the log starts settled, without the landing of the PD
/// sag.
pub const PRE_ROLL: f64 = 0.4;

/// Options of a simulation beyond the robot.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SimOptions {
    /// Solver settings of the plant.
    pub plant: PlantConfig,
}

/// The columns of one or more runs, column-major, in [`COLUMNS`] order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunData {
    /// One vector per column of [`COLUMNS`].
    pub columns: [Vec<f64>; 14],
}

impl RunData {
    fn with_capacity(n: usize) -> Self {
        Self {
            columns: std::array::from_fn(|_| Vec::with_capacity(n)),
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.columns[0].len()
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A column by name.
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        COLUMNS
            .iter()
            .position(|c| *c == name)
            .map(|i| self.columns[i].as_slice())
    }

    /// Convert to the project's log type (moves the data, no copy).
    pub fn into_log(self) -> Result<Log, SimError> {
        Log::from_columns(COLUMNS.iter().map(|c| c.to_string()).zip(self.columns)).map_err(|e| {
            SimError::Parameter {
                name: "log",
                reason: e.to_string(),
            }
        })
    }
}

/// Where a run's logged rows go, one row (in [`COLUMNS`] order) at a time.
trait RowSink {
    fn push_row(&mut self, row: [f64; 14]);
}

impl RowSink for RunData {
    fn push_row(&mut self, row: [f64; 14]) {
        for (c, v) in self.columns.iter_mut().zip(row) {
            c.push(v);
        }
    }
}

/// One planned run's rows of the dataset's columns, filled in order by its controller.
struct RunRows<'a> {
    columns: Vec<&'a mut [f64]>,
    len: usize,
}

impl RowSink for RunRows<'_> {
    fn push_row(&mut self, row: [f64; 14]) {
        for (c, v) in self.columns.iter_mut().zip(row) {
            // The controller logs exactly the planned rows.
            if let Some(cell) = c.get_mut(self.len) {
                *cell = v;
            }
        }
        self.len += 1;
    }
}

impl RunRows<'_> {
    /// The rows filled so far, one slice per column.
    fn filled(&self) -> Vec<&[f64]> {
        let n = self.len;
        self.columns.iter().map(|c| &c[..n.min(c.len())]).collect()
    }
}

/// Seed of run `run` in a dataset seeded with `seed`.
pub fn run_seed(seed: u64, run: usize) -> u64 {
    splitmix64(seed ^ splitmix64(run as u64 + 1))
}

/// Simulate one run of `trajectory` (`trajectory.ticks(dt)` rows) and return its log
/// (run id 0). Sensor noise is seeded by `seed`.
pub fn simulate_run(robot: &Robot, trajectory: &Trajectory, seed: u64) -> Result<Log, SimError> {
    let n = trajectory.ticks(robot.control_period);
    let mut data = RunData::with_capacity(n);
    run_into(
        robot,
        trajectory,
        seed,
        0,
        0,
        n,
        &SimOptions::default(),
        &mut data,
    )?;
    data.into_log()
}

/// The rate of a sampled hip-height reference `h_d` (m, one value per control period `dt` s),
/// m/s: central differences inside, one-sided at the ends (zeros for fewer than two samples).
pub fn reference_rate(h_d: &[f64], dt: f64) -> Vec<f64> {
    let n = h_d.len();
    if n < 2 {
        return vec![0.0; n];
    }
    (0..n)
        .map(|k| {
            let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
            (h_d[b] - h_d[a]) / ((b - a) as f64 * dt)
        })
        .collect()
}

/// Simulate one run (run id 0) that follows an explicit sampled reference: row `k` tracks the
/// desired hip height `h_d[k]` (m above the foot centre) and rate `dh_d[k]` (m/s) through the
/// same PD controller, [`Plant`] and [`Sensors`] as [`simulate_run`], starting settled at
/// `h_d[0]` after the [`PRE_ROLL`]. `h_d.len()` rows; sensor noise seeded by `seed`. Errors when
/// the lengths differ, the reference is empty or not finite, or a height is out of the robot's
/// reachable range.
pub fn simulate_reference(
    robot: &Robot,
    h_d: &[f64],
    dh_d: &[f64],
    seed: u64,
) -> Result<Log, SimError> {
    let mut data = RunData::with_capacity(h_d.len());
    reference_into(robot, h_d, dh_d, seed, &SimOptions::default(), &mut data)?;
    data.into_log()
}

/// [`simulate_reference`] with solver options, appending the rows (run id 0, `t` from 0) to
/// `out`.
pub fn reference_into(
    robot: &Robot,
    h_d: &[f64],
    dh_d: &[f64],
    seed: u64,
    options: &SimOptions,
    out: &mut RunData,
) -> Result<(), SimError> {
    robot.validate()?;
    if h_d.is_empty() {
        return Err(SimError::Parameter {
            name: "h_d",
            reason: "the reference is empty".into(),
        });
    }
    if dh_d.len() != h_d.len() {
        return Err(SimError::Parameter {
            name: "dh_d",
            reason: format!("{} samples, h_d has {}", dh_d.len(), h_d.len()),
        });
    }
    let (lo, hi) = robot.height_range();
    if let Some(k) = h_d
        .iter()
        .position(|h| !(h.is_finite() && *h >= lo && *h <= hi))
    {
        return Err(SimError::Parameter {
            name: "h_d",
            reason: format!(
                "sample {k} is {} m, outside the reachable range [{lo}, {hi}] m",
                h_d[k]
            ),
        });
    }
    if let Some(k) = dh_d.iter().position(|v| !v.is_finite()) {
        return Err(SimError::Parameter {
            name: "dh_d",
            reason: format!("sample {k} is not finite"),
        });
    }
    run_core(
        robot,
        h_d[0],
        |k| (h_d[k], dh_d[k]),
        seed,
        0,
        0,
        h_d.len(),
        options,
        out,
    )
}

/// Simulate `rows` rows of `trajectory` as run `run`, appending to `out`; `t` starts at
/// `row0 * dt`.
#[allow(clippy::too_many_arguments)]
pub fn run_into(
    robot: &Robot,
    trajectory: &Trajectory,
    seed: u64,
    run: usize,
    row0: usize,
    rows: usize,
    options: &SimOptions,
    out: &mut RunData,
) -> Result<(), SimError> {
    trajectory.validate(robot, 0.0)?;
    let dt = robot.control_period;
    run_core(
        robot,
        trajectory.initial_height(),
        trajectory_reference(trajectory, dt),
        seed,
        run,
        row0,
        rows,
        options,
        out,
    )
}

/// The PD controller on Plant + Sensors for `rows` rows, the reference at row `k` given by
/// `reference(k) -> (h_d, dh_d)` (m, m/s), starting settled at hip height `h_start` (m).
#[allow(clippy::too_many_arguments)]
fn run_core(
    robot: &Robot,
    h_start: f64,
    reference: impl Fn(usize) -> (f64, f64),
    seed: u64,
    run: usize,
    row0: usize,
    rows: usize,
    options: &SimOptions,
    out: &mut RunData,
) -> Result<(), SimError> {
    let mut plant = Plant::with_config(robot, h_start, options.plant)?;
    let mut ctl = Controller::new(robot, h_start, reference, seed, run, row0, rows)?;
    while !ctl.done() {
        let tau = ctl.torque(&plant.state())?;
        let next = plant.step(tau);
        ctl.record(&next, out)?;
    }
    Ok(())
}

/// One run's controller and sensors, tick by tick: the [`PRE_ROLL`] at the first height, then
/// `rows` logged rows tracking `reference(k) -> (h_d, dh_d)` (m, m/s). Driven by a [`Plant`] of
/// its own ([`run_core`]) or by a slot of a [`PlantBatch`] ([`simulate_planned`]); the rows
/// are the same either way.
struct Controller<'a, F> {
    reference: F,
    kp: f64,
    kd: f64,
    limits: [f64; 2],
    dt: f64,
    robot: &'a Robot,
    q_start: [f64; 2],
    pre_roll: usize,
    /// Ticks done (pre-roll included).
    k: usize,
    rows: usize,
    row0: usize,
    run: usize,
    sensors: Sensors,
    /// What the tick in progress logs beside the plant's next state: `q, dq, tau, h_d, z`.
    pending: ([f64; 2], [f64; 2], [f64; 2], f64, f64),
}

impl<'a, F: Fn(usize) -> (f64, f64)> Controller<'a, F> {
    fn new(
        robot: &'a Robot,
        h_start: f64,
        reference: F,
        seed: u64,
        run: usize,
        row0: usize,
        rows: usize,
    ) -> Result<Self, SimError> {
        let dt = robot.control_period;
        Ok(Self {
            reference,
            kp: robot.gains.kp,
            kd: robot.gains.kd,
            limits: [robot.hip.torque_limit, robot.knee.torque_limit],
            dt,
            robot,
            q_start: kinematics::inverse(robot, h_start)?,
            pre_roll: (PRE_ROLL / dt).round() as usize,
            k: 0,
            rows,
            row0,
            run,
            sensors: Sensors::new(&robot.effects, dt, seed)?,
            pending: Default::default(),
        })
    }

    /// True when every row is logged.
    fn done(&self) -> bool {
        self.k >= self.pre_roll + self.rows
    }

    /// The commanded torque for the next tick from the plant's current true `state`, N m.
    fn torque(&mut self, state: &PlantState) -> Result<[f64; 2], SimError> {
        let (kp, limits) = (self.kp, self.limits);
        let mut tau = [0.0; 2];
        if self.k < self.pre_roll {
            // Settle the PD sag before the log starts: extra damping first, nominal gains last.
            let kd_k = if 5 * self.k < 4 * self.pre_roll {
                2.0 * self.kd
            } else {
                self.kd
            };
            for j in 0..2 {
                let u = kp * (self.q_start[j] - state.q[j]) - kd_k * state.dq[j];
                tau[j] = u.clamp(-limits[j], limits[j]);
            }
            return Ok(tau);
        }
        let (h_d, dh_d) = (self.reference)(self.k - self.pre_roll);
        let q_d = kinematics::inverse(self.robot, h_d)?;
        let dq_d = kinematics::inverse_velocity(self.robot, h_d, dh_d)?;
        let (q, dq) = self.sensors.joints(state);
        for j in 0..2 {
            let u = kp * (q_d[j] - q[j]) + self.kd * (dq_d[j] - dq[j]);
            tau[j] = u.clamp(-limits[j], limits[j]);
        }
        self.pending = (q, dq, tau, h_d, state.z);
        Ok(tau)
    }

    /// Take the plant's state `next` after the tick that [`Controller::torque`] commanded, and
    /// log its row (past the pre-roll) into `out`.
    fn record(&mut self, next: &PlantState, out: &mut impl RowSink) -> Result<(), SimError> {
        let k = self.k;
        self.k += 1;
        if k < self.pre_roll {
            return Ok(());
        }
        let run = self.run;
        if !(next.z.is_finite()
            && next.q.iter().chain(next.dq.iter()).all(|v| v.is_finite())
            && next.grf.iter().all(|v| v.is_finite()))
        {
            return Err(SimError::Diverged {
                run,
                t: next.t,
                what: "state not finite",
            });
        }
        if next.z < 0.0 || next.z > 10.0 {
            return Err(SimError::Diverged {
                run,
                t: next.t,
                what: "base height out of range",
            });
        }
        let (q, dq, tau, h_d, z) = self.pending;
        let grf = self.sensors.grf(next.grf[1]);
        let row = [
            (self.row0 + k - self.pre_roll) as f64 * self.dt,
            q[0],
            q[1],
            dq[0],
            dq[1],
            tau[0],
            tau[1],
            grf,
            if next.contact { 1.0 } else { 0.0 },
            next.grf[0],
            z,
            run as f64,
            h_d,
            next.grf[1],
        ];
        out.push_row(row);
        Ok(())
    }
}

/// Simulate `trajectories` as runs `0..` (run `i` seeded by [`run_seed`]`(seed, i)`) in
/// parallel with rayon and return exactly `samples` rows: whole runs in order, the last one cut.
/// The result does not depend on the number of threads. Errors when the trajectories give fewer
/// than `samples` rows.
pub fn simulate_dataset(
    robot: &Robot,
    trajectories: &[Trajectory],
    seed: u64,
    samples: usize,
) -> Result<Log, SimError> {
    simulate_dataset_with(
        robot,
        trajectories,
        seed,
        samples,
        &SimOptions::default(),
        |_| {},
    )?
    .into_log()
}

/// One planned run of a dataset: which trajectory, its first row in the dataset, its rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlannedRun {
    /// Index of the trajectory (and run id).
    pub run: usize,
    /// First row of this run in the dataset.
    pub row0: usize,
    /// Rows of this run (the last run may be cut).
    pub rows: usize,
}

/// Plan a dataset of exactly `samples` rows from `trajectories` at period `dt` s: whole runs in
/// order, the last one cut. Errors when the trajectories give fewer rows.
pub fn plan_dataset(
    trajectories: &[Trajectory],
    dt: f64,
    samples: usize,
) -> Result<Vec<PlannedRun>, SimError> {
    let mut plan = Vec::new();
    let mut total = 0usize;
    for (i, tr) in trajectories.iter().enumerate() {
        if total >= samples {
            break;
        }
        let n = tr.ticks(dt).min(samples - total);
        plan.push(PlannedRun {
            run: i,
            row0: total,
            rows: n,
        });
        total += n;
    }
    if total < samples {
        return Err(SimError::NotEnoughSamples {
            requested: samples,
            available: total,
        });
    }
    Ok(plan)
}

/// [`simulate_dataset`] with solver options, returning the raw columns; `progress(rows)` is
/// called (from worker threads) as each run finishes.
pub fn simulate_dataset_with(
    robot: &Robot,
    trajectories: &[Trajectory],
    seed: u64,
    samples: usize,
    options: &SimOptions,
    progress: impl Fn(usize) + Sync,
) -> Result<RunData, SimError> {
    let plan = plan_dataset(trajectories, robot.control_period, samples)?;
    simulate_planned(robot, trajectories, &plan, seed, options, progress)
}

/// Legs per rapier world in [`simulate_planned`]: enough to share the pipeline's per-step work
/// (`cargo bench -p leg-sim` times the batch sizes against each other).
pub const BATCH_LEGS: usize = 12;

/// Simulate the planned runs `plan` (a plan from [`plan_dataset`] or a slice of one) in
/// parallel; the rows are the same as those rows of the whole dataset.
///
/// Each rayon worker steps up to [`BATCH_LEGS`] runs together in one [`PlantBatch`] and takes
/// the next planned run whenever one of them finishes, so the workers stay busy to the end of
/// the plan. A leg in a batch computes what a [`Plant`] of its own does, bit for bit, so the
/// result depends neither on the number of threads nor on the batch size.
pub fn simulate_planned(
    robot: &Robot,
    trajectories: &[Trajectory],
    plan: &[PlannedRun],
    seed: u64,
    options: &SimOptions,
    progress: impl Fn(usize) + Sync,
) -> Result<RunData, SimError> {
    let stop = AtomicBool::new(false);
    simulate_planned_batched(
        robot,
        trajectories,
        plan,
        seed,
        options,
        BATCH_LEGS,
        &stop,
        progress,
    )
}

/// [`simulate_planned`] with `legs` legs per world (at least 1), stoppable from another
/// thread: setting `stop` makes the workers end within one control period of simulated time
/// and the call return [`SimError::Stopped`].
#[allow(clippy::too_many_arguments)]
pub fn simulate_planned_batched(
    robot: &Robot,
    trajectories: &[Trajectory],
    plan: &[PlannedRun],
    seed: u64,
    options: &SimOptions,
    legs: usize,
    stop: &AtomicBool,
    progress: impl Fn(usize) + Sync,
) -> Result<RunData, SimError> {
    simulate_planned_streamed(
        robot,
        trajectories,
        plan,
        seed,
        options,
        legs,
        stop,
        |p, _| progress(p.rows),
    )
}

/// [`simulate_planned_batched`] that also hands each run's rows to `finished(run, columns)`
/// (one slice per column of [`COLUMNS`]) as soon as the run is done (called from the worker
/// threads, in completion order, each run once; `run.row0` places the rows in the dataset): a
/// consumer can write them out while the other runs are simulated. Setting `stop` from
/// `finished` ends the simulation as from any other thread.
///
/// The runs' controllers write their rows straight into the dataset's columns (allocated once,
/// each run its own rows of them): no copy at the end.
#[allow(clippy::too_many_arguments)]
pub fn simulate_planned_streamed(
    robot: &Robot,
    trajectories: &[Trajectory],
    plan: &[PlannedRun],
    seed: u64,
    options: &SimOptions,
    legs: usize,
    stop: &AtomicBool,
    finished: impl Fn(&PlannedRun, &[&[f64]]) + Sync,
) -> Result<RunData, SimError> {
    robot.validate()?;
    for p in plan {
        let trajectory = trajectories.get(p.run).ok_or(SimError::Parameter {
            name: "plan",
            reason: format!("run {} has no trajectory", p.run),
        })?;
        trajectory.validate(robot, 0.0)?;
    }
    // Every thread gets runs; no world has more slots than its share of the plan.
    let workers = rayon::current_num_threads().min(plan.len()).max(1);
    let legs = legs.min(plan.len().div_ceil(workers)).max(1);
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let total = plan.iter().map(|p| p.rows).sum();
    // Zeroed pages come from the OS untouched: each run's worker touches its own rows first.
    let mut out = RunData {
        columns: std::array::from_fn(|_| vec![0.0; total]),
    };
    let done: Vec<Vec<(usize, Result<(), SimError>)>> = {
        let mut runs: Vec<Vec<&mut [f64]>> = plan.iter().map(|_| Vec::with_capacity(14)).collect();
        for col in out.columns.iter_mut() {
            let mut rest: &mut [f64] = col;
            for (rows, p) in runs.iter_mut().zip(plan) {
                let (head, tail) = std::mem::take(&mut rest).split_at_mut(p.rows);
                rows.push(head);
                rest = tail;
            }
        }
        let runs: Vec<Mutex<Option<RunRows<'_>>>> = runs
            .into_iter()
            .map(|columns| Mutex::new(Some(RunRows { columns, len: 0 })))
            .collect();
        (0..workers)
            .into_par_iter()
            .map(|_| {
                batch_worker(
                    robot,
                    trajectories,
                    plan,
                    &runs,
                    seed,
                    options,
                    legs,
                    &next,
                    &failed,
                    stop,
                    &finished,
                )
            })
            .collect()
    };
    if stop.load(Ordering::Relaxed) {
        return Err(SimError::Stopped);
    }
    let mut parts: Vec<Option<Result<(), SimError>>> = (0..plan.len()).map(|_| None).collect();
    for (i, r) in done.into_iter().flatten() {
        parts[i] = Some(r);
    }
    // Runs are taken in plan order, and none is started after a failure: every run before the
    // first failed one has finished, so its error is the one a serial loop would meet first.
    for (part, p) in parts.into_iter().zip(plan) {
        part.unwrap_or(Err(SimError::Parameter {
            name: "plan",
            reason: format!("run {} was not simulated", p.run),
        }))?;
    }
    Ok(out)
}

/// The reference of row `k` of a run following `trajectory` at period `dt` s: `(h_d, dh_d)`.
fn trajectory_reference(trajectory: &Trajectory, dt: f64) -> impl Fn(usize) -> (f64, f64) + '_ {
    move |k| trajectory.sample(k as f64 * dt)
}

/// One worker of [`simulate_planned_streamed`]: takes runs from `next` (plan indices) into the
/// free slots of its batch until the plan is done or a run failed, handing each finished run to
/// `finished`; returns `(plan index, outcome)` of the runs it took.
#[allow(clippy::too_many_arguments)]
fn batch_worker<'a>(
    robot: &Robot,
    trajectories: &[Trajectory],
    plan: &[PlannedRun],
    runs: &[Mutex<Option<RunRows<'a>>>],
    seed: u64,
    options: &SimOptions,
    legs: usize,
    next: &AtomicUsize,
    failed: &AtomicBool,
    stop: &AtomicBool,
    finished: &(impl Fn(&PlannedRun, &[&[f64]]) + Sync),
) -> Vec<(usize, Result<(), SimError>)> {
    let dt = robot.control_period;
    let mut out = Vec::new();
    let mut batch = match PlantBatch::new(robot, options.plant, legs) {
        Ok(b) => b,
        Err(e) => {
            failed.store(true, Ordering::Relaxed);
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i < plan.len() {
                out.push((i, Err(e)));
            }
            return out;
        }
    };
    let mut slots: Vec<Option<(usize, Controller<'_, _>, RunRows<'a>)>> =
        (0..legs).map(|_| None).collect();
    loop {
        for (s, slot) in slots.iter_mut().enumerate() {
            if slot.is_some() || failed.load(Ordering::Relaxed) {
                continue;
            }
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(p) = plan.get(i) else { continue };
            // Checked for every run before the workers start.
            let Some(tr) = trajectories.get(p.run) else {
                continue;
            };
            let Some(rows) = runs
                .get(i)
                .and_then(|r| r.lock().unwrap_or_else(|e| e.into_inner()).take())
            else {
                continue;
            };
            let h0 = tr.initial_height();
            let started = batch.insert(s, h0).and_then(|_| {
                Controller::new(
                    robot,
                    h0,
                    trajectory_reference(tr, dt),
                    run_seed(seed, p.run),
                    p.run,
                    p.row0,
                    p.rows,
                )
            });
            match started {
                Ok(ctl) => *slot = Some((i, ctl, rows)),
                Err(e) => {
                    failed.store(true, Ordering::Relaxed);
                    batch.remove(s);
                    out.push((i, Err(e)));
                }
            }
        }
        if slots.iter().all(Option::is_none) || stop.load(Ordering::Relaxed) {
            return out;
        }
        for (s, slot) in slots.iter_mut().enumerate() {
            let Some((i, ctl, _)) = slot else { continue };
            let state = batch.state(s).unwrap_or_default();
            match ctl.torque(&state) {
                Ok(tau) => batch.set_torque(s, tau),
                Err(e) => {
                    failed.store(true, Ordering::Relaxed);
                    out.push((*i, Err(e)));
                    batch.remove(s);
                    *slot = None;
                }
            }
        }
        batch.step();
        for (s, slot) in slots.iter_mut().enumerate() {
            let Some((i, ctl, data)) = slot else { continue };
            let state = batch.state(s).unwrap_or_default();
            let done = match ctl.record(&state, data) {
                Ok(()) if ctl.done() => Ok(()),
                Ok(()) => continue,
                Err(e) => Err(e),
            };
            match &done {
                Ok(()) => finished(&plan[*i], &data.filled()),
                Err(_) => failed.store(true, Ordering::Relaxed),
            }
            out.push((*i, done));
            batch.remove(s);
            *slot = None;
        }
    }
}
