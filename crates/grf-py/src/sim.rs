//! Bindings: sim (the rapier leg simulator).
//!
//! - `simulate(robot, trajectory, samples=None, seed=0, effects=None, runs=None,
//!   joint_margin=0.0, progress=None, out=None, overwrite=False)` ->
//!   `{column: float64 array}` in the measured-log column order
//!   (`t,q1,q2,dq1,dq2,tau1,tau2,grf,contact,grf_x,z_base,run,h_d,grf_true`). `trajectory` is a
//!   set name (`sine-grid`, `random`, `cubic`, `mix`) or a list of trajectory dicts
//!   (`{"kind": "sine", "h0", "amplitude", "frequency", "phase" (rad, optional, 0), "duration"}`, `{"kind": "cubic", "from",
//!   "to", "move_time", "hold"}`, `{"kind": "hold", "h", "duration"}`, `{"kind": "sequence",
//!   "parts": [...]}`; SI units). `samples=None` takes every row of a list (required for a set
//!   name). `effects` (dict) is applied on top of the robot's own. `runs=(start, stop)`
//!   simulates only those planned runs (same rows as in the whole dataset). `progress`, a
//!   callable, is called with the rows of the runs finished since its last call (for progress
//!   bars); Ctrl-C (or an exception from `progress`) stops the simulation and is raised.
//!   `out=PATH` (`.csv` or `.npz`) also writes the log there, atomically as `write_log` does,
//!   straight from the simulated columns (an `.npz` while simulating: each run as it finishes);
//!   its format, that it does not exist unless `overwrite=True` and (`.npz`) that its folder
//!   can be written are checked before simulating.
//!   `joint_margin` (rad) plans a set's motions for joints that stay that far off their stops
//!   (`leg_sim::trajectory_set_within`); the simulated robot keeps its stops.
//!   The GIL is released while simulating; the columns move into numpy without a copy.
//! - `simulate_reference(robot, h_d, dh_d=None, seed=0, effects=None)` -> the same columns for
//!   one run (run id 0, `t` from 0) that tracks the sampled hip-height reference `h_d` (m above
//!   the foot centre, one value per control period; float64 array-like) with rate `dh_d` (m/s;
//!   central differences of `h_d` when None), starting settled at `h_d[0]`. Same PD, plant and
//!   sensors as `simulate`; GIL released.
//! - `simulate_lifted(robot, q1_d, q2_d, dq1_d=None, dq2_d=None, seed=0, effects=None)` -> the
//!   same columns for the lifted leg (carriage held, foot in the air) tracking joint references
//!   (rad, one per control period); GIL released.
//! - `simulation_plan(robot, trajectory, samples=None, seed=0, effects=None, joint_margin=0.0)`
//!   -> rows of each planned run.
//! - `trajectory_set(robot, name, samples, seed=0, joint_margin=0.0)` -> the set's trajectories
//!   as dicts.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use leg_model::{Robot, Trajectory};
use leg_sim::{PlannedRun, SimError, SimOptions};
use numpy::{AllowTypeChange, PyArray1, PyArrayLike1};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::model::{PyRobot, effects_from_dict};

fn sim_err(e: SimError) -> PyErr {
    match e {
        SimError::Model(m) => crate::model::model_err(m),
        other => PyValueError::new_err(other.to_string()),
    }
}

fn field(d: &Bound<'_, PyDict>, at: &str, name: &str) -> PyResult<f64> {
    let v = d
        .get_item(name)?
        .ok_or_else(|| PyValueError::new_err(format!("{at}: missing field `{name}`")))?;
    v.extract::<f64>()
        .map_err(|_| PyValueError::new_err(format!("{at}: field `{name}` must be a number")))
}

/// An optional number field: `default` when absent.
fn field_or(d: &Bound<'_, PyDict>, at: &str, name: &str, default: f64) -> PyResult<f64> {
    if d.get_item(name)?.is_none() {
        return Ok(default);
    }
    field(d, at, name)
}

