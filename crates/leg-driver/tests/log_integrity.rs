//! Logs never lose or corrupt data silently: chunk CRCs and every message are checked on
//! export, a damaged or gapped log is refused naming where, `--salvage` exports every intact
//! chunk and lists each gap, dropped records and a full disk are reported, and `[log]` numbers
//! are range-checked.

use std::collections::BTreeMap;
use std::io::{Cursor, Seek, SeekFrom, Write};
use std::process::{Command, Output};
use std::sync::{Arc, Mutex};

use leg_driver::export::{ExportError, export_csv};
use leg_driver::mcaplog::{
    LogError, LogSink, ProblemKind, read_log, read_log_bytes, start_log, start_log_to, tick_schema,
};
use leg_driver::record::{Mode, TickRecord};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_leg-driver"))
}

fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("leg-driver-log-")
        .tempdir()
        .expect("temporary directory")
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `crates/leg-driver/config/sim.toml` with `extra` appended, written into `dir`.
fn config_with(dir: &std::path::Path, extra: &str) -> std::path::PathBuf {
    let p = dir.join("c.toml");
    std::fs::write(&p, format!("{}\n{extra}\n", leg_driver::config::SIM_CONFIG)).unwrap();
    p
}

/// The acceptance run: `run --sim --fast --duration 2 --config C --log X.mcap`.
fn fast_run(dir: &std::path::Path, extra: &str, name: &str) -> std::path::PathBuf {
    let cfg = config_with(dir, extra);
    let log = dir.join(name);
    let out = bin()
        .args(["run", "--sim", "--fast", "--duration", "2", "--config"])
        .arg(&cfg)
        .arg("--log")
        .arg(&log)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    log
}

fn export(log: &std::path::Path, csv: &std::path::Path, extra: &[&str]) -> Output {
    bin()
        .arg("export")
        .arg(log)
        .arg("--csv")
        .arg(csv)
        .args(extra)
        .output()
        .unwrap()
}

/// Offsets of the top-level chunk records (opcode 0x06) of an MCAP file.
fn chunk_offsets(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if op == 0x06 {
            out.push((pos, pos + 9 + len));
        }
        pos += 9 + len;
    }
    out
}

/// The `t` column of an exported CSV.
fn times(csv: &std::path::Path) -> Vec<f64> {
    let text = std::fs::read_to_string(csv).unwrap();
    text.lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect()
}

#[test]
fn a_digit_flipped_in_an_uncompressed_log_is_refused_then_salvaged() {
    let dir = scratch();
    let log = fast_run(dir.path(), "[log]\ncompress = false", "x.mcap");
    let clean = dir.path().join("clean.csv");
    let out = export(&log, &clean, &[]);
    assert!(out.status.success(), "{}", text(&out));
    let full = times(&clean).len();
    assert_eq!(full, 2000);

    // Flip a digit inside a tick message in the middle of the file.
    let mut bytes = std::fs::read(&log).unwrap();
    let chunks = chunk_offsets(&bytes);
    assert!(chunks.len() > 4, "{} chunks", chunks.len());
    let (c0, c1) = chunks[chunks.len() / 2];
    let key = b"\"q\":[";
    let at = (c0..c1 - key.len())
        .find(|&i| &bytes[i..i + key.len()] == key)
        .expect("a tick message in the chunk")
        + key.len();
    let digit = (at..c1).find(|&i| bytes[i].is_ascii_digit()).unwrap();
    bytes[digit] = if bytes[digit] == b'9' {
        b'8'
    } else {
        bytes[digit] + 1
    };
    std::fs::write(&log, &bytes).unwrap();

    let y = dir.path().join("y.csv");
    let out = export(&log, &y, &[]);
    assert!(!out.status.success(), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("byte {c0}")) && err.contains("CRC"),
        "{err}"
    );
    assert!(err.contains("--salvage"), "{err}");
    assert!(!y.exists(), "nothing written for a refused log");

    let out = export(&log, &y, &["--salvage"]);
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("gap: byte"), "{stdout}");
    let t = times(&y);
    assert!(
        t.len() < full && t.len() > full / 2,
        "{} of {full}",
        t.len()
    );
    // Chunks after the bad one are exported too: the rows reach the end of the run.
    let t_clean = times(&clean);
    assert_eq!(t.last(), t_clean.last());
    // No row takes its force across the gap: each row's time is one the clean export had.
    assert!(t.iter().all(|v| t_clean.contains(v)));
}

