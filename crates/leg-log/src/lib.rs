//! # leg-log
//!
//! The project's measured-log format: named `f64` columns sampled at 1 kHz, with the required
//! columns `t,q1,q2,dq1,dq2,tau1,tau2,grf` (s, rad, rad, rad/s, rad/s, N m commanded, N m
//! commanded, N vertical GRF) and optional ones after them (`contact`, `grf_x`, `z_base`, `run`,
//! `h_d`, `grf_true`, or any other; readers ignore what they do not need).
//!
//! File formats by extension:
//! - `.csv`: a header row of column names, then one row per sample, comma separated. Floats are
//!   written in shortest round-trip form, so a write-read cycle is exact. Read with the `csv`
//!   crate: quoted headers, a BOM, CRLF and pandas' `to_csv` index column are accepted, an empty
//!   cell is NaN (see [`parse_csv`]).
//! - `.npz`: a NumPy zip archive (uncompressed, as `numpy.savez` writes) with one 1-D float64
//!   array per column, same names (`numpy.load(path)["grf"]`). Reading also accepts float32 and
//!   integer arrays (converted to f64).
//!
//! Writes are atomic (a temporary file in the destination directory, then a rename) and refuse
//! to replace an existing file unless asked. Errors name the file, the 1-based data row and the
//! column. Every cell of a [`REQUIRED`] column must be a finite number; optional columns may
//! also hold NaN (`nan` in CSV: "no value", e.g. a driver's `stage1`/`bridged` without a model),
//! but never an infinity. The time `t` must step by the control period ([`PERIOD`] unless the
//! reader is told another, [`read_checked`]); a file that breaks that is refused naming the row.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use thiserror::Error;

mod npz;

pub use npz::NpzStream;

/// The required columns, in their canonical order.
pub const REQUIRED: [&str; 8] = ["t", "q1", "q2", "dq1", "dq2", "tau1", "tau2", "grf"];

/// Optional columns with a meaning fixed by the contract: contact flag (1 stance, 0 flight),
/// horizontal GRF (N), base height above the ground (m), run id, desired hip height (m), GRF
/// before sensor effects (N).
pub const OPTIONAL: [&str; 6] = ["contact", "grf_x", "z_base", "run", "h_d", "grf_true"];

/// Errors reading, writing or building a log.
#[derive(Debug, Error)]
pub enum LogError {
    /// The operating system refused a file operation.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// One cell is not a finite number.
    #[error("{path}: row {row}, column `{column}`: {reason}")]
    Cell {
        /// The file.
        path: String,
        /// 1-based data row (the header is not counted).
        row: usize,
        /// The column name.
        column: String,
        /// What is wrong.
        reason: String,
    },
    /// A whole row is malformed (wrong number of cells).
    #[error("{path}: row {row}: {reason}")]
    Row {
        /// The file.
        path: String,
        /// 1-based data row.
        row: usize,
        /// What is wrong.
        reason: String,
    },
    /// Required columns are missing.
    #[error("{path}: missing required column(s) {missing}; the file has: {found}")]
    MissingColumns {
        /// The file.
        path: String,
        /// The missing names, comma separated.
        missing: String,
        /// The names present, comma separated.
        found: String,
    },
    /// The file as a whole is not a log (empty, no header, bad archive, unknown extension).
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// The destination exists and overwriting was not asked for.
    #[error("{path} already exists and was left as it is (replacing it must be asked for)")]
    Exists {
        /// The file.
        path: String,
    },
    /// A log built in memory is inconsistent (ragged columns, duplicate or empty names).
    #[error("log: {0}")]
    Invalid(String),
}

/// A measured log: named columns of equal length.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Log {
    names: Vec<String>,
    columns: Vec<Vec<f64>>,
}

impl Log {
    /// An empty log without columns.
    pub fn new() -> Self {
        Self::default()
    }

    /// A log with the given column names, no rows yet, and room for `rows` rows per column.
    pub fn with_columns(names: &[&str], rows: usize) -> Result<Self, LogError> {
        let mut log = Self::new();
        for n in names {
            log.push_column(n, Vec::with_capacity(rows))?;
        }
        Ok(log)
    }

    /// A log from (name, values) pairs; all columns must have the same length.
    pub fn from_columns(
        columns: impl IntoIterator<Item = (String, Vec<f64>)>,
    ) -> Result<Self, LogError> {
        let mut log = Self::new();
        for (n, v) in columns {
            log.push_column(&n, v)?;
        }
        Ok(log)
    }

