//! Bindings: model (robots, effects, kinematics, dynamics).
//!
//! `Robot` wraps [`leg_model::Robot`]; other binding files take it as `&PyRobot` and use
//! `.inner`. Model errors become `ValueError` (bad input, naming the field) or `OSError` (file
//! access), never panics.

use leg_model::dynamics;
use leg_model::effects::EFFECT_NAMES;
use leg_model::{Effects, ModelError, Robot, kinematics};
use numpy::{AllowTypeChange, PyArray1, PyArrayLike1};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Convert a model error into the matching Python exception.
pub fn model_err(e: ModelError) -> PyErr {
    match e {
        ModelError::Io { ref source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(e.to_string())
        }
        ModelError::Io { .. } => PyOSError::new_err(e.to_string()),
        other => PyValueError::new_err(other.to_string()),
    }
}

/// Build [`Effects`] from a Python dict `{name: value}` on top of `base`; unknown names and bad
/// values raise `ValueError` naming the effect.
pub fn effects_from_dict(base: Effects, dict: &Bound<'_, PyDict>) -> PyResult<Effects> {
    let mut effects = base;
    for (k, v) in dict.iter() {
        let name: String = k
            .extract()
            .map_err(|_| PyValueError::new_err("effect names must be strings"))?;
        let value: f64 = v.extract().map_err(|_| {
            PyValueError::new_err(format!("effect `{name}`: value must be a number"))
        })?;
        effects.set(&name, value).map_err(model_err)?;
    }
    Ok(effects)
}

/// The effects as a Python dict `{name: value}` (all of them, in the stable order).
pub fn effects_to_dict<'py>(py: Python<'py>, effects: &Effects) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for name in EFFECT_NAMES {
        d.set_item(name, effects.get(name).map_err(model_err)?)?;
    }
    Ok(d)
}

/// A 2-DoF leg on a vertical guide (SI units): link masses (kg), lengths (m), inertias (kg m^2),
/// motors, PD gains, control period (s) and physical effects.
#[pyclass(name = "Robot", module = "grf_rs", frozen, eq)]
#[derive(Clone, PartialEq)]
pub struct PyRobot {
    /// The Rust robot.
    pub inner: Robot,
}

impl PyRobot {
    /// Wrap a robot.
    pub fn new(inner: Robot) -> Self {
        Self { inner }
    }
}

#[pymethods]
impl PyRobot {
    /// The seed paper's robot (An & Lee, PeerJ CS 2023): 3.6 kg on the guide, 0.23 m links.
    #[staticmethod]
    fn seed() -> Self {
        Self::new(Robot::seed())
    }

    /// The authors' RaiSim robot (canine_leg_left.urdf): 2.009 kg, no armature, 20 N m.
    #[staticmethod]
    fn authors() -> Self {
        Self::new(Robot::authors())
    }

    /// Load a robot: `default` | `seed` | `authors` | a `.toml` or `.urdf` path.
    #[staticmethod]
    fn load(spec: &str) -> PyResult<Self> {
        Robot::load(spec).map(Self::new).map_err(model_err)
    }

    /// Read and validate a robot TOML file.
    #[staticmethod]
    fn from_toml(path: &str) -> PyResult<Self> {
        Robot::from_toml_file(path)
            .map(Self::new)
            .map_err(model_err)
    }

    /// Parse and validate robot TOML text.
    #[staticmethod]
    fn from_toml_str(text: &str) -> PyResult<Self> {
        Robot::from_toml_str(text).map(Self::new).map_err(model_err)
    }

    /// Read a robot from a URDF file (see the Rust docs for the expected chain).
    #[staticmethod]
    fn from_urdf(path: &str) -> PyResult<Self> {
        Robot::from_urdf_file(path)
            .map(Self::new)
            .map_err(model_err)
    }

    /// The robot as TOML text.
    fn to_toml(&self) -> PyResult<String> {
        self.inner.to_toml_string().map_err(model_err)
    }