#[test]
fn one_bad_compressed_chunk_keeps_every_later_intact_chunk_with_salvage() {
    let dir = scratch();
    let log = fast_run(dir.path(), "", "z.mcap");
    let mut bytes = std::fs::read(&log).unwrap();
    let chunks = chunk_offsets(&bytes);
    assert!(chunks.len() > 4);
    let (c0, c1) = chunks[1];
    // Damage the compressed payload (past the chunk header).
    let mid = (c0 + c1) / 2;
    bytes[mid] ^= 0xFF;
    bytes[mid + 1] ^= 0x55;
    let c = read_log_bytes(&bytes, "z.mcap").unwrap();
    assert!(c.complete, "a damaged middle is not a cut-short end");
    let bad: Vec<_> = c
        .problems
        .iter()
        .filter(|p| p.kind == ProblemKind::BadChunk)
        .collect();
    assert_eq!(bad.len(), 1, "{:?}", c.problems);
    assert_eq!(bad[0].offset, Some(c0 as u64));
    let (a, b) = bad[0].ticks.expect("the ticks the chunk held");
    assert!(b >= a);
    // Every tick after the bad chunk is there, up to the last.
    let after = c.ticks.iter().filter(|r| r.tick > b).count();
    let stats_ticks = c.stats.as_ref().unwrap()["ticks"].as_u64().unwrap();
    assert_eq!(after as u64, stats_ticks - b - 1);
    std::fs::write(&log, &bytes).unwrap();
    let csv = dir.path().join("z.csv");
    let e = export_csv(&log, &csv, false, false, false).unwrap_err();
    assert!(matches!(e, ExportError::Damaged { .. }), "{e}");
    let s = export_csv(&log, &csv, false, false, true).unwrap();
    assert_eq!(s.gaps.len(), 1, "{:?}", s.gaps);
    assert!(s.rows > 1000);
}

#[test]
fn unparseable_messages_are_listed_not_dropped() {
    let dir = scratch();
    let log = fast_run(dir.path(), "[log]\ncompress = false", "m.mcap");
    let mut bytes = std::fs::read(&log).unwrap();
    // Break a tick message's JSON in a way only the parser sees, then repair the chunk CRC
    // so the damage is in the message, not the chunk: "mode":"Running" -> "mode":"Runnin!".
    let chunks = chunk_offsets(&bytes);
    let (c0, c1) = chunks[chunks.len() / 2];
    let key = b"\"Running\"";
    let at = (c0..c1 - key.len())
        .find(|&i| &bytes[i..i + key.len()] == key)
        .unwrap();
    bytes[at + 7] = b'!';
    // Chunk layout: start u64, end u64, uncompressed size u64, CRC u32 (at +9+24), compression
    // string, records length u64, records.
    let body = c0 + 9;
    let clen = u32::from_le_bytes(bytes[body + 28..body + 32].try_into().unwrap()) as usize;
    let records = body + 32 + clen + 8;
    let crc = crc32(&bytes[records..c1]);
    bytes[body + 24..body + 28].copy_from_slice(&crc.to_le_bytes());
    let c = read_log_bytes(&bytes, "m.mcap").unwrap();
    assert_eq!(c.bad_messages, 1);
    let p: Vec<_> = c
        .problems
        .iter()
        .filter(|p| p.kind == ProblemKind::BadMessage)
        .collect();
    assert_eq!(p.len(), 1, "{:?}", c.problems);
    assert!(p[0].to_string().contains("cannot be parsed"), "{}", p[0]);
    let (a, b) = p[0].ticks.unwrap();
    assert_eq!(a, b, "one record lost");
}

fn crc32(bytes: &[u8]) -> u32 {
    // Reference CRC-32 (IEEE), bitwise.
    let mut c = !0u32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

#[test]
fn log_numbers_out_of_range_are_refused_by_check_naming_the_field() {
    let dir = scratch();
    for (extra, field) in [
        ("[log]\nqueue = 16", "log.queue"),
        ("[log]\nqueue = 1000000000000", "log.queue"),
        ("[log]\nqueue = 1e12", "queue"),
        ("[log]\nchunk_size = 0", "log.chunk_size"),
    ] {
        let cfg = config_with(dir.path(), extra);
        let out = bin()
            .arg("check")
            .arg("--config")
            .arg(&cfg)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "{extra}: {}", text(&out));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(field), "{extra}: {err}");
    }
    let cfg = config_with(dir.path(), "[log]\nqueue = 4096\ncompress = false");
    let out = bin()
        .arg("check")
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
}

