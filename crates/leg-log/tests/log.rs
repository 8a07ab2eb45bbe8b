//! Measured-log files: round trips, errors naming file/row/column, atomic writes.

use leg_log::{Log, LogError, REQUIRED, parse_csv, read, read_with, write};

/// A fresh directory for one test's files, removed when dropped.
fn tmpdir(tag: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("leg-log-{tag}-"))
        .tempdir()
        .unwrap()
}

fn sample(rows: usize) -> Log {
    let mut names: Vec<&str> = REQUIRED.to_vec();
    names.push("contact");
    names.push("run");
    let mut log = Log::with_columns(&names, rows).unwrap();
    for i in 0..rows {
        let t = i as f64 * 1e-3;
        log.push_row(&[
            t,
            1.0 + (t * 3.1).sin() / 7.0,
            -2.0 - 1e-300 * t,
            0.1 / 3.0,
            -1.234_567_890_123_456_7e-7,
            12.5,
            -3.0e5,
            36.6 + t,
            (i % 2) as f64,
            (i / 10) as f64,
        ])
        .unwrap();
    }
    log
}

#[test]
fn csv_and_npz_round_trip_exactly() {
    let tmp = tmpdir("rt");
    let d = tmp.path();
    let log = sample(1234);
    for ext in ["csv", "npz"] {
        let p = d.join(format!("a.{ext}"));
        write(&p, &log, false).unwrap();
        let back = read(&p).unwrap();
        assert_eq!(back, log, "{ext}");
        assert_eq!(back.column("grf").unwrap()[3], 36.6 + 0.003);
    }
    // No temporary files left behind.
    let left: Vec<_> = std::fs::read_dir(d).unwrap().collect();
    assert_eq!(left.len(), 2);
    let text = std::fs::read_to_string(d.join("a.csv")).unwrap();
    assert!(text.starts_with("t,q1,q2,dq1,dq2,tau1,tau2,grf,contact,run\n"));
}

#[test]
fn refuses_to_overwrite_unless_asked() {
    let tmp = tmpdir("ow");
    let d = tmp.path();
    let p = d.join("a.csv");
    write(&p, &sample(3), false).unwrap();
    let e = write(&p, &sample(5), false).unwrap_err();
    assert!(matches!(e, LogError::Exists { .. }), "{e}");
    assert_eq!(read(&p).unwrap().len(), 3, "untouched");
    write(&p, &sample(5), true).unwrap();
    assert_eq!(read(&p).unwrap().len(), 5);
}

fn err(text: &str) -> String {
    parse_csv(text, "x.csv")
        .and_then(|l| l.require(&REQUIRED, "x.csv").map(|_| l))
        .unwrap_err()
        .to_string()
}

#[test]
fn errors_name_file_row_and_column() {
    let h = "t,q1,q2,dq1,dq2,tau1,tau2,grf\n";
    let ok = "0,1,2,3,4,5,6,7\n";
    let msg = err(&format!("{h}{ok}0,1,2,3,x,5,6,7\n"));
    assert!(
        msg.contains("x.csv") && msg.contains("row 2") && msg.contains("`dq2`"),
        "{msg}"
    );
    let msg = err(&format!("{h}{ok}{ok}0,1,2,3,4,5,6,NaN\n"));
    assert!(
        msg.contains("row 3") && msg.contains("`grf`") && msg.contains("finite"),
        "{msg}"
    );
    let msg = err(&format!("{h}{ok}0,1,2,3,4,5,6\n"));
    assert!(msg.contains("row 2") && msg.contains("7 cells"), "{msg}");
    let msg = err(&format!("{h}0,1,2,3,4,5,6,7,8\n"));
    assert!(msg.contains("row 1") && msg.contains("9 cells"), "{msg}");
    let msg = err("t,q1,q2,dq1,dq2,tau1,tau2\n0,1,2,3,4,5,6\n");
    assert!(msg.contains("missing") && msg.contains("grf"), "{msg}");
    let msg = err("");
    assert!(msg.contains("empty"), "{msg}");
    let msg = err(h);
    assert!(msg.contains("no data rows"), "{msg}");
    let msg = err("1.0,2.0\n3.0,4.0\n");
    assert!(msg.contains("no header"), "{msg}");
    let msg = err(&format!("t,t,q2\n{ok}"));
    assert!(msg.contains("duplicate"), "{msg}");
    // CRLF, a BOM and extra columns are fine; readers ignore what they do not need.
    let l = parse_csv(
        "\u{feff}t,q1,q2,dq1,dq2,tau1,tau2,grf,extra\r\n0,1,2,3,4,5,6,7,8\r\n",
        "x.csv",
    )
    .unwrap();
    assert_eq!(l.column("extra").unwrap(), &[8.0]);
}