fn trajectory_from_dict(obj: &Bound<'_, PyAny>, at: &str) -> PyResult<Trajectory> {
    let d = obj
        .cast::<PyDict>()
        .map_err(|_| PyValueError::new_err(format!("{at}: a trajectory must be a dict")))?;
    let kind: String = d
        .get_item("kind")?
        .ok_or_else(|| PyValueError::new_err(format!("{at}: missing field `kind`")))?
        .extract()
        .map_err(|_| PyValueError::new_err(format!("{at}: `kind` must be a string")))?;
    Ok(match kind.as_str() {
        "sine" => Trajectory::Sine {
            h0: field(d, at, "h0")?,
            amplitude: field(d, at, "amplitude")?,
            frequency: field(d, at, "frequency")?,
            phase: field_or(d, at, "phase", 0.0)?,
            duration: field(d, at, "duration")?,
        },
        "cubic" => Trajectory::Cubic {
            from: field(d, at, "from")?,
            to: field(d, at, "to")?,
            move_time: field(d, at, "move_time")?,
            hold: field(d, at, "hold")?,
        },
        "hold" => Trajectory::Hold {
            h: field(d, at, "h")?,
            duration: field(d, at, "duration")?,
        },
        "sequence" => {
            let parts = d
                .get_item("parts")?
                .ok_or_else(|| PyValueError::new_err(format!("{at}: missing field `parts`")))?;
            let parts = parts
                .cast::<PyList>()
                .map_err(|_| PyValueError::new_err(format!("{at}: `parts` must be a list")))?;
            let mut out = Vec::with_capacity(parts.len());
            for (i, p) in parts.iter().enumerate() {
                out.push(trajectory_from_dict(&p, &format!("{at}.parts[{i}]"))?);
            }
            Trajectory::Sequence(out)
        }
        other => {
            return Err(PyValueError::new_err(format!(
                "{at}: unknown kind `{other}` (sine, cubic, hold, sequence)"
            )));
        }
    })
}

fn trajectory_to_dict<'py>(py: Python<'py>, t: &Trajectory) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    match t {
        Trajectory::Sine {
            h0,
            amplitude,
            frequency,
            phase,
            duration,
        } => {
            d.set_item("kind", "sine")?;
            d.set_item("h0", h0)?;
            d.set_item("amplitude", amplitude)?;
            d.set_item("frequency", frequency)?;
            d.set_item("phase", phase)?;
            d.set_item("duration", duration)?;
        }
        Trajectory::Cubic {
            from,
            to,
            move_time,
            hold,
        } => {
            d.set_item("kind", "cubic")?;
            d.set_item("from", from)?;
            d.set_item("to", to)?;
            d.set_item("move_time", move_time)?;
            d.set_item("hold", hold)?;
        }
        Trajectory::Hold { h, duration } => {
            d.set_item("kind", "hold")?;
            d.set_item("h", h)?;
            d.set_item("duration", duration)?;
        }
        Trajectory::Sequence(parts) => {
            d.set_item("kind", "sequence")?;
            let list = PyList::empty(py);
            for p in parts {
                list.append(trajectory_to_dict(py, p)?)?;
            }
            d.set_item("parts", list)?;
        }
    }
    Ok(d)
}

/// The robot (with extra effects) and the planned dataset.
fn prepare(
    robot: &PyRobot,
    trajectory: &Bound<'_, PyAny>,
    samples: Option<usize>,
    seed: u64,
    effects: Option<&Bound<'_, PyDict>>,
    joint_margin: f64,
) -> PyResult<(Robot, Vec<Trajectory>, Vec<PlannedRun>)> {
    let mut r = robot.inner.clone();
    if let Some(e) = effects {
        r.effects = effects_from_dict(r.effects, e)?;
    }
    r.validate().map_err(crate::model::model_err)?;
    let dt = r.control_period;
    let trajectories = if let Ok(name) = trajectory.extract::<String>() {
        let samples = samples.ok_or_else(|| {
            PyValueError::new_err(format!(
                "samples is required with the trajectory set `{name}`"
            ))
        })?;
        leg_sim::trajectory_set_within(&r, &name, samples, seed, joint_margin).map_err(sim_err)?
    } else if joint_margin != 0.0 {
        return Err(PyValueError::new_err(format!(
            "joint_margin = {joint_margin}: it plans a named set; given trajectories run as given"
        )));
    } else if let Ok(list) = trajectory.cast::<PyList>() {
        let mut out = Vec::with_capacity(list.len());
        for (i, t) in list.iter().enumerate() {
            out.push(trajectory_from_dict(&t, &format!("trajectory[{i}]"))?);
        }
        out
    } else if trajectory.cast::<PyDict>().is_ok() {
        vec![trajectory_from_dict(trajectory, "trajectory")?]
    } else {
        return Err(PyValueError::new_err(
            "trajectory must be a set name (sine-grid, random, cubic, mix) or a list of dicts",
        ));
    };
    let samples = match samples {
        Some(s) => s,
        None => trajectories.iter().map(|t| t.ticks(dt)).sum(),
    };
    if samples == 0 {
        return Err(PyValueError::new_err("samples must be positive"));
    }
    let plan = leg_sim::plan_dataset(&trajectories, dt, samples).map_err(sim_err)?;
    Ok((r, trajectories, plan))
}