/// A sink whose writes block while `gate` is closed, into a shared buffer.
#[derive(Clone)]
struct GateSink {
    buf: Arc<Mutex<Cursor<Vec<u8>>>>,
    gate: Arc<(Mutex<bool>, std::sync::Condvar)>,
    /// Fail with ENOSPC once a write would go past this many bytes, and from then on (a full
    /// disk stays full).
    full_at: Option<u64>,
    full: Arc<std::sync::atomic::AtomicBool>,
}

impl GateSink {
    fn new(full_at: Option<u64>) -> Self {
        Self {
            buf: Arc::default(),
            gate: Arc::new((Mutex::new(true), std::sync::Condvar::new())),
            full_at,
            full: Arc::default(),
        }
    }
    fn set_open(&self, open: bool) {
        *self.gate.0.lock().unwrap() = open;
        self.gate.1.notify_all();
    }
    fn bytes(&self) -> Vec<u8> {
        self.buf.lock().unwrap().get_ref().clone()
    }
}

impl Write for GateSink {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        let mut open = self.gate.0.lock().unwrap();
        while !*open {
            open = self.gate.1.wait(open).unwrap();
        }
        let mut c = self.buf.lock().unwrap();
        let over = self
            .full_at
            .is_some_and(|limit| c.position() + b.len() as u64 > limit);
        if over {
            self.full.store(true, std::sync::atomic::Ordering::Relaxed);
        }
        if self.full.load(std::sync::atomic::Ordering::Relaxed) {
            return Err(std::io::Error::from_raw_os_error(libc::ENOSPC));
        }
        c.write(b)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for GateSink {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.buf.lock().unwrap().seek(pos)
    }
}

impl LogSink for GateSink {}

fn record(tick: u64) -> TickRecord {
    TickRecord {
        tick,
        t: tick as f64 * 0.001,
        t_traj: tick as f64 * 0.001,
        mode: Mode::Running,
        q: [0.1, 0.2],
        dq: [0.0; 2],
        tau: [0.0; 2],
        q_d: [0.1, 0.2],
        grf: 30.0,
        ..Default::default()
    }
}

#[test]
fn dropped_records_are_reported_and_their_log_is_refused_without_salvage() {
    let sink = GateSink::new(None);
    let (mut p, w) = start_log_to(
        sink.clone(),
        "mem.mcap",
        16,
        64 * 1024,
        false,
        BTreeMap::new(),
    )
    .unwrap();
    // The writer stalls (a slow disk): the 16-record queue overflows.
    sink.set_open(false);
    for k in 0..2000 {
        p.push(record(k));
    }
    assert!(p.dropped > 0);
    let dropped = p.dropped;
    sink.set_open(true);
    let stats = format!(r#"{{"ticks":2000,"dropped":{dropped}}}"#);
    let report = w.finish(Some(stats));
    assert_eq!(report.dropped, dropped);
    assert!(!report.is_complete());
    let line = report.describe("mem.mcap");
    assert!(
        line.contains(&format!("{dropped} records DROPPED")),
        "{line}"
    );
    assert_eq!(report.written + dropped, 2000);

    let bytes = sink.bytes();
    let c = read_log_bytes(&bytes, "mem.mcap").unwrap();
    assert!(c.complete);
    let drops: u64 = c
        .problems
        .iter()
        .filter(|p| p.kind == ProblemKind::Dropped)
        .map(|p| p.ticks.map_or(0, |(a, b)| b - a + 1))
        .sum();
    assert_eq!(drops, dropped, "{:?}", c.problems);
    let dir = scratch();
    let log = dir.path().join("dropped.mcap");
    std::fs::write(&log, &bytes).unwrap();
    let csv = dir.path().join("d.csv");
    let out = export(&log, &csv, &[]);
    assert!(!out.status.success(), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("dropped by the loop"),
        "{}",
        text(&out)
    );
    let out = export(&log, &csv, &["--salvage"]);
    assert!(out.status.success(), "{}", text(&out));
    // Rows only where the next tick is there: consecutive rows are 1 ms apart or skip a gap,
    // never a row whose force came from after a gap.
    let c = read_log(&log).unwrap();
    let kept = times(&csv);
    let ticks: std::collections::BTreeSet<u64> = c.ticks.iter().map(|r| r.tick).collect();
    for t in kept {
        let k = (t * 1000.0).round() as u64;
        assert!(ticks.contains(&k) && ticks.contains(&(k + 1)), "row {k}");
    }
}

#[test]
fn ticks_the_loop_skipped_split_the_export_into_runs() {
    // Ticks 100..150 were never run (deadline misses): not damage, but no row spans them.
    let sink = GateSink::new(None);
    let (mut p, w) = start_log_to(
        sink.clone(),
        "skip.mcap",
        4096,
        64 * 1024,
        false,
        BTreeMap::new(),
    )
    .unwrap();
    for k in (0..100).chain(150..250) {
        p.push(record(k));
    }
    assert!(w.finish(None).is_complete());
    let dir = scratch();
    let log = dir.path().join("skip.mcap");
    std::fs::write(&log, sink.bytes()).unwrap();
    let csv = dir.path().join("s.csv");
    let out = export(&log, &csv, &[]);
    assert!(out.status.success(), "{}", text(&out));
    // Each stretch is a run of its own (a `run` column), so readers check `t` and build
    // history windows within a stretch only: within a run rows are 1 ms apart, and the run id
    // steps by one exactly where time jumps.
    let body = std::fs::read_to_string(&csv).unwrap();
    let mut lines = body.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let at = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (it, ir) = (at("t"), at("run"));
    let rows: Vec<(f64, f64)> = lines
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (v[it], v[ir])
        })
        .collect();
    let mut runs = 0;
    for w in rows.windows(2) {
        let (dt, dr) = (w[1].0 - w[0].0, w[1].1 - w[0].1);
        if dr == 0.0 {
            assert!((dt - 0.001).abs() < 1e-9, "{w:?}");
        } else {
            assert!(dr == 1.0 && dt > 0.0015, "{w:?}");
            runs += 1;
        }
    }
    assert_eq!(runs, 1);
}

