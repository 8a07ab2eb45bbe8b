//! Bindings: log (measured-log files, `.csv` and `.npz`).
//!
//! `read_log(path)` returns `{column: float64 array}` in file order; `write_log(path, columns,
//! overwrite=False)` writes atomically. Missing files raise `FileNotFoundError`, an existing
//! destination `FileExistsError`, other I/O problems `OSError`, malformed content `ValueError`
//! naming the file, row and column.

use leg_log::{Log, LogError};
use numpy::{AllowTypeChange, PyArray1, PyArrayLike1};
use pyo3::exceptions::{PyFileExistsError, PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Convert a log error into the matching Python exception.
pub fn log_err(e: LogError) -> PyErr {
    match e {
        LogError::Io { ref source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(e.to_string())
        }
        LogError::Io { .. } => PyOSError::new_err(e.to_string()),
        LogError::Exists { .. } => PyFileExistsError::new_err(format!("{e}: pass overwrite=True")),
        other => PyValueError::new_err(other.to_string()),
    }
}

/// A log as a dict of numpy float64 arrays (the column vectors move into numpy, no copy).
pub fn log_to_dict<'py>(py: Python<'py>, log: Log) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, values) in log.into_columns() {
        d.set_item(name, PyArray1::from_vec(py, values))?;
    }
    Ok(d)
}

/// A log from a dict `{name: 1-D array-like}` (insertion order kept).
pub fn dict_to_log(columns: &Bound<'_, PyDict>) -> PyResult<Log> {
    let mut log = Log::new();
    for (k, v) in columns.iter() {
        let name: String = k
            .extract()
            .map_err(|_| PyValueError::new_err("column names must be strings"))?;
        let arr: PyArrayLike1<'_, f64, AllowTypeChange> = v.extract().map_err(|e| {
            PyValueError::new_err(format!("column `{name}`: not a 1-D numeric array ({e})"))
        })?;
        log.push_column(&name, arr.as_array().to_vec())
            .map_err(log_err)?;
    }
    Ok(log)
}

/// Read a measured log (`.csv` or `.npz`) into `{column: float64 array}`.
///
/// `required` lists the columns that must be present; by default the measured-log columns
/// `t,q1,q2,dq1,dq2,tau1,tau2,grf`; pass `[]` to read any log. `period` (s, default 0.001): a
/// `t` column must step by it (the robot's control period), or the file is refused naming the
/// row; `None` skips that check.
#[pyfunction]
#[pyo3(signature = (path, required = None, period = Some(leg_log::PERIOD)))]
fn read_log<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
    required: Option<Vec<String>>,
    period: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let log = py
        .detach(move || {
            let names: Vec<&str> = match &required {
                None => leg_log::REQUIRED.to_vec(),
                Some(names) => names.iter().map(String::as_str).collect(),
            };
            leg_log::read_checked(&path, &names, period)
        })
        .map_err(log_err)?;
    log_to_dict(py, log)
}

/// Write `{column: 1-D array}` as a log (`.csv` or `.npz` by extension), atomically; an existing
/// file is replaced only with `overwrite=True`.
#[pyfunction]
#[pyo3(signature = (path, columns, overwrite = false))]
fn write_log(
    py: Python<'_>,
    path: std::path::PathBuf,
    columns: &Bound<'_, PyDict>,
    overwrite: bool,
) -> PyResult<()> {
    let log = dict_to_log(columns)?;
    py.detach(move || leg_log::write(&path, &log, overwrite))
        .map_err(log_err)
}

/// The required measured-log columns, in order.
#[pyfunction]
fn log_columns() -> Vec<&'static str> {
    leg_log::REQUIRED.to_vec()
}

/// Register this area's classes and functions on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(read_log, m)?)?;
    m.add_function(wrap_pyfunction!(write_log, m)?)?;
    m.add_function(wrap_pyfunction!(log_columns, m)?)?;
    Ok(())
}