    /// Add a column at the end; its length must match the existing columns and its name must be
    /// new, non-empty and free of commas, quotes and line breaks.
    pub fn push_column(&mut self, name: &str, values: Vec<f64>) -> Result<(), LogError> {
        if name.is_empty() || name.contains([',', '"', '\n', '\r']) || name.trim() != name {
            return Err(LogError::Invalid(format!(
                "bad column name `{name}` (empty, surrounding spaces, or a comma/quote/line break)"
            )));
        }
        if self.names.iter().any(|n| n == name) {
            return Err(LogError::Invalid(format!("duplicate column `{name}`")));
        }
        if let Some(first) = self.columns.first()
            && first.len() != values.len()
        {
            return Err(LogError::Invalid(format!(
                "column `{name}` has {} rows, the log has {}",
                values.len(),
                first.len()
            )));
        }
        self.names.push(name.to_string());
        self.columns.push(values);
        Ok(())
    }

    /// Append one row (one value per column, in column order).
    pub fn push_row(&mut self, row: &[f64]) -> Result<(), LogError> {
        if row.len() != self.columns.len() {
            return Err(LogError::Invalid(format!(
                "row has {} values, the log has {} columns",
                row.len(),
                self.columns.len()
            )));
        }
        for (c, v) in self.columns.iter_mut().zip(row) {
            c.push(*v);
        }
        Ok(())
    }

    /// Append all rows of `other`, which must have the same column names in the same order.
    pub fn append(&mut self, other: &Log) -> Result<(), LogError> {
        if self.names.is_empty() {
            *self = other.clone();
            return Ok(());
        }
        if self.names != other.names {
            return Err(LogError::Invalid(format!(
                "cannot append: columns {} vs {}",
                self.names.join(","),
                other.names.join(",")
            )));
        }
        for (c, o) in self.columns.iter_mut().zip(&other.columns) {
            c.extend_from_slice(o);
        }
        Ok(())
    }

    /// Column names, in order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// All columns, in the order of [`Log::names`].
    pub fn columns(&self) -> &[Vec<f64>] {
        &self.columns
    }

    /// The column called `name`.
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.index(name).map(|i| self.columns[i].as_slice())
    }

    /// The column called `name`, mutable.
    pub fn column_mut(&mut self, name: &str) -> Option<&mut Vec<f64>> {
        self.index(name).map(move |i| &mut self.columns[i])
    }

    /// Position of the column called `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Number of rows (samples).
    pub fn len(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// True when the log has no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of columns.
    pub fn width(&self) -> usize {
        self.columns.len()
    }

    /// Consume the log into (name, values) pairs.
    pub fn into_columns(self) -> Vec<(String, Vec<f64>)> {
        self.names.into_iter().zip(self.columns).collect()
    }

    /// Error unless every name in `required` is a column; `path` names the file in the error.
    pub fn require(&self, required: &[&str], path: &str) -> Result<(), LogError> {
        let missing: Vec<&str> = required
            .iter()
            .copied()
            .filter(|r| self.index(r).is_none())
            .collect();
        if missing.is_empty() {
            Ok(())
        } else {
            Err(LogError::MissingColumns {
                path: path.to_string(),
                missing: missing.join(","),
                found: self.names.join(","),
            })
        }
    }

    /// Error at the first cell that is not finite, in any column (row 1-based).
    pub fn check_finite(&self, path: &str) -> Result<(), LogError> {
        for (name, col) in self.names.iter().zip(&self.columns) {
            if let Some(i) = col.iter().position(|v| !v.is_finite()) {
                return Err(cell_not_allowed(path, i + 1, name, col[i]));
            }
        }
        Ok(())
    }

    /// The format's cell rule: error at the first cell of a [`REQUIRED`] column that is not
    /// finite, or the first infinite cell of an optional column (optional columns may hold NaN).
    pub fn check_cells(&self, path: &str) -> Result<(), LogError> {
        for (name, col) in self.names.iter().zip(&self.columns) {
            let required = is_required(name);
            if let Some(i) = col.iter().position(|v| !cell_ok(required, *v)) {
                return Err(cell_not_allowed(path, i + 1, name, col[i]));
            }
        }
        Ok(())
    }
}