#[test]
fn a_full_disk_is_named_and_the_loop_never_waits_for_a_dead_writer() {
    let sink = GateSink::new(Some(40_000));
    let (mut p, w) = start_log_to(
        sink.clone(),
        "full.mcap",
        1024,
        4096,
        false,
        BTreeMap::new(),
    )
    .unwrap();
    // Waiting for room is asked for, but a failed writer must not block the loop.
    p.wait_when_full = true;
    for k in 0..20_000 {
        p.push(record(k));
    }
    let report = w.finish(None);
    let e = report.error.as_ref().expect("the write failed");
    assert!(matches!(e, LogError::DiskFull { .. }), "{e:?}");
    let msg = report.describe("full.mcap");
    assert!(
        msg.contains("disk is full") && msg.contains("ENOSPC"),
        "{msg}"
    );
    assert!(!report.is_complete());
    assert!(report.lost + report.dropped > 0);
    assert_eq!(report.written + report.lost + report.dropped, 20_000);
    // What reached the "disk" is readable up to its last complete chunk.
    let c = read_log_bytes(&sink.bytes(), "full.mcap").unwrap();
    assert!(!c.complete);
    assert!(!c.ticks.is_empty());
    assert!(c.ticks.windows(2).all(|w| w[1].tick == w[0].tick + 1));
}

#[test]
fn a_full_disk_at_start_is_named() {
    if !std::path::Path::new("/dev/full").exists() {
        eprintln!("skipped: no /dev/full on this system");
        return;
    }
    let out = bin()
        .args([
            "run",
            "--sim",
            "--fast",
            "--duration",
            "1",
            "--overwrite",
            "--log",
            "/dev/full",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("disk is full") && err.contains("ENOSPC"),
        "{err}"
    );
}

#[test]
fn log_times_are_unix_epoch_and_metadata_names_version_config_model_and_start() {
    let dir = scratch();
    let before = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    let log = fast_run(dir.path(), "", "e.mcap");
    let bytes = std::fs::read(&log).unwrap();
    let stream = mcap::MessageStream::new(&bytes).unwrap();
    let mut first = None;
    for m in stream {
        let m = m.unwrap();
        if m.channel.topic == "/leg/tick" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            let t = v["t"].as_f64().unwrap();
            let base = *first.get_or_insert(m.log_time - (t * 1e9).round() as u64);
            // Log time = wall clock at tick 0 + loop time.
            let expect = base + (t * 1e9) as u64;
            assert!(
                m.log_time.abs_diff(expect) <= 1,
                "{} vs {expect}",
                m.log_time
            );
        }
    }
    let base = first.unwrap();
    assert!(
        base >= before && base < before + 120_000_000_000,
        "{base} vs {before}"
    );
    let c = read_log(&log).unwrap();
    assert!(c.is_intact(), "{:?}", c.problems);
    assert_eq!(c.metadata["version"], env!("CARGO_PKG_VERSION"));
    assert!(c.metadata["config"].contains("[motors"), "resolved config");
    let start: u64 = c.metadata["wall_clock_start_unix_ns"].parse().unwrap();
    assert!(start >= before && start <= base);
    assert!(c.metadata["wall_clock_start_utc"].ends_with('Z'));
    assert_eq!(c.metadata["model_sha256"], "", "no model given");
    assert_eq!(c.clock["loop_start_unix_ns"], base.to_string());
    // Export has the references and the measured motor torques.
    let csv = dir.path().join("e.csv");
    let s = export_csv(&log, &csv, false, false, false).unwrap();
    for col in ["q1_d", "q2_d", "tau1_motor", "tau2_motor"] {
        assert!(s.columns.iter().any(|c| c == col), "{col}: {:?}", s.columns);
    }
}