    /// Every field of the robot as nested dicts (the `leg_model::Robot` schema, SI units, the
    /// same tree as the TOML text): for Python code that needs fields without a getter, with no
    /// second parser of the robot file.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text =
            serde_json::to_string(&self.inner).map_err(|e| PyValueError::new_err(e.to_string()))?;
        py.import("json")?.call_method1("loads", (text,))
    }

    /// Write the robot as a TOML file.
    fn save(&self, path: &str) -> PyResult<()> {
        self.inner.save_toml(path).map_err(model_err)
    }

    /// All effects as a dict `{name: value}` (SI units; defaults 0, `torque_scale` 1).
    #[getter]
    fn effects<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        effects_to_dict(py, &self.inner.effects)
    }

    /// The effects that differ from their defaults, as a dict.
    #[getter]
    fn active_effects<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (n, v) in self.inner.effects.active() {
            d.set_item(n, v)?;
        }
        Ok(d)
    }

    /// A copy with the given effects changed (`{name: value}`; others keep their values).
    fn with_effects(&self, effects: &Bound<'_, PyDict>) -> PyResult<Self> {
        let e = effects_from_dict(self.inner.effects, effects)?;
        self.inner.with_effects(e).map(Self::new).map_err(model_err)
    }

    /// Mass of everything on the guide, kg.
    #[getter]
    fn total_mass(&self) -> f64 {
        self.inner.total_mass()
    }

    /// Total weight, N.
    #[getter]
    fn weight(&self) -> f64 {
        self.inner.weight()
    }

    /// Robot name.
    #[getter]
    fn name(&self) -> String {
        self.inner.name.clone()
    }

    /// Base carriage mass, kg (without `extra_base_mass`).
    #[getter]
    fn base_mass(&self) -> f64 {
        self.inner.base_mass
    }

    /// Thigh mass, kg.
    #[getter]
    fn thigh_mass(&self) -> f64 {
        self.inner.thigh.mass
    }

    /// Calf mass, kg.
    #[getter]
    fn calf_mass(&self) -> f64 {
        self.inner.calf.mass
    }

    /// Thigh length l1, m.
    #[getter]
    fn l1(&self) -> f64 {
        self.inner.thigh.length
    }

    /// Calf length l2 (knee to foot centre), m.
    #[getter]
    fn l2(&self) -> f64 {
        self.inner.calf.length
    }

    /// Foot sphere radius, m.
    #[getter]
    fn foot_radius(&self) -> f64 {
        self.inner.foot_radius
    }

    /// PD proportional gain, N m/rad.
    #[getter]
    fn kp(&self) -> f64 {
        self.inner.gains.kp
    }

    /// PD derivative gain, N m s/rad.
    #[getter]
    fn kd(&self) -> f64 {
        self.inner.gains.kd
    }

    /// Continuous joint torque limits (hip, knee), N m.
    #[getter]
    fn torque_limit(&self) -> (f64, f64) {
        (self.inner.hip.torque_limit, self.inner.knee.torque_limit)
    }

    /// Control period, s.
    #[getter]
    fn control_period(&self) -> f64 {
        self.inner.control_period
    }

    /// Gravitational acceleration, m/s^2.
    #[getter]
    fn gravity(&self) -> f64 {
        self.inner.gravity
    }

    /// Reachable hip heights above the foot centre `(h_min, h_max)`, m.
    #[getter]
    fn height_range(&self) -> (f64, f64) {
        self.inner.height_range()
    }

    /// Pickle support (e.g. for Ray workers): rebuilt from its TOML text.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (String,))> {
        let text = slf.get().inner.to_toml_string().map_err(model_err)?;
        Ok((slf.get_type().getattr("from_toml_str")?, (text,)))
    }

    fn __repr__(&self) -> String {
        format!(
            "Robot(name={:?}, total_mass={:.4} kg, l1={} m, l2={} m, effects={:?})",
            self.inner.name,
            self.inner.total_mass(),
            self.inner.thigh.length,
            self.inner.calf.length,
            self.inner.effects.active()
        )
    }
}

/// A 1-D float64 input (any array-like; converted when needed).
type In<'py> = PyArrayLike1<'py, f64, AllowTypeChange>;

