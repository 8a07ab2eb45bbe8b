//! Bindings: infer. `grf_rs.Estimator`: the two-stage learned GRF estimator (grf-infer).

use std::path::PathBuf;

use grf_infer::{
    BridgeNet, GrfEstimator, Isa, JointState, LoadError, ModelFile, TwoStageEstimator,
};
use numpy::{AllowTypeChange, PyArray1, PyArrayLike1, PyArrayLike2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyFileNotFoundError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Signal columns an estimator reads from a log, in this order.
const COLUMNS: [&str; 6] = ["q1", "q2", "dq1", "dq2", "tau1", "tau2"];

fn load_err(e: LoadError) -> PyErr {
    let is_missing = match &e {
        LoadError::Io { source, .. } => source.kind() == std::io::ErrorKind::NotFound,
        _ => false,
    };
    if is_missing {
        PyFileNotFoundError::new_err(e.to_string())
    } else {
        PyValueError::new_err(e.to_string())
    }
}

/// The two-stage GRF estimator loaded from a `grf-mlp/1` safetensors file.
///
/// `Estimator(path, bridge=None)`: `path` holds stage 1 and optionally the bridge; `bridge`
/// (optional) is a second file whose bridge replaces it. A bridge-only file is accepted: then
/// only `bridge_series` works.
#[pyclass(name = "Estimator", module = "grf_rs")]
pub struct PyEstimator {
    two: Option<TwoStageEstimator>,
    bridge_only: Option<BridgeNet>,
    metadata: Vec<(String, String)>,
    path: String,
}

impl PyEstimator {
    fn two(&mut self) -> PyResult<&mut TwoStageEstimator> {
        let path = self.path.clone();
        self.two
            .as_mut()
            .ok_or_else(|| PyValueError::new_err(format!("{path}: the model holds no stage 1")))
    }

    fn run_columns(&mut self, cols: [Vec<f64>; 6]) -> PyResult<Vec<grf_infer::Estimate>> {
        let n = cols[0].len();
        for (name, c) in COLUMNS.iter().zip(&cols) {
            if c.len() != n {
                return Err(PyValueError::new_err(format!(
                    "column {name}: {} values, q1 has {n}",
                    c.len()
                )));
            }
        }
        let states: Vec<JointState> = (0..n)
            .map(|i| JointState {
                q: [cols[0][i], cols[1][i]],
                dq: [cols[2][i], cols[3][i]],
                tau: [cols[4][i], cols[5][i]],
            })
            .collect();
        Ok(self.two()?.estimate_batch(&states))
    }
}

/// A 1-D array-like (float32/float64/integer array, list, CPU tensor) as f64 values.
type AnyArray1<'py> = PyArrayLike1<'py, f64, AllowTypeChange>;
/// A 2-D array-like (float32/float64/integer array, nested list, CPU tensor) as f64 values.
type AnyArray2<'py> = PyArrayLike2<'py, f64, AllowTypeChange>;

fn column_from(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    obj.extract::<AnyArray1<'_>>()
        .map(|a| a.as_array().iter().copied().collect())
        .map_err(|_| {
            PyValueError::new_err(format!(
                "column {name}: expected a 1-D numeric array (numpy array, list or CPU tensor)"
            ))
        })
}

#[pymethods]
impl PyEstimator {
    /// Load `path` (and optionally the bridge of a second file).
    #[new]
    #[pyo3(signature = (path, bridge = None))]
    fn new(path: PathBuf, bridge: Option<PathBuf>) -> PyResult<Self> {
        let m = ModelFile::from_file(&path).map_err(load_err)?;
        let mut metadata: Vec<(String, String)> = m.metadata.clone().into_iter().collect();
        let extra = match &bridge {
            Some(p) => {
                let mb = ModelFile::from_file(p).map_err(load_err)?;
                let b = mb.bridge.ok_or_else(|| {
                    PyValueError::new_err(format!("{}: holds no bridge", p.display()))
                })?;
                metadata.extend(
                    mb.metadata
                        .into_iter()
                        .filter(|(k, _)| k.starts_with("bridge.")),
                );
                metadata.push(("bridge.file".into(), p.display().to_string()));
                Some(b)
            }
            None => None,
        };
        let shown = path.display().to_string();
        let (two, bridge_only) = match m.stage1 {
            Some(s1) => {
                let b = extra.or(m.bridge);
                let t =
                    TwoStageEstimator::from_parts(s1, b).map_err(|e| load_err(e.in_file(&path)))?;
                (Some(t), None)
            }
            None => (None, extra.or(m.bridge)),
        };
        Ok(PyEstimator {
            two,
            bridge_only,
            metadata,
            path: shown,
        })
    }

    /// One control tick: returns `(stage1, bridged, valid)` in N (`bridged` is NaN without a
    /// bridge; both NaN when `valid` is False).
    fn update(
        &mut self,
        q1: f64,
        q2: f64,
        dq1: f64,
        dq2: f64,
        tau1: f64,
        tau2: f64,
    ) -> PyResult<(f64, f64, bool)> {
        let e = self.two()?.update(&JointState {
            q: [q1, q2],
            dq: [dq1, dq2],
            tau: [tau1, tau2],
        });
        Ok((e.stage1, e.bridged, e.valid))
    }

    /// One control tick: returns `{"stage1", "bridged", "valid", "warm"}` (`warm`: the
    /// histories held only real samples; see grf-infer docs).
    #[allow(clippy::too_many_arguments)] // the six joint values of the contract, plus py
    fn update_full<'py>(
        &mut self,
        py: Python<'py>,
        q1: f64,
        q2: f64,
        dq1: f64,
        dq2: f64,
        tau1: f64,
        tau2: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        let e = self.two()?.update(&JointState {
            q: [q1, q2],
            dq: [dq1, dq2],
            tau: [tau1, tau2],
        });
        let d = PyDict::new(py);
        d.set_item("stage1", e.stage1)?;
        d.set_item("bridged", e.bridged)?;
        d.set_item("valid", e.valid)?;
        d.set_item("warm", e.warm)?;
        Ok(d)
    }

    /// Forget the histories.
    fn reset(&mut self) {
        if let Some(t) = self.two.as_mut() {
            t.reset();
        }
    }

    /// Run a whole log from a reset: `data` is a measured-log path (`.csv`/`.npz`, read with
    /// leg-log), a dict of columns (q1, q2, dq1, dq2, tau1, tau2), or a float array
    /// `[n, >= 6]` whose first six columns are q1, q2, dq1, dq2, tau1, tau2. Returns
    /// `{"stage1", "bridged", "valid", "warm"}` arrays.
    fn estimate_log<'py>(
        &mut self,
        py: Python<'py>,
        data: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let cols: [Vec<f64>; 6] = if let Ok(d) = data.cast::<PyDict>() {
            let mut out: [Vec<f64>; 6] = Default::default();
            for (o, name) in out.iter_mut().zip(COLUMNS) {
                let item = d
                    .get_item(name)?
                    .ok_or_else(|| PyValueError::new_err(format!("columns: missing {name:?}")))?;
                *o = column_from(&item, name)?;
            }
            out
        } else if let Ok(p) = data.extract::<PathBuf>() {
            let period = self.two()?.stage1().features.period_ms as f64 * 1e-3;
            let log = leg_log::read_checked(&p, &COLUMNS, Some(period))
                .map_err(|e| PyValueError::new_err(e.to_string()))?;
            let mut out: [Vec<f64>; 6] = Default::default();
            for (o, name) in out.iter_mut().zip(COLUMNS) {
                *o = log
                    .column(name)
                    .ok_or_else(|| {
                        PyValueError::new_err(format!("{}: no column {name}", p.display()))
                    })?
                    .to_vec();
            }
            out
        } else if let Ok(a) = data.extract::<AnyArray2<'_>>() {
            let shape = a.shape();
            if shape[1] < 6 {
                return Err(PyValueError::new_err(format!(
                    "estimate_log: array has {} columns, need >= 6 (q1, q2, dq1, dq2, tau1, tau2)",
                    shape[1]
                )));
            }
            let v = a.as_array();
            let mut out: [Vec<f64>; 6] = Default::default();
            for (j, o) in out.iter_mut().enumerate() {
                *o = v.column(j).iter().copied().collect();
            }
            out
        } else {
            return Err(PyValueError::new_err(
                "estimate_log: expected a measured-log path, a dict of columns or a numeric array [n, >=6]",
            ));
        };
        let est = self.run_columns(cols)?;
        let d = PyDict::new(py);
        d.set_item(
            "stage1",
            PyArray1::from_vec(py, est.iter().map(|e| e.stage1).collect()),
        )?;
        d.set_item(
            "bridged",
            PyArray1::from_vec(py, est.iter().map(|e| e.bridged).collect()),
        )?;
        d.set_item(
            "valid",
            PyArray1::from_vec(py, est.iter().map(|e| e.valid).collect()),
        )?;
        d.set_item(
            "warm",
            PyArray1::from_vec(py, est.iter().map(|e| e.warm).collect()),
        )?;
        Ok(d)
    }

    /// Stage 1 on precomputed feature rows `[n, n_inputs]` (e.g. the first 14 columns of the
    /// authors' RaiSim CSV; float32/float64 arrays, nested lists or CPU tensors); returns `[n]`
    /// (NaN for rows with non-finite values).
    fn stage1_rows<'py>(
        &mut self,
        py: Python<'py>,
        rows: AnyArray2<'py>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let shape = rows.shape();
        let (n, k) = (shape[0], shape[1]);
        let flat: Vec<f64> = rows.as_array().iter().copied().collect();
        debug_assert_eq!(flat.len(), n * k);
        let y = self
            .two()?
            .stage1_mut()
            .eval_rows(&flat, k)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(PyArray1::from_vec(py, y))
    }

    /// The bridge alone on a 1-D series of stage-1 outputs, one per tick (e.g. column 1 of the
    /// paper's Sim2Real CSV; a float32/float64 array, list or CPU tensor); histories pre-filled
    /// with the first value.
    fn bridge_series<'py>(
        &mut self,
        py: Python<'py>,
        y: AnyArray1<'py>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let y: Vec<f64> = y.as_array().iter().copied().collect();
        let path = self.path.clone();
        let b = match (
            self.two.as_mut().and_then(|t| t.bridge_mut()),
            self.bridge_only.as_mut(),
        ) {
            (Some(b), _) => b,
            (None, Some(b)) => b,
            (None, None) => {
                return Err(PyValueError::new_err(format!(
                    "{path}: the model holds no bridge"
                )));
            }
        };
        Ok(PyArray1::from_vec(py, b.series(&y)))
    }

    /// Select the instruction set: "auto", "avx512", "avx2" or "portable" (for comparisons).
    fn set_isa(&mut self, isa: &str) -> PyResult<()> {
        let want = match isa {
            "auto" => Isa::detect(),
            "avx2" => Isa::Avx2Fma,
            "avx512" => Isa::Avx512,
            "portable" => Isa::Portable,
            other => {
                return Err(PyValueError::new_err(format!(
                    "unknown isa {other:?} (auto, avx512, avx2, portable)"
                )));
            }
        };
        let ok = match (self.two.as_mut(), self.bridge_only.as_mut()) {
            (Some(t), _) => t.set_isa(want),
            (None, Some(b)) => b.mlp.set_isa(want),
            _ => true,
        };
        if ok {
            Ok(())
        } else {
            Err(PyValueError::new_err(format!(
                "this CPU cannot run {}",
                want.name()
            )))
        }
    }

    /// The instruction set in use.
    #[getter]
    fn isa(&self) -> &'static str {
        match (&self.two, &self.bridge_only) {
            (Some(t), _) => t.stage1().mlp.isa().name(),
            (None, Some(b)) => b.mlp.isa().name(),
            _ => "none",
        }
    }

    /// The file's `__metadata__` (str -> str; `*.features` and `info` are JSON strings).
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (k, v) in &self.metadata {
            d.set_item(k, v)?;
        }
        Ok(d)
    }

    /// True when the model holds stage 1.
    #[getter]
    fn has_stage1(&self) -> bool {
        self.two.is_some()
    }

    /// True when the model holds a bridge.
    #[getter]
    fn has_bridge(&self) -> bool {
        self.two.as_ref().is_some_and(|t| t.bridge().is_some()) || self.bridge_only.is_some()
    }

    /// Stage-1 layer sizes `[in, ..., 1]` (empty without stage 1).
    #[getter]
    fn stage1_sizes(&self) -> Vec<usize> {
        self.two
            .as_ref()
            .map(|t| t.stage1().mlp.sizes().to_vec())
            .unwrap_or_default()
    }

    /// Bridge layer sizes (empty without a bridge).
    #[getter]
    fn bridge_sizes(&self) -> Vec<usize> {
        match (&self.two, &self.bridge_only) {
            (Some(t), _) => t
                .bridge()
                .map(|b| b.mlp.sizes().to_vec())
                .unwrap_or_default(),
            (None, Some(b)) => b.mlp.sizes().to_vec(),
            _ => Vec::new(),
        }
    }

    /// Good ticks before estimates are warm (stage-1 lag window plus bridge window).
    #[getter]
    fn warmup_ticks(&self) -> usize {
        self.two.as_ref().map_or(0, |t| t.warmup_ticks())
    }

    fn __repr__(&self) -> String {
        format!(
            "Estimator({:?}, stage1={:?}, bridge={:?}, isa={})",
            self.path,
            self.stage1_sizes(),
            self.bridge_sizes(),
            self.isa()
        )
    }
}

/// Register this area's classes and functions on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyEstimator>()?;
    Ok(())
}