/// Simulate `plan` on a thread of its own (rayon's workers under it) with the GIL released;
/// meanwhile this thread wakes every [`POLL`] to call `progress(rows)` with the rows of the runs
/// finished since its last call and to let Python handle signals: an exception from either
/// (Ctrl-C's `KeyboardInterrupt`) stops the simulation and is raised. With `stream`, each run's
/// rows are written to it as the run finishes (at their place in `plan`'s rows); a write error
/// stops the simulation and is raised.
fn run_planned(
    py: Python<'_>,
    robot: &Robot,
    trajectories: &[Trajectory],
    plan: &[PlannedRun],
    seed: u64,
    progress: Option<&Bound<'_, PyAny>>,
    stream: Option<&leg_log::NpzStream>,
) -> PyResult<leg_sim::RunData> {
    let rows_done = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let mut raised: Option<PyErr> = None;
    let write_error: Mutex<Option<leg_log::LogError>> = Mutex::new(None);
    let first_row = plan.first().map_or(0, |p| p.row0);
    let over = AtomicBool::new(false);
    let waiting = std::thread::current();
    let result = std::thread::scope(|scope| {
        let sim = scope.spawn(|| {
            let out = leg_sim::simulate_planned_streamed(
                robot,
                trajectories,
                plan,
                seed,
                &SimOptions::default(),
                leg_sim::BATCH_LEGS,
                &stop,
                |run, columns| {
                    if let Some(stream) = stream
                        && let Err(e) = stream.write_rows(run.row0 - first_row, columns)
                    {
                        let mut slot = write_error.lock().unwrap_or_else(|p| p.into_inner());
                        slot.get_or_insert(e);
                        stop.store(true, Ordering::Relaxed);
                    }
                    rows_done.fetch_add(run.rows, Ordering::Relaxed);
                },
            );
            over.store(true, Ordering::Release);
            waiting.unpark();
            out
        });
        let mut shown = 0usize;
        loop {
            let finished = py.detach(|| {
                if !over.load(Ordering::Acquire) {
                    std::thread::park_timeout(POLL);
                }
                over.load(Ordering::Acquire)
            });
            let n = rows_done.load(Ordering::Relaxed);
            if raised.is_none() {
                let step = py.check_signals().and_then(|()| match progress {
                    Some(cb) if n > shown => cb.call1((n - shown,)).map(|_| ()),
                    _ => Ok(()),
                });
                if let Err(e) = step {
                    raised = Some(e);
                    stop.store(true, Ordering::Relaxed);
                }
            }
            shown = n;
            if finished {
                break;
            }
        }
        sim.join()
    });
    if let Some(e) = raised {
        return Err(e);
    }
    if let Some(e) = write_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(crate::log::log_err(e));
    }
    match result {
        Ok(r) => r.map_err(sim_err),
        Err(_) => Err(PyRuntimeError::new_err("the simulation thread panicked")),
    }
}

/// How often [`run_planned`] reports progress and checks for signals.
const POLL: Duration = Duration::from_millis(100);