/// Copy the inputs into vectors of equal length (ValueError naming the argument otherwise).
fn columns<const N: usize>(names: [&str; N], arrays: [&In<'_>; N]) -> PyResult<[Vec<f64>; N]> {
    let n = arrays[0].as_array().len();
    let mut out: [Vec<f64>; N] = std::array::from_fn(|_| Vec::new());
    for (k, a) in arrays.iter().enumerate() {
        let view = a.as_array();
        if view.len() != n {
            return Err(PyValueError::new_err(format!(
                "`{}` has {} samples, `{}` has {n}",
                names[k],
                view.len(),
                names[0]
            )));
        }
        out[k] = view.to_vec();
    }
    Ok(out)
}

fn fx_fz<'py>(py: Python<'py>, fx: Vec<f64>, fz: Vec<f64>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("fx", PyArray1::from_vec(py, fx))?;
    d.set_item("fz", PyArray1::from_vec(py, fz))?;
    Ok(d)
}

/// Joint angles `(q1, q2)` (rad) for hip height `h` (m) above the foot centre with the foot
/// under the hip; `h` a float or an array (then arrays are returned).
#[pyfunction]
fn ik<'py>(py: Python<'py>, robot: &PyRobot, h: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    if let Ok(v) = h.extract::<f64>() {
        let q = kinematics::inverse(&robot.inner, v).map_err(model_err)?;
        return Ok((q[0], q[1]).into_pyobject(py)?.into_any());
    }
    let arr: In<'py> = h.extract()?;
    let hs = arr.as_array().to_vec();
    let r = robot.inner.clone();
    let res: Result<(Vec<f64>, Vec<f64>), ModelError> = py.detach(move || {
        let mut q1 = Vec::with_capacity(hs.len());
        let mut q2 = Vec::with_capacity(hs.len());
        for &v in &hs {
            let q = kinematics::inverse(&r, v)?;
            q1.push(q[0]);
            q2.push(q[1]);
        }
        Ok((q1, q2))
    });
    let (q1, q2) = res.map_err(model_err)?;
    Ok((PyArray1::from_vec(py, q1), PyArray1::from_vec(py, q2))
        .into_pyobject(py)?
        .into_any())
}

/// Hip height above the foot centre, m, for joint angle arrays `q1`, `q2` (rad).
#[pyfunction]
fn hip_height<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    q1: In<'py>,
    q2: In<'py>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let [a, b] = columns(["q1", "q2"], [&q1, &q2])?;
    let r = robot.inner.clone();
    let h = py.detach(move || {
        a.iter()
            .zip(&b)
            .map(|(&x, &y)| kinematics::hip_height(&r, [x, y]))
            .collect::<Vec<f64>>()
    });
    Ok(PyArray1::from_vec(py, h))
}

/// GRF implied through the joints in stance: `{"fx", "fz"}` arrays (N) from joint angles (rad),
/// rates (rad/s), accelerations (rad/s^2) and torques (N m), one value per sample.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn joint_view<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    q1: In<'py>,
    q2: In<'py>,
    dq1: In<'py>,
    dq2: In<'py>,
    ddq1: In<'py>,
    ddq2: In<'py>,
    tau1: In<'py>,
    tau2: In<'py>,
) -> PyResult<Bound<'py, PyDict>> {
    let c = columns(
        ["q1", "q2", "dq1", "dq2", "ddq1", "ddq2", "tau1", "tau2"],
        [&q1, &q2, &dq1, &dq2, &ddq1, &ddq2, &tau1, &tau2],
    )?;
    let r = robot.inner.clone();
    let (fx, fz): (Vec<f64>, Vec<f64>) = py.detach(move || {
        (0..c[0].len())
            .map(|i| {
                let f = dynamics::implied_grf_joint(
                    &r,
                    [c[0][i], c[1][i]],
                    [c[2][i], c[3][i]],
                    [c[4][i], c[5][i]],
                    [c[6][i], c[7][i]],
                );
                (f[0], f[1])
            })
            .unzip()
    });
    fx_fz(py, fx, fz)
}

