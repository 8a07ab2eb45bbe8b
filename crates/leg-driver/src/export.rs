//! `leg-driver export LOG --csv OUT`: the project's measured-log format
//! (`t,q1,q2,dq1,dq2,tau1,tau2,grf` at 1 kHz, then optional columns) from a driver MCAP log.
//!
//! `grf` is the load-cell force; optional columns follow: `contact`, `grf_x`, `z_base`,
//! `grf_true` (simulator runs only), `h_d`, then driver extras `stage1`, `bridged` (N), the
//! observer estimates under their names (`smo`, `momentum`; N), `loadcell_age` (s), `mode`,
//! `faults`, and the references and measurements `q1_d,q2_d` (rad) and `tau1_motor,tau2_motor`
//! (the torques the motors report, motor side, N m). Optional columns may hold `nan` ("no value", e.g. `stage1` before a model is
//! loaded, an observer while warming up on an invalid sample), as the measured-log readers
//! accept; an optional column with no value on any row is left out. Required columns are written
//! as they are (a NaN `grf` without a load cell is reported, strict readers refuse it). The write
//! is atomic (temporary file, then rename) and refuses to overwrite unless asked.
//!
//! Timing: a row holds the state read at tick k and the torque commanded at tick k, which acts
//! over the control interval that follows; the force that interval produces is what the load
//! cell (and, in simulation, the plant) reports at tick k + 1. So `grf` and the simulator's
//! force columns (`grf_x`, `grf_true`, `contact`, `loadcell_age`) of row k are taken from tick
//! k + 1, as in `grf-train simulate` logs, and the last tick (whose interval was never
//! measured) is not exported.
//!
//! Integrity: the log is read with every chunk CRC and every message checked
//! ([`crate::mcaplog::read_log`]). A log with damage or gaps (a bad chunk, an unparseable
//! message, records the loop dropped) is refused with each problem and where it is, unless
//! `salvage` is asked for: then every intact chunk is exported and each gap listed. A row is
//! only written when its next tick is there (its force comes from it), so no row ever takes its
//! force from a tick after a gap. Ticks the real-time loop skipped (deadline misses) are not
//! damage: the rows next to them are left out and counted. A log cut short by a killed run is
//! exported up to its last complete chunk and said so.

use std::io::Write;
use std::path::Path;

use thiserror::Error;

use crate::estimators::MAX_OBSERVERS;
use crate::mcaplog::{LogError, read_log};
use crate::record::{Mode, TickRecord};

/// Export errors.
#[derive(Debug, Error)]
pub enum ExportError {
    /// Reading the log failed.
    #[error(transparent)]
    Log(#[from] LogError),
    /// Writing the CSV failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The output exists.
    #[error("{path}: exists (pass --overwrite to replace it)")]
    Exists {
        /// The file.
        path: String,
    },
    /// The log is damaged or has gaps; `salvage` exports what is intact.
    #[error(
        "{path}: the log is damaged or has gaps ({} problem(s)): {}; pass --salvage to export the intact records and list each gap",
        problems.len(),
        list(problems)
    )]
    Damaged {
        /// The log file.
        path: String,
        /// Each problem, with where it is.
        problems: Vec<String>,
    },
    /// Nothing to export.
    #[error("{path}: no running ticks to export (use --all for every tick)")]
    Empty {
        /// The log file.
        path: String,
    },
}