impl Log {
    /// Check the time column `t` (s): every step from one row to the next within half a period
    /// of `period` (s, > 0), so strictly increasing at the control period. Errors name the row
    /// and say what the step looks like (milliseconds, another rate, a gap). Where a `run`
    /// column changes value a new run starts and its time may restart. A log without `t`
    /// passes.
    pub fn check_time(&self, period: f64, path: &str) -> Result<(), LogError> {
        let Some(t) = self.column("t") else {
            return Ok(());
        };
        if !(period.is_finite() && period > 0.0) {
            return Err(LogError::Invalid(format!(
                "control period {period} s: must be a positive number"
            )));
        }
        let run = self.column("run");
        for (i, w) in t.windows(2).enumerate() {
            let dt = w[1] - w[0];
            if (dt - period).abs() <= 0.5 * period {
                continue;
            }
            // a new run (a `run` id that changes) restarts its own time
            if let Some(r) = run
                && r[i + 1] != r[i]
            {
                continue;
            }
            let hint = if dt <= 0.0 {
                "time does not increase".to_string()
            } else if (dt / (1000.0 * period) - 1.0).abs() < 0.5 {
                "t looks like milliseconds; a log's t is in seconds".to_string()
            } else if dt > period && (dt / period - (dt / period).round()).abs() < 0.1 {
                format!(
                    "a gap of {} periods (dropped samples, or another rate)",
                    (dt / period).round()
                )
            } else {
                format!("a rate of {:.4} Hz", 1.0 / dt)
            };
            return Err(LogError::Cell {
                path: path.to_string(),
                row: i + 2,
                column: "t".into(),
                reason: format!(
                    "t goes from {} to {} s, a step of {dt:.6} s where the control period is {period} s ({hint})",
                    w[0], w[1]
                ),
            });
        }
        Ok(())
    }
}

/// The control period a log's `t` is checked against by default, s (the format's 1 kHz).
pub const PERIOD: f64 = 0.001;

/// True when `name` is one of the [`REQUIRED`] columns.
pub fn is_required(name: &str) -> bool {
    REQUIRED.contains(&name)
}

/// The cell rule: finite in a required column; finite or NaN in an optional one.
fn cell_ok(required: bool, v: f64) -> bool {
    v.is_finite() || (!required && v.is_nan())
}

fn cell_not_allowed(path: &str, row: usize, column: &str, v: f64) -> LogError {
    let what = if is_required(column) {
        "is not a finite number (required column)"
    } else {
        "is not allowed (optional columns may hold NaN, not infinities)"
    };
    LogError::Cell {
        path: path.to_string(),
        row,
        column: column.to_string(),
        reason: format!("{v} {what}"),
    }
}

/// The file formats, chosen by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Comma-separated text with a header row.
    Csv,
    /// NumPy zip archive of float64 arrays.
    Npz,
}

impl Format {
    /// The format of a path by its extension (`.csv` or `.npz`, case-insensitive).
    pub fn of(path: &Path) -> Result<Self, LogError> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("csv") => Ok(Format::Csv),
            Some("npz") => Ok(Format::Npz),
            _ => Err(LogError::Format {
                path: path.display().to_string(),
                reason: "unknown log format: use a .csv or .npz extension".into(),
            }),
        }
    }
}

/// Read a measured log (`.csv` or `.npz`) and check that it has the [`REQUIRED`] columns, with
/// only finite cells in them (optional columns may hold NaN), and its time `t` at [`PERIOD`]
/// (see [`Log::check_time`]).
pub fn read(path: impl AsRef<Path>) -> Result<Log, LogError> {
    read_with(path, &REQUIRED)
}

/// Read a log (`.csv` or `.npz`) that must have the columns in `required` (may be empty); a `t`
/// column, when present, is checked at [`PERIOD`].
pub fn read_with(path: impl AsRef<Path>, required: &[&str]) -> Result<Log, LogError> {
    read_checked(path, required, Some(PERIOD))
}

/// Read a log (`.csv` or `.npz`) that must have the columns in `required`; with `period` (s)
/// a `t` column, when present, must step by it ([`Log::check_time`]), `None` skips that check.
pub fn read_checked(
    path: impl AsRef<Path>,
    required: &[&str],
    period: Option<f64>,
) -> Result<Log, LogError> {
    let path = path.as_ref();
    let shown = path.display().to_string();
    let log = match Format::of(path)? {
        Format::Csv => {
            let bytes = std::fs::read(path).map_err(|source| LogError::Io {
                path: shown.clone(),
                source,
            })?;
            let text = std::str::from_utf8(&bytes).map_err(|e| LogError::Format {
                path: shown.clone(),
                reason: format!("not UTF-8 text: {e}"),
            })?;
            parse_csv(text, &shown)?
        }
        Format::Npz => npz::read(path, &shown)?,
    };
    log.require(required, &shown)?;
    if let Some(p) = period
        && log.index("t").is_some()
    {
        log.check_time(p, &shown)?;
    }
    Ok(log)
}