#[test]
fn the_schema_allows_every_null_that_is_written() {
    let schema: serde_json::Value = serde_json::from_str(&tick_schema()).unwrap();
    let props = schema["properties"].as_object().unwrap();
    let rec = TickRecord::default(); // NaN almost everywhere
    let v: serde_json::Value = serde_json::to_value(rec).unwrap();
    for (k, val) in v.as_object().unwrap() {
        let p = props
            .get(k)
            .unwrap_or_else(|| panic!("{k} not in the schema"));
        let allows_null =
            |t: &serde_json::Value| t.as_array().is_some_and(|a| a.iter().any(|x| x == "null"));
        if val.is_null() {
            assert!(allows_null(&p["type"]), "{k}: {p}");
        }
        if let Some(items) = val.as_array()
            && items.iter().any(serde_json::Value::is_null)
        {
            assert!(allows_null(&p["items"]["type"]), "{k}: {p}");
        }
    }
    // And every schema property is written.
    for k in props.keys() {
        assert!(v.get(k).is_some(), "{k} in the schema but not written");
    }
}

#[test]
fn sha256_of_a_model_file_is_the_standard_digest() {
    let dir = scratch();
    let f = dir.path().join("m.bin");
    std::fs::write(&f, b"abc").unwrap();
    assert_eq!(
        leg_driver::app::sha256_file(&f).unwrap(),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
}

#[test]
fn start_log_refuses_an_existing_file() {
    let dir = scratch();
    let p = dir.path().join("exists.mcap");
    std::fs::write(&p, b"keep").unwrap();
    assert!(start_log(&p, 1024, 4096, true, BTreeMap::new(), false).is_err());
    assert_eq!(std::fs::read(&p).unwrap(), b"keep");
}

#[test]
fn a_run_whose_disk_fills_up_ends_safely_and_reports_an_incomplete_log() {
    use leg_driver::app::{Prepared, RunOptions, TrajectoryKind, execute, prepare_sim_with};
    let cfg = leg_driver::config::Config::builtin_sim().unwrap();
    let opts = RunOptions {
        config: None,
        sim: true,
        fast: true,
        trajectory: TrajectoryKind::Sine,
        lifted: false,
        duration: 1.0,
        log: None,
        overwrite: false,
        model: None,
        effects: vec![],
        no_realtime: true,
        observers: vec![],
        stop_socket: None,
    };
    let sink = GateSink::new(Some(60_000));
    let (mut p, w) = start_log_to(
        sink.clone(),
        "full.mcap",
        4096,
        4096,
        false,
        BTreeMap::new(),
    )
    .unwrap();
    p.wait_when_full = true;
    let h0 = cfg.file.trajectory.h0.get();
    let q = leg_model::kinematics::inverse(&cfg.robot, h0).unwrap();
    let plant = leg_driver::sim::FreeJoints::new(q, cfg.period);
    let (driver, sim) = prepare_sim_with(
        cfg,
        &opts,
        Box::new(plant),
        leg_driver::estimators::EstimatorSet::empty(),
        Some(p),
    )
    .unwrap();
    let prepared = Prepared {
        driver,
        log_writer: Some(w),
        log_path: None,
        notes: vec![],
        sim: Some(sim),
        loadcell: None,
        realtime_priority: None,
    };
    let outcome = execute(prepared, &mut |_| {}).expect("the run itself ends normally");
    assert_eq!(outcome.exit, leg_driver::driver::ExitReason::Finished);
    assert_eq!(outcome.stats.final_mode, Some(Mode::Off));
    let log = outcome.log.expect("logged");
    assert!(!log.is_complete());
    assert!(
        matches!(log.error, Some(LogError::DiskFull { .. })),
        "{log:?}"
    );
    assert!(log.describe("full.mcap").contains("disk is full"));
}
