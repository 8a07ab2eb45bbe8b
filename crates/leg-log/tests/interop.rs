//! CSV as common data tools write it (pandas' `to_csv` with its index, quoting, BOM, empty
//! cells), a wrong separator named, and `t` checked against the control period.

use leg_log::{PERIOD, parse_csv, read, read_checked, write};

const H: &str = "t,q1,q2,dq1,dq2,tau1,tau2,grf";

fn rows(n: usize, dt: f64) -> String {
    (0..n)
        .map(|i| format!("{},1,2,3,4,5,6,{}\n", i as f64 * dt, 40 + i))
        .collect()
}

#[test]
fn pandas_index_quotes_bom_and_empty_cells() {
    // df.to_csv(path): the index first under an empty header, NaN as an empty cell.
    let text = "\u{feff},\"t\",\"q1\",q2,dq1,dq2,tau1,tau2,grf,\"stage1\"\r\n\
         0,0.0,1,2,3,4,5,6,7,\r\n1,0.001,\"1.5\",2,3,4,5,6,7,8.5\r\n";
    let log = parse_csv(text, "p.csv").unwrap();
    assert_eq!(log.names()[0], "t");
    assert_eq!(log.width(), 9);
    assert_eq!(log.column("q1").unwrap(), &[1.0, 1.5]);
    let s1 = log.column("stage1").unwrap();
    assert!(s1[0].is_nan() && s1[1] == 8.5);
    // An empty required cell is refused, naming row and column.
    let msg = parse_csv(&format!("{H}\n0,1,2,,4,5,6,7\n"), "p.csv")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("row 1") && msg.contains("`dq1`") && msg.contains("empty"));
    // An empty header anywhere but first is still a bad name.
    let msg = parse_csv("t,,q1\n0,1,2\n", "p.csv")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("header column 2"), "{msg}");
    // Python's float() reads `1_0` as 10; a log reader must not.
    let msg = parse_csv(&format!("{H}\n0,1_0,2,3,4,5,6,7\n"), "p.csv")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("`1_0` is not a number"), "{msg}");
}

#[test]
fn a_wrong_separator_is_named() {
    for (sep, name) in [(";", "`;`"), ("\t", "tabs")] {
        let text = format!(
            "{}\n{}\n",
            H.replace(',', sep),
            "0;1;2;3;4;5;6;7".replace(';', sep)
        );
        let msg = parse_csv(&text, "s.csv").unwrap_err().to_string();
        assert!(msg.contains(&format!("separated by {name}")), "{msg}");
    }
}

#[test]
fn time_is_checked_against_the_control_period() {
    let tmp = tempdir("interop");
    let d = tmp.path();
    let p = d.join("t.csv");
    let cases = [
        (rows(50, PERIOD), None),
        (rows(50, 1.0), Some(("row 2", "milliseconds"))),
        (rows(50, 0.01), Some(("row 2", "gap of 10 periods"))),
        (rows(50, 0.0), Some(("row 2", "does not increase"))),
        (rows(50, -PERIOD), Some(("row 2", "does not increase"))),
        (rows(50, 0.0004), Some(("row 2", "Hz"))),
    ];
    for (body, want) in cases {
        std::fs::write(&p, format!("{H}\n{body}")).unwrap();
        match (read(&p), want) {
            (Ok(log), None) => assert_eq!(log.len(), 50),
            (Err(e), Some((row, hint))) => {
                let msg = e.to_string();
                assert!(
                    msg.contains("t.csv") && msg.contains(row) && msg.contains("`t`"),
                    "{msg}"
                );
                assert!(msg.contains(hint), "{msg}");
            }
            (r, w) => panic!("{r:?} vs {w:?}"),
        }
    }
    // A gap in the middle names the row after it; another robot's period reads when told.
    let mut body = rows(30, PERIOD);
    body.push_str("0.0331,1,2,3,4,5,6,7\n");
    std::fs::write(&p, format!("{H}\n{body}")).unwrap();
    let msg = read(&p).unwrap_err().to_string();
    assert!(msg.contains("row 31"), "{msg}");
    assert!(read_checked(&p, &[], None).is_ok());
    std::fs::write(&p, format!("{H}\n{}", rows(20, 0.002))).unwrap();
    assert!(read(&p).is_err());
    assert_eq!(read_checked(&p, &[], Some(0.002)).unwrap().len(), 20);
    // Writing then reading keeps working for a proper log, CSV and npz alike.
    let log = read_checked(&p, &[], Some(0.002)).unwrap();
    let q = d.join("t.npz");
    write(&q, &log, true).unwrap();
    assert!(read(&q).unwrap_err().to_string().contains("t.npz"));
}

#[test]
fn zero_byte_and_corrupt_npz_are_refused_by_name() {
    let tmp = tempdir("npz");
    let d = tmp.path();
    for (name, bytes) in [
        ("empty.npz", &b""[..]),
        ("junk.npz", &b"PK\x03\x04junk"[..]),
    ] {
        let p = d.join(name);
        std::fs::write(&p, bytes).unwrap();
        let msg = read(&p).unwrap_err().to_string();
        assert!(msg.contains(name) && msg.contains("npz"), "{msg}");
    }
}

#[test]
fn time_may_restart_where_a_new_run_starts() {
    let tmp = tempdir("runs");
    let d = tmp.path();
    let p = d.join("runs.csv");
    // two runs of 20 rows, each with its own time from 0
    let body: String = (0..40)
        .map(|i| {
            let (run, k) = (i / 20, i % 20);
            format!("{},1,2,3,4,5,6,{},{run}\n", k as f64 * PERIOD, 40 + i)
        })
        .collect();
    std::fs::write(&p, format!("{H},run\n{body}")).unwrap();
    assert_eq!(read(&p).unwrap().len(), 40);
    // the same rows without the run column: time goes back at row 21
    let plain: String = body
        .lines()
        .map(|l| format!("{}\n", l.rsplit_once(',').unwrap().0))
        .collect();
    std::fs::write(&p, format!("{H}\n{plain}")).unwrap();
    let msg = read(&p).unwrap_err().to_string();
    assert!(
        msg.contains("row 21") && msg.contains("does not increase"),
        "{msg}"
    );
}

/// A fresh directory for one test's files, removed when dropped.
fn tempdir(what: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("leg-log-{what}-"))
        .tempdir()
        .unwrap()
}