/// Parse CSV text with a header row into a log; `path` names the source in errors.
///
/// Read with the `csv` crate, so what common data tools write is accepted: quoted headers and
/// cells, CRLF line ends, a UTF-8 byte-order mark, surrounding spaces, and pandas'
/// `DataFrame.to_csv` with its index (a first column whose header is empty is the index and is
/// dropped). An empty cell is NaN ("no value"), allowed in optional columns only. A file
/// separated by `;`, tabs or `|` is refused naming the separator.
pub fn parse_csv(text: &str, path: &str) -> Result<Log, LogError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let format_err = |reason: String| LogError::Format {
        path: path.to_string(),
        reason,
    };
    if text.trim().is_empty() {
        return Err(format_err(
            "empty file (expected a header row such as t,q1,q2,dq1,dq2,tau1,tau2,grf)".into(),
        ));
    }
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header = reader
        .headers()
        .map_err(|e| format_err(format!("unreadable header row: {e}")))?
        .clone();
    let names: Vec<&str> = header.iter().collect();
    if names.iter().all(|n| n.parse::<f64>().is_ok()) {
        return Err(format_err(format!(
            "no header row (the first line is numeric); expected column names such as {}",
            REQUIRED.join(",")
        )));
    }
    if names.len() == 1 {
        for (sep, shown) in [(';', "`;`"), ('\t', "tabs"), ('|', "`|`")] {
            if names[0].contains(sep) {
                return Err(format_err(format!(
                    "the header is one column `{}`: the file is separated by {shown}, a log by \
                     commas (`,`)",
                    names[0]
                )));
            }
        }
    }
    // pandas' DataFrame.to_csv writes its index as a first column with an empty header.
    let skip = usize::from(names.len() > 1 && names[0].is_empty());
    let kept = &names[skip..];
    for (k, n) in kept.iter().enumerate() {
        if n.is_empty() || n.contains('"') {
            return Err(format_err(format!(
                "header column {} has a bad name `{n}`",
                k + skip + 1
            )));
        }
        if kept[..k].contains(n) {
            return Err(format_err(format!("duplicate column `{n}` in the header")));
        }
    }
    let width = names.len();
    let required: Vec<bool> = kept.iter().map(|n| is_required(n)).collect();
    let rows_hint = text.len() / (width * 10).max(1);
    let mut columns: Vec<Vec<f64>> = (0..kept.len())
        .map(|_| Vec::with_capacity(rows_hint))
        .collect();
    let mut record = csv::StringRecord::new();
    let mut row = 0;
    loop {
        match reader.read_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                return Err(LogError::Row {
                    path: path.to_string(),
                    row: row + 1,
                    reason: format!("unreadable: {e}"),
                });
            }
        }
        // A line of only spaces (e.g. a trailing one) is not a row.
        if record.len() == 1 && record[0].is_empty() {
            continue;
        }
        row += 1;
        if record.len() != width {
            return Err(LogError::Row {
                path: path.to_string(),
                row,
                reason: format!("{} cells, the header has {width} columns", record.len()),
            });
        }
        for (k, cell) in record.iter().skip(skip).enumerate() {
            let v = if cell.is_empty() {
                if required[k] {
                    return Err(LogError::Cell {
                        path: path.to_string(),
                        row,
                        column: kept[k].to_string(),
                        reason: "empty cell (a required column needs a finite number)".into(),
                    });
                }
                f64::NAN
            } else {
                cell.parse().map_err(|_| LogError::Cell {
                    path: path.to_string(),
                    row,
                    column: kept[k].to_string(),
                    reason: format!("`{cell}` is not a number"),
                })?
            };
            if !cell_ok(required[k], v) {
                return Err(cell_not_allowed(path, row, kept[k], v));
            }
            columns[k].push(v);
        }
    }
    if columns.first().is_none_or(Vec::is_empty) {
        return Err(format_err("no data rows after the header".into()));
    }
    Log::from_columns(kept.iter().map(|n| n.to_string()).zip(columns)).map_err(|e| {
        LogError::Format {
            path: path.to_string(),
            reason: e.to_string(),
        }
    })
}