/// Simulate the leg under the 1 kHz PD controller and return the measured-log columns as a
/// dict of float64 arrays (s, rad, rad/s, N m, N; see the module docs for the columns).
#[pyfunction]
#[pyo3(signature = (robot, trajectory, samples = None, seed = 0, effects = None, runs = None, joint_margin = 0.0, progress = None, out = None, overwrite = false))]
#[allow(clippy::too_many_arguments)] // the Python keyword arguments, one each
fn simulate<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    trajectory: &Bound<'py, PyAny>,
    samples: Option<usize>,
    seed: u64,
    effects: Option<&Bound<'py, PyDict>>,
    runs: Option<(usize, usize)>,
    joint_margin: f64,
    progress: Option<&Bound<'py, PyAny>>,
    out: Option<std::path::PathBuf>,
    overwrite: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let format = match &out {
        // What the writer would refuse after the work, refused before it.
        Some(path) => {
            let format = leg_log::Format::of(path).map_err(crate::log::log_err)?;
            if !overwrite && path.exists() {
                return Err(crate::log::log_err(leg_log::LogError::Exists {
                    path: path.display().to_string(),
                }));
            }
            Some(format)
        }
        None => None,
    };
    let (r, trajectories, plan) = prepare(robot, trajectory, samples, seed, effects, joint_margin)?;
    let slice = match runs {
        None => &plan[..],
        Some((a, b)) if a <= b && b <= plan.len() => &plan[a..b],
        Some((a, b)) => {
            return Err(PyValueError::new_err(format!(
                "runs=({a}, {b}) is not a range within the {} planned runs",
                plan.len()
            )));
        }
    };
    // An .npz is written while the runs are simulated: its layout is known from the plan. Its
    // temporary file is created here, before the work (a folder that cannot be written fails
    // now).
    let rows: usize = slice.iter().map(|p| p.rows).sum();
    let stream = match (&out, format) {
        (Some(path), Some(leg_log::Format::Npz))
            if rows > 0 && leg_log::NpzStream::fits(&leg_sim::COLUMNS, rows) =>
        {
            Some(
                leg_log::NpzStream::create(path, &leg_sim::COLUMNS, rows, overwrite)
                    .map_err(crate::log::log_err)?,
            )
        }
        _ => None,
    };
    let data = run_planned(
        py,
        &r,
        &trajectories,
        slice,
        seed,
        progress,
        stream.as_ref(),
    )?;
    if let Some(stream) = stream {
        py.detach(move || stream.finish())
            .map_err(crate::log::log_err)?;
        let d = PyDict::new(py);
        for (name, values) in leg_sim::COLUMNS.iter().zip(data.columns) {
            d.set_item(*name, PyArray1::from_vec(py, values))?;
        }
        return Ok(d);
    }
    let Some(path) = out else {
        let d = PyDict::new(py);
        for (name, values) in leg_sim::COLUMNS.iter().zip(data.columns) {
            d.set_item(*name, PyArray1::from_vec(py, values))?;
        }
        return Ok(d);
    };
    // Written from the simulated columns themselves (no copy through numpy), then moved there.
    let log = data.into_log().map_err(sim_err)?;
    let log = py
        .detach(move || leg_log::write(&path, &log, overwrite).map(|()| log))
        .map_err(crate::log::log_err)?;
    crate::log::log_to_dict(py, log)
}

/// Simulate one run that tracks a sampled hip-height reference `h_d` (m) with rate `dh_d` (m/s;
/// central differences when None) and return the measured-log columns as a dict of float64
/// arrays (see the module docs).
#[pyfunction]
#[pyo3(signature = (robot, h_d, dh_d = None, seed = 0, effects = None))]
fn simulate_reference<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    h_d: PyArrayLike1<'py, f64, AllowTypeChange>,
    dh_d: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
    seed: u64,
    effects: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let mut r = robot.inner.clone();
    if let Some(e) = effects {
        r.effects = effects_from_dict(r.effects, e)?;
    }
    r.validate().map_err(crate::model::model_err)?;
    let h = h_d.as_array().to_vec();
    let dh = dh_d.map(|a| a.as_array().to_vec());
    let data = py
        .detach(move || {
            let dh = dh.unwrap_or_else(|| leg_sim::reference_rate(&h, r.control_period));
            let mut out = leg_sim::RunData::default();
            leg_sim::reference_into(&r, &h, &dh, seed, &SimOptions::default(), &mut out)
                .map(|_| out)
        })
        .map_err(sim_err)?;
    let d = PyDict::new(py);
    for (name, values) in leg_sim::COLUMNS.iter().zip(data.columns) {
        d.set_item(*name, PyArray1::from_vec(py, values))?;
    }
    Ok(d)
}