fn list(problems: &[String]) -> String {
    const SHOWN: usize = 8;
    let mut s = problems
        .iter()
        .take(SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join("; ");
    if problems.len() > SHOWN {
        s.push_str(&format!("; ... and {} more", problems.len() - SHOWN));
    }
    s
}

/// What an export wrote.
#[derive(Debug, Clone)]
pub struct ExportSummary {
    /// Data rows written.
    pub rows: usize,
    /// False when the log was cut short (killed run).
    pub complete: bool,
    /// Column names.
    pub columns: Vec<String>,
    /// Optional columns left out because they hold no value (NaN) on every exported row (unused
    /// observer slots are not listed).
    pub left_out: Vec<String>,
    /// True when a required column holds NaN (e.g. no load cell): strict readers refuse it.
    pub nonfinite_required: bool,
    /// With `salvage`: each damaged or missing stretch of the log, with where it is (empty for
    /// an intact log).
    pub gaps: Vec<String>,
    /// Rows left out because their next tick is missing (after a gap, or a tick the real-time
    /// loop skipped).
    pub rows_left_out: usize,
    /// Ticks the real-time loop skipped (deadline misses), as stretches.
    pub skipped: usize,
}

fn num(out: &mut String, v: f64) {
    use std::fmt::Write as _;
    if v.is_finite() {
        let _ = write!(out, "{v}");
    } else {
        out.push_str("nan");
    }
}

/// Export `log` to CSV `out`. `all` includes homing and stopping ticks (with `t` since the loop
/// started); otherwise only running ticks with `t` on the trajectory. A damaged or gapped log
/// is refused unless `salvage` (module docs).
pub fn export_csv(
    log: &Path,
    out: &Path,
    all: bool,
    overwrite: bool,
    salvage: bool,
) -> Result<ExportSummary, ExportError> {
    let ostr = out.display().to_string();
    if out.exists() && !overwrite {
        return Err(ExportError::Exists { path: ostr });
    }
    let contents = read_log(log)?;
    let gaps: Vec<String> = contents.problems.iter().map(|p| p.to_string()).collect();
    if !gaps.is_empty() && !salvage {
        return Err(ExportError::Damaged {
            path: log.display().to_string(),
            problems: gaps,
        });
    }
    // (this tick, next tick) pairs: the force columns come from the next tick (module docs);
    // a row whose next tick is missing is left out.
    let wanted = |w: &&[TickRecord]| all || w[0].mode == Mode::Running;
    let rows_left_out = contents
        .ticks
        .windows(2)
        .filter(wanted)
        .filter(|w| w[1].tick != w[0].tick + 1)
        .count();
    let ticks: Vec<(&TickRecord, &TickRecord)> = contents
        .ticks
        .windows(2)
        .filter(wanted)
        .filter(|w| w[1].tick == w[0].tick + 1)
        .map(|w| (&w[0], &w[1]))
        .collect();
    if ticks.is_empty() {
        return Err(ExportError::Empty {
            path: log.display().to_string(),
        });
    }
    // Columns as (name, value of a record). Optional columns may hold NaN ("no value", e.g.
    // `stage1` before a model is loaded); one with no value on any exported row is left out.
    type Get = Box<dyn Fn(&(&TickRecord, &TickRecord)) -> f64>;
    let col = |name: &str, f: fn(&TickRecord) -> f64| -> (String, Get) {
        (
            name.into(),
            Box::new(move |p: &(&TickRecord, &TickRecord)| f(p.0)),
        )
    };
    let next = |name: &str, f: fn(&TickRecord) -> f64| -> (String, Get) {
        (
            name.into(),
            Box::new(move |p: &(&TickRecord, &TickRecord)| f(p.1)),
        )
    };
    let mut cols: Vec<(String, Get)> = vec![
        if all {
            col("t", |r| r.t)
        } else {
            col("t", |r| r.t_traj)
        },
        col("q1", |r| r.q[0]),
        col("q2", |r| r.q[1]),
        col("dq1", |r| r.dq[0]),
        col("dq2", |r| r.dq[1]),
        col("tau1", |r| r.tau[0]),
        col("tau2", |r| r.tau[1]),
        next("grf", |r| r.grf),
    ];
    let required = cols.len();
    let mut optional: Vec<(String, Get)> = vec![
        next("contact", |r| r.sim_contact),
        next("grf_x", |r| r.sim_grf_x),
        col("z_base", |r| r.sim_z),
        next("grf_true", |r| r.sim_grf),
        col("h_d", |r| r.h_d),
        col("stage1", |r| r.stage1),
        col("bridged", |r| r.bridged),
    ];
    // Observer estimates under the observers' names (`smo`, `momentum`) from the run metadata.
    let names = contents.observer_names();
    for i in 0..MAX_OBSERVERS {
        let name = names
            .get(i)
            .cloned()
            .unwrap_or_else(|| format!("observer{i}"));
        optional.push((
            name,
            Box::new(move |p: &(&TickRecord, &TickRecord)| p.0.observers[i]),
        ));
    }
    optional.push(next("loadcell_age", |r| r.loadcell_age));
    optional.push(col("mode", |r| f64::from(r.mode as u8)));
    optional.push(col("faults", |r| f64::from(r.faults)));
    optional.push(col("q1_d", |r| r.q_d[0]));
    optional.push(col("q2_d", |r| r.q_d[1]));
    optional.push(col("tau1_motor", |r| r.motor_torque[0]));
    optional.push(col("tau2_motor", |r| r.motor_torque[1]));
    let mut left_out = Vec::new();
    for (name, f) in optional {
        if ticks.iter().any(|r| f(r).is_finite()) {
            cols.push((name, f));
        } else if !name.starts_with("observer") {
            left_out.push(name);
        }
    }
    // Rows on both sides of left-out ticks are contiguous stretches of their own: a `run`
    // column (0, 1, ...) marks them, so readers neither check `t` across a gap nor build a
    // history window over one. A log without gaps gets no `run` column.
    let mut segment = Vec::with_capacity(ticks.len());
    let mut id = 0u32;
    for (i, r) in ticks.iter().enumerate() {
        if i > 0 && r.0.tick != ticks[i - 1].0.tick + 1 {
            id += 1;
        }
        segment.push(id);
    }
    let mut columns: Vec<String> = cols.iter().map(|(n, _)| n.clone()).collect();
    if id > 0 {
        columns.push("run".into());
    }
    let mut text = String::with_capacity(ticks.len() * 200);
    text.push_str(&columns.join(","));
    text.push('\n');
    for (r, seg) in ticks.iter().zip(&segment) {
        for (i, (_, f)) in cols.iter().enumerate() {
            if i > 0 {
                text.push(',');
            }
            num(&mut text, f(r));
        }
        if id > 0 {
            text.push(',');
            num(&mut text, f64::from(*seg));
        }
        text.push('\n');
    }
    let nonfinite_required = ticks
        .iter()
        .any(|r| cols[..required].iter().any(|(_, f)| !f(r).is_finite()));
    let dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = dir.join(format!(
        ".{}.tmp{}",
        out.file_name()
            .map(|s| s.to_string_lossy())
            .unwrap_or_default(),
        std::process::id()
    ));
    let io = |source| ExportError::Io {
        path: ostr.clone(),
        source,
    };
    {
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(text.as_bytes()).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    std::fs::rename(&tmp, out).map_err(io)?;
    Ok(ExportSummary {
        rows: ticks.len(),
        complete: contents.complete,
        columns,
        left_out,
        nonfinite_required,
        gaps,
        rows_left_out,
        skipped: contents.skipped.len(),
    })
}