/// Vertical GRF (N) implied by the total vertical momentum in stance, one value per sample.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn momentum_view<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    q1: In<'py>,
    q2: In<'py>,
    dq1: In<'py>,
    dq2: In<'py>,
    ddq1: In<'py>,
    ddq2: In<'py>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let c = columns(
        ["q1", "q2", "dq1", "dq2", "ddq1", "ddq2"],
        [&q1, &q2, &dq1, &dq2, &ddq1, &ddq2],
    )?;
    let r = robot.inner.clone();
    let fz = py.detach(move || {
        (0..c[0].len())
            .map(|i| {
                dynamics::implied_grf_momentum(
                    &r,
                    [c[0][i], c[1][i]],
                    [c[2][i], c[3][i]],
                    [c[4][i], c[5][i]],
                )
            })
            .collect::<Vec<f64>>()
    });
    Ok(PyArray1::from_vec(py, fz))
}

/// Joint torques (N m) the model needs off the ground: `{"tau1", "tau2"}` arrays from joint
/// angles (rad), rates (rad/s) and accelerations (rad/s^2), one value per sample; the joint rows
/// of the equations of motion without contact force. `base_held`: the carriage is held on a stop
/// (lifted leg, base acceleration 0), else the base flies freely on the guide (flight).
#[pyfunction]
#[pyo3(signature = (robot, q1, q2, dq1, dq2, ddq1, ddq2, base_held = true))]
#[allow(clippy::too_many_arguments)]
fn torque_view<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    q1: In<'py>,
    q2: In<'py>,
    dq1: In<'py>,
    dq2: In<'py>,
    ddq1: In<'py>,
    ddq2: In<'py>,
    base_held: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let c = columns(
        ["q1", "q2", "dq1", "dq2", "ddq1", "ddq2"],
        [&q1, &q2, &dq1, &dq2, &ddq1, &ddq2],
    )?;
    let r = robot.inner.clone();
    let (t1, t2): (Vec<f64>, Vec<f64>) = py.detach(move || {
        (0..c[0].len())
            .map(|i| {
                let t = dynamics::off_ground_joint_torques(
                    &r,
                    [c[0][i], c[1][i]],
                    [c[2][i], c[3][i]],
                    [c[4][i], c[5][i]],
                    base_held,
                );
                (t[0], t[1])
            })
            .unzip()
    });
    let d = PyDict::new(py);
    d.set_item("tau1", PyArray1::from_vec(py, t1))?;
    d.set_item("tau2", PyArray1::from_vec(py, t2))?;
    Ok(d)
}

/// The static stance map `f = -J^-T tau`: `{"fx", "fz"}` (N) from joint torques (N m).
#[pyfunction]
fn torque_to_grf<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    q1: In<'py>,
    q2: In<'py>,
    tau1: In<'py>,
    tau2: In<'py>,
) -> PyResult<Bound<'py, PyDict>> {
    let c = columns(["q1", "q2", "tau1", "tau2"], [&q1, &q2, &tau1, &tau2])?;
    let r = robot.inner.clone();
    let (fx, fz): (Vec<f64>, Vec<f64>) = py.detach(move || {
        (0..c[0].len())
            .map(|i| {
                let f = dynamics::torque_to_grf(&r, [c[0][i], c[1][i]], [c[2][i], c[3][i]]);
                (f[0], f[1])
            })
            .unzip()
    });
    fx_fz(py, fx, fz)
}

/// Names of all effects, in their stable order.
#[pyfunction]
fn effect_names() -> Vec<&'static str> {
    EFFECT_NAMES.to_vec()
}

/// Every effect at its default (off: 0, `torque_scale` 1), `{name: value}` in the stable order.
#[pyfunction]
fn effect_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    effects_to_dict(py, &Effects::default())
}

/// Register this area's classes and functions on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyRobot>()?;
    m.add_function(wrap_pyfunction!(ik, m)?)?;
    m.add_function(wrap_pyfunction!(hip_height, m)?)?;
    m.add_function(wrap_pyfunction!(joint_view, m)?)?;
    m.add_function(wrap_pyfunction!(momentum_view, m)?)?;
    m.add_function(wrap_pyfunction!(torque_to_grf, m)?)?;
    m.add_function(wrap_pyfunction!(torque_view, m)?)?;
    m.add_function(wrap_pyfunction!(effect_names, m)?)?;
    m.add_function(wrap_pyfunction!(effect_defaults, m)?)?;
    Ok(())
}