/// Write `log` as CSV text (header, then rows) to any writer.
pub fn write_csv_to<W: Write>(out: W, log: &Log) -> std::io::Result<()> {
    let mut w = BufWriter::with_capacity(1 << 20, out);
    w.write_all(log.names.join(",").as_bytes())?;
    w.write_all(b"\n")?;
    let mut buf = zmij::Buffer::new();
    let mut line = String::with_capacity(32 * log.width().max(1));
    for i in 0..log.len() {
        line.clear();
        for (k, col) in log.columns.iter().enumerate() {
            if k > 0 {
                line.push(',');
            }
            let v = col[i];
            if v.is_finite() {
                line.push_str(buf.format_finite(v));
            } else {
                let _ = write!(line, "{v}");
            }
        }
        line.push('\n');
        w.write_all(line.as_bytes())?;
    }
    w.flush()
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Write a log atomically (`.csv` or `.npz` by extension): the data go to a temporary file in the
/// destination directory, which is then renamed into place. An existing destination is an error
/// unless `overwrite`. Cells the reader would refuse are refused: non-finite ones in
/// [`REQUIRED`] columns, infinities anywhere (NaN in optional columns is written as `NaN`).
pub fn write(path: impl AsRef<Path>, log: &Log, overwrite: bool) -> Result<(), LogError> {
    let path = path.as_ref();
    let shown = path.display().to_string();
    let format = Format::of(path)?;
    if log.width() == 0 {
        return Err(LogError::Invalid(format!(
            "{shown}: the log has no columns"
        )));
    }
    log.check_cells(&shown)?;
    let (staged, file) = Staged::create(path, overwrite)?;
    let file = match format {
        Format::Csv => {
            write_csv_to(&file, log).map_err(|e| staged.io(e))?;
            file
        }
        Format::Npz => npz::write(file, log, &shown)?,
    };
    staged.commit(file)
}

/// A file being written beside its destination: a temporary file in the destination's
/// directory (removed when dropped) that [`Staged::commit`] makes durable and moves into place.
pub(crate) struct Staged {
    path: PathBuf,
    shown: String,
    overwrite: bool,
    guard: TmpGuard,
}

impl Staged {
    /// The temporary file for `path`, created empty and open for writing; an existing `path` is
    /// an error unless `overwrite`.
    pub(crate) fn create(path: &Path, overwrite: bool) -> Result<(Self, File), LogError> {
        let shown = path.display().to_string();
        if !overwrite && path.exists() {
            return Err(LogError::Exists { path: shown });
        }
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let file_name = path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_else(|| "log".into());
        let tmp = dir.join(format!(
            ".{file_name}.tmp-{}-{}",
            std::process::id(),
            TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|source| LogError::Io {
                path: shown.clone(),
                source,
            })?;
        let staged = Self {
            path: path.to_path_buf(),
            shown,
            overwrite,
            guard: TmpGuard(tmp),
        };
        Ok((staged, file))
    }

    /// The destination as errors show it.
    pub(crate) fn shown(&self) -> &str {
        &self.shown
    }

    /// An I/O error on this file, naming the destination.
    pub(crate) fn io(&self, source: std::io::Error) -> LogError {
        LogError::Io {
            path: self.shown.clone(),
            source,
        }
    }

    /// Flush `file` (the temporary file, written) to the disk and move it to the destination;
    /// without `overwrite`, a destination that appeared meanwhile is left as it is.
    pub(crate) fn commit(self, file: File) -> Result<(), LogError> {
        file.sync_all().map_err(|e| self.io(e))?;
        drop(file);
        let (tmp, path) = (&self.guard.0, &self.path);
        if self.overwrite {
            std::fs::rename(tmp, path).map_err(|e| self.io(e))?;
        } else {
            // A hard link fails if the destination appeared meanwhile: no silent replacement.
            match std::fs::hard_link(tmp, path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    return Err(LogError::Exists {
                        path: self.shown.clone(),
                    });
                }
                Err(_) => {
                    if path.exists() {
                        return Err(LogError::Exists {
                            path: self.shown.clone(),
                        });
                    }
                    std::fs::rename(tmp, path).map_err(|e| self.io(e))?;
                }
            }
        }
        Ok(())
    }
}

/// Removes the temporary file when dropped (after a rename it is already gone).
struct TmpGuard(PathBuf);

impl Drop for TmpGuard {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}