/// Simulate the lifted leg (carriage held on a stop, foot in the air) tracking joint references
/// `q1_d`, `q2_d` (rad, one value per control period) with rates `dq1_d`, `dq2_d` (rad/s;
/// central differences when None); the measured-log columns as a dict of float64 arrays (`grf`
/// the load cell's reading of no force, `contact` 0).
#[pyfunction]
#[pyo3(signature = (robot, q1_d, q2_d, dq1_d = None, dq2_d = None, seed = 0, effects = None))]
#[allow(clippy::too_many_arguments)] // the Python keyword arguments, one each
fn simulate_lifted<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    q1_d: PyArrayLike1<'py, f64, AllowTypeChange>,
    q2_d: PyArrayLike1<'py, f64, AllowTypeChange>,
    dq1_d: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
    dq2_d: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
    seed: u64,
    effects: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let mut r = robot.inner.clone();
    if let Some(e) = effects {
        r.effects = effects_from_dict(r.effects, e)?;
    }
    r.validate().map_err(crate::model::model_err)?;
    let a = q1_d.as_array().to_vec();
    let b = q2_d.as_array().to_vec();
    if a.len() != b.len() {
        return Err(PyValueError::new_err(format!(
            "`q2_d` has {} samples, `q1_d` has {}",
            b.len(),
            a.len()
        )));
    }
    let dt = r.control_period;
    let rate = |x: Option<PyArrayLike1<'py, f64, AllowTypeChange>>, q: &[f64], name: &str| match x {
        Some(v) if v.as_array().len() != q.len() => Err(PyValueError::new_err(format!(
            "`{name}` has {} samples, `q1_d` has {}",
            v.as_array().len(),
            q.len()
        ))),
        Some(v) => Ok(v.as_array().to_vec()),
        None => Ok(leg_sim::reference_rate(q, dt)),
    };
    let da = rate(dq1_d, &a, "dq1_d")?;
    let db = rate(dq2_d, &b, "dq2_d")?;
    let q: Vec<[f64; 2]> = a.iter().zip(&b).map(|(x, y)| [*x, *y]).collect();
    let dq: Vec<[f64; 2]> = da.iter().zip(&db).map(|(x, y)| [*x, *y]).collect();
    let data = py
        .detach(move || {
            let mut out = leg_sim::RunData::default();
            leg_sim::lifted_into(&r, &q, &dq, seed, &SimOptions::default(), &mut out).map(|_| out)
        })
        .map_err(sim_err)?;
    let d = PyDict::new(py);
    for (name, values) in leg_sim::COLUMNS.iter().zip(data.columns) {
        d.set_item(*name, PyArray1::from_vec(py, values))?;
    }
    Ok(d)
}

/// Rows of each run that `simulate` with the same arguments would produce, in order.
#[pyfunction]
#[pyo3(signature = (robot, trajectory, samples = None, seed = 0, effects = None, joint_margin = 0.0))]
fn simulation_plan(
    robot: &PyRobot,
    trajectory: &Bound<'_, PyAny>,
    samples: Option<usize>,
    seed: u64,
    effects: Option<&Bound<'_, PyDict>>,
    joint_margin: f64,
) -> PyResult<Vec<usize>> {
    let (_, _, plan) = prepare(robot, trajectory, samples, seed, effects, joint_margin)?;
    Ok(plan.iter().map(|p| p.rows).collect())
}

/// The named trajectory set (`sine-grid`, `random`, `cubic`, `mix`) sized for `samples` rows, as
/// a list of trajectory dicts (SI units), planned for joints `joint_margin` rad off their stops.
#[pyfunction]
#[pyo3(signature = (robot, name, samples, seed = 0, joint_margin = 0.0))]
fn trajectory_set<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    name: &str,
    samples: usize,
    seed: u64,
    joint_margin: f64,
) -> PyResult<Bound<'py, PyList>> {
    let set = leg_sim::trajectory_set_within(&robot.inner, name, samples, seed, joint_margin)
        .map_err(sim_err)?;
    let list = PyList::empty(py);
    for t in &set {
        list.append(trajectory_to_dict(py, t)?)?;
    }
    Ok(list)
}

/// Register this area's classes and functions on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(simulate_reference, m)?)?;
    m.add_function(wrap_pyfunction!(simulate_lifted, m)?)?;
    m.add_function(wrap_pyfunction!(simulation_plan, m)?)?;
    m.add_function(wrap_pyfunction!(trajectory_set, m)?)?;
    m.add("TRAJECTORY_SETS", leg_sim::SET_NAMES.to_vec())?;
    m.add("SIM_COLUMNS", leg_sim::COLUMNS.to_vec())?;
    // Phase of a sine that starts at rest at its top, rad (leg-model's `trajectory::REST_START`).
    m.add("REST_START", leg_model::trajectory::REST_START)?;
    Ok(())
}