#[test]
fn read_errors_name_the_file() {
    let tmp = tmpdir("rd");
    let d = tmp.path();
    let msg = read(d.join("missing.csv")).unwrap_err().to_string();
    assert!(msg.contains("missing.csv"), "{msg}");
    let msg = read(d.join("a.parquet")).unwrap_err().to_string();
    assert!(msg.contains(".csv or .npz"), "{msg}");
    let p = d.join("bad.npz");
    std::fs::write(&p, b"not a zip").unwrap();
    let msg = read(&p).unwrap_err().to_string();
    assert!(msg.contains("bad.npz") && msg.contains("npz"), "{msg}");
    // Writing refuses NaN (the reader would refuse it).
    let mut log = sample(4);
    log.column_mut("q1").unwrap()[2] = f64::NAN;
    let msg = write(d.join("nan.csv"), &log, false)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("row 3") && msg.contains("`q1`"), "{msg}");
    assert!(!d.join("nan.csv").exists());
}

#[test]
fn read_with_custom_requirements() {
    let tmp = tmpdir("rw");
    let d = tmp.path();
    let p = d.join("est.csv");
    let log = Log::from_columns([("stage1".to_string(), vec![1.0, 2.0])]).unwrap();
    write(&p, &log, false).unwrap();
    assert!(read(&p).is_err());
    assert_eq!(read_with(&p, &["stage1"]).unwrap(), log);
}

#[test]
fn log_building_is_checked() {
    let mut log = Log::with_columns(&["a", "b"], 0).unwrap();
    assert!(log.push_row(&[1.0]).is_err());
    assert!(log.push_column("c", vec![1.0]).is_err());
    assert!(log.push_column("a", vec![]).is_err());
    assert!(log.push_column("x,y", vec![]).is_err());
    log.push_row(&[1.0, 2.0]).unwrap();
    let other = log.clone();
    log.append(&other).unwrap();
    assert_eq!(log.column("b").unwrap(), &[2.0, 2.0]);
}

#[test]
fn optional_columns_may_hold_nan_required_ones_may_not() {
    // A driver export without a model: `stage1`/`bridged` are `nan` (docs/contracts.md: readers
    // ignore what they do not need).
    let h = "t,q1,q2,dq1,dq2,tau1,tau2,grf,stage1,bridged\n";
    let text = format!("{h}0,1,2,3,4,5,6,7,nan,nan\n0.001,1,2,3,4,5,6,7,NaN,1.5\n");
    let log = parse_csv(&text, "drv.csv").unwrap();
    assert!(log.column("stage1").unwrap().iter().all(|v| v.is_nan()));
    assert_eq!(log.column("bridged").unwrap()[1], 1.5);
    assert_eq!(log.column("grf").unwrap(), &[7.0, 7.0]);
    // Same through the files (CSV and NPZ), including a write-read round trip.
    let tmp = tmpdir("nan");
    let d = tmp.path();
    for ext in ["csv", "npz"] {
        let p = d.join(format!("drv.{ext}"));
        write(&p, &log, false).unwrap();
        let back = read(&p).unwrap();
        assert!(back.column("stage1").unwrap().iter().all(|v| v.is_nan()));
        assert_eq!(back.column("bridged").unwrap()[1], 1.5);
        assert_eq!(back.column("q1").unwrap(), log.column("q1").unwrap());
    }
    // Required columns stay strict, naming file, row and column, in both readers.
    for (col, k) in [("q2", 2), ("grf", 7), ("t", 0)] {
        let mut cells = ["0", "1", "2", "3", "4", "5", "6", "7", "nan", "nan"];
        cells[k] = "nan";
        let text = format!("{h}0,1,2,3,4,5,6,7,nan,nan\n{}\n", cells.join(","));
        let msg = parse_csv(&text, "drv.csv").unwrap_err().to_string();
        assert!(
            msg.contains("drv.csv") && msg.contains("row 2") && msg.contains(&format!("`{col}`")),
            "{msg}"
        );
        let mut bad = log.clone();
        bad.column_mut(col).unwrap()[1] = f64::NAN;
        let p = d.join(format!("bad_{col}.npz"));
        assert!(write(&p, &bad, false).is_err());
        assert!(!p.exists());
    }
    // Infinities are refused everywhere, optional columns included.
    let text = format!("{h}0,1,2,3,4,5,6,7,inf,nan\n");
    let msg = parse_csv(&text, "drv.csv").unwrap_err().to_string();
    assert!(msg.contains("row 1") && msg.contains("`stage1`"), "{msg}");
}
