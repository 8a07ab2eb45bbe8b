//! `NpzStream`: an `.npz` log written block by block, in any order and from several threads, is
//! byte for byte the file `write` makes of the same log, appears only when finished, and checks
//! what it is given.

use leg_log::{Log, LogError, NpzStream, REQUIRED, read_with, write};

fn tmpdir(tag: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("leg-log-stream-{tag}-"))
        .tempdir()
        .unwrap()
}

fn names() -> Vec<&'static str> {
    let mut names: Vec<&str> = REQUIRED.to_vec();
    names.extend(["contact", "run", "grf_true"]);
    names
}

fn sample(rows: usize) -> Log {
    let names = names();
    let mut log = Log::with_columns(&names, rows).unwrap();
    for i in 0..rows {
        let t = i as f64 * 1e-3;
        let row: Vec<f64> = (0..names.len())
            .map(|c| (t * (c as f64 + 1.3)).sin() * 10f64.powi(c as i32 - 4) + c as f64)
            .collect();
        log.push_row(&row).unwrap();
    }
    // NaN is allowed in an optional column.
    log.column_mut("grf_true").unwrap()[3] = f64::NAN;
    log
}

/// Rows `a..b` of every column of `log`.
fn block(log: &Log, a: usize, b: usize) -> Vec<&[f64]> {
    log.columns().iter().map(|c| &c[a..b]).collect()
}

#[test]
fn blocks_in_any_order_make_the_file_write_makes() {
    let tmp = tmpdir("bytes");
    let log = sample(2500);
    let whole = tmp.path().join("whole.npz");
    write(&whole, &log, false).unwrap();
    let streamed = tmp.path().join("streamed.npz");
    let s = NpzStream::create(&streamed, &names(), 2500, false).unwrap();
    assert!(
        !streamed.exists(),
        "nothing at the destination before finish"
    );
    // Out of order, uneven, an empty block, two threads at once.
    let cuts = [(1700, 2500), (0, 1), (900, 1700), (1, 900), (5, 5)];
    std::thread::scope(|scope| {
        for part in cuts.chunks(2) {
            let (s, log) = (&s, &log);
            scope.spawn(move || {
                for &(a, b) in part {
                    s.write_rows(a, &block(log, a, b)).unwrap();
                }
            });
        }
    });
    s.finish().unwrap();
    assert_eq!(
        std::fs::read(&streamed).unwrap(),
        std::fs::read(&whole).unwrap()
    );
    let back = read_with(&streamed, &REQUIRED).unwrap();
    assert_eq!(back.names(), log.names());
    for (a, b) in back.columns().iter().zip(log.columns()) {
        assert!(a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()));
    }
    // Only the finished file is left in the folder.
    let mut files: Vec<String> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    assert_eq!(files, ["streamed.npz", "whole.npz"]);
}

#[test]
fn an_unfinished_stream_leaves_nothing() {
    let tmp = tmpdir("drop");
    let log = sample(100);
    let out = tmp.path().join("gone.npz");
    {
        let s = NpzStream::create(&out, &names(), 100, false).unwrap();
        s.write_rows(0, &block(&log, 0, 50)).unwrap();
    }
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
    // Rows never written: finish refuses, naming them, and leaves nothing either.
    let s = NpzStream::create(&out, &names(), 100, false).unwrap();
    s.write_rows(0, &block(&log, 0, 40)).unwrap();
    s.write_rows(60, &block(&log, 60, 100)).unwrap();
    let e = s.finish().unwrap_err().to_string();
    assert!(e.contains("rows 40..60 were never written"), "{e}");
    let s = NpzStream::create(&out, &names(), 100, false).unwrap();
    s.write_rows(0, &block(&log, 0, 60)).unwrap();
    s.write_rows(50, &block(&log, 50, 100)).unwrap();
    let e = s.finish().unwrap_err().to_string();
    assert!(e.contains("written twice"), "{e}");
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}

#[test]
fn the_destination_and_the_blocks_are_checked() {
    let tmp = tmpdir("checks");
    let log = sample(20);
    let there = tmp.path().join("there.npz");
    std::fs::write(&there, b"kept").unwrap();
    assert!(matches!(
        NpzStream::create(&there, &names(), 20, false),
        Err(LogError::Exists { .. })
    ));
    assert_eq!(std::fs::read(&there).unwrap(), b"kept");
    for (path, words) in [
        (tmp.path().join("x.csv"), "npz"),
        (tmp.path().join("x.parquet"), "unknown log format"),
        (there.join("inside.npz"), "there.npz"),
    ] {
        let e = NpzStream::create(&path, &names(), 20, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains(words), "{path:?}: {e}");
    }
    assert!(NpzStream::create(tmp.path().join("d.npz"), &["t", "t"], 20, false).is_err());
    let s = NpzStream::create(tmp.path().join("ok.npz"), &names(), 20, false).unwrap();
    let e = s
        .write_rows(15, &block(&log, 0, 10))
        .unwrap_err()
        .to_string();
    assert!(e.contains("past the log's 20 rows"), "{e}");
    let e = s
        .write_rows(0, &block(&log, 0, 10)[1..])
        .unwrap_err()
        .to_string();
    assert!(e.contains("columns given"), "{e}");
    let mut bad: Vec<Vec<f64>> = block(&log, 0, 10).iter().map(|c| c.to_vec()).collect();
    bad[7][4] = f64::INFINITY;
    let bad: Vec<&[f64]> = bad.iter().map(Vec::as_slice).collect();
    let e = s.write_rows(0, &bad).unwrap_err().to_string();
    assert!(e.contains("row 5, column `grf`"), "{e}");
    assert!(NpzStream::fits(&names(), 1_303_309));
    assert!(!NpzStream::fits(&names(), 1 << 29));
}
