//! Lossless logging: the loop pushes [`TickRecord`]s into a preallocated lock-free SPSC queue
//! (`rtrb`); a writer thread turns them into MCAP messages (JSON with a JSON schema, so Foxglove
//! Studio shows them) in chunks of `chunk_size` bytes, each with its CRC.
//!
//! Topics: `/leg/tick` (every tick), `/leg/faults` (when the fault bits change, with names),
//! `/leg/stats` (once at the end). Metadata `run` holds the software version, the resolved
//! configuration, the model file and its SHA-256 and the wall-clock start (see
//! `app::prepare`); metadata `clock` holds the Unix time of tick 0.
//!
//! Times: a message's MCAP log time is Unix-epoch nanoseconds (the wall clock at tick 0 plus the
//! loop time `t`; `--fast` runs advance `t` on logical time, so their log times run ahead of
//! the wall clock); the loop time since tick 0 is the message's `t` field, s.
//!
//! Missing numbers: JSON has no NaN, so a number with no value (NaN; an infinite load-cell age
//! before any reading) is written as `null`, and the schema says so (`"type": ["number",
//! "null"]`). Readers turn `null` back into NaN.
//!
//! Nothing is lost silently: a record that does not fit into the queue is counted (`dropped`
//! in every later record and in `/leg/stats`); `--fast` runs, which have no deadline, wait for
//! the writer instead. A writer that fails (a full disk is named as such) keeps taking records
//! off the queue, counts them as lost and reports the error at [`LogWriter::finish`].
//!
//! Reading ([`read_log`]) walks the file record by record, checks every chunk's CRC and parses
//! every message; damage (a bad chunk, a damaged stretch, an unparseable message) and gaps in
//! the tick numbers are listed as [`LogProblem`]s with where they are, and every intact chunk is
//! kept, also those after a damaged one. A file that ends abruptly (`kill -9`) is read up to
//! its last complete chunk and marked not complete.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use thiserror::Error;

use crate::record::{TickRecord, fault};

/// Tick records per forced chunk flush (250 ms at 1 kHz).
pub const FLUSH_EVERY: u64 = 250;

/// Topic of the per-tick records.
pub const TICK_TOPIC: &str = "/leg/tick";
/// Topic of fault changes.
pub const FAULT_TOPIC: &str = "/leg/faults";
/// Topic of the exit statistics.
pub const STATS_TOPIC: &str = "/leg/stats";

/// Logging errors.
#[derive(Debug, Error)]
pub enum LogError {
    /// File I/O failed.
    #[error("log {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The disk (or the user's quota) is full: `ENOSPC` / `EDQUOT`.
    #[error(
        "log {path}: the disk is full (ENOSPC: no space left on device); free space or log elsewhere"
    )]
    DiskFull {
        /// The file.
        path: String,
    },
    /// The MCAP library reported an error.
    #[error("log {path}: MCAP: {message}")]
    Mcap {
        /// The file.
        path: String,
        /// The message.
        message: String,
    },
    /// The file holds no tick records.
    #[error("log {path}: no {TICK_TOPIC} messages")]
    Empty {
        /// The file.
        path: String,
    },
    /// The file is not an MCAP file at all.
    #[error("log {path}: not an MCAP file (no MCAP magic at its start)")]
    NotMcap {
        /// The file.
        path: String,
    },
    /// The writer thread could not be started or died.
    #[error("log writer thread: {0}")]
    Thread(String),
}

fn is_disk_full(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::StorageFull
        || e.kind() == std::io::ErrorKind::QuotaExceeded
        || matches!(e.raw_os_error(), Some(libc::ENOSPC | libc::EDQUOT))
}

/// A file I/O error, named a full disk when it is one.
fn io_error(path: &str, source: std::io::Error) -> LogError {
    if is_disk_full(&source) {
        LogError::DiskFull { path: path.into() }
    } else {
        LogError::Io {
            path: path.into(),
            source,
        }
    }
}

/// An MCAP library error, named a full disk when its I/O error is one.
fn mcap_error(path: &str, e: mcap::McapError) -> LogError {
    match e {
        mcap::McapError::Io(io) => io_error(path, io),
        e => LogError::Mcap {
            path: path.into(),
            message: e.to_string(),
        },
    }
}

/// Wall-clock time, Unix-epoch nanoseconds (0 if the clock is before 1970).
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Unix-epoch nanoseconds as an ISO 8601 UTC time with milliseconds,
/// `2026-12-18T12:00:00.000Z`.
pub fn iso_utc(unix_ns: u64) -> String {
    let secs = unix_ns / 1_000_000_000;
    let ms = (unix_ns / 1_000_000) % 1000;
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{ms:03}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

/// State the loop's side and the writer thread share.
#[derive(Debug, Default)]
struct Shared {
    /// Records the loop could not queue.
    dropped: AtomicU64,
    /// Unix time of loop time 0, ns (0 until the first record is pushed).
    epoch_ns: AtomicU64,
    /// False once the writer has failed or ended: the loop then never waits for it.
    writer_alive: AtomicBool,
}

/// The loop's side of the log.
pub struct LogProducer {
    queue: rtrb::Producer<TickRecord>,
    shared: Arc<Shared>,
    /// Wait for room instead of dropping when the queue is full (runs without a deadline,
    /// `--fast`); never waits for a writer that has failed.
    pub wait_when_full: bool,
    /// Records that did not fit into the queue.
    pub dropped: u64,
}

impl LogProducer {
    /// An in-memory producer/consumer pair (tests, tools); the consumer gets every record.
    pub fn channel(capacity: usize) -> (Self, rtrb::Consumer<TickRecord>) {
        let (queue, consumer) = rtrb::RingBuffer::new(capacity);
        (Self::new(queue, Arc::default()), consumer)
    }

    fn new(queue: rtrb::Producer<TickRecord>, shared: Arc<Shared>) -> Self {
        Self {
            queue,
            shared,
            wait_when_full: false,
            dropped: 0,
        }
    }

    /// Push a record; a full queue counts it as dropped (or, with
    /// [`LogProducer::wait_when_full`], waits for the writer). Never allocates; blocks only
    /// when asked to wait. The first record fixes the log's Unix time of loop time 0.
    pub fn push(&mut self, mut rec: TickRecord) {
        if self.shared.epoch_ns.load(Ordering::Relaxed) == 0 {
            let offset = if rec.t.is_finite() && rec.t > 0.0 {
                (rec.t * 1e9) as u64
            } else {
                0
            };
            let epoch = unix_now_ns().saturating_sub(offset).max(1);
            self.shared.epoch_ns.store(epoch, Ordering::Release);
        }
        rec.dropped = self.dropped;
        loop {
            match self.queue.push(rec) {
                Ok(()) => return,
                Err(rtrb::PushError::Full(back)) => {
                    if self.wait_when_full && self.shared.writer_alive.load(Ordering::Acquire) {
                        rec = back;
                        std::thread::sleep(Duration::from_micros(100));
                        continue;
                    }
                    self.dropped += 1;
                    self.shared.dropped.store(self.dropped, Ordering::Relaxed);
                    return;
                }
            }
        }
    }
}

/// What the writer reports when it has finished.
#[derive(Debug)]
pub struct LogReport {
    /// Tick records written.
    pub written: u64,
    /// Records the loop dropped because the queue was full.
    pub dropped: u64,
    /// Records taken off the queue after the writer failed, never written.
    pub lost: u64,
    /// Why the writer failed, if it did (the file then ends at its last complete chunk).
    pub error: Option<LogError>,
}

impl LogReport {
    /// True when every record reached the file and the file was finished.
    pub fn is_complete(&self) -> bool {
        self.dropped == 0 && self.lost == 0 && self.error.is_none()
    }

    /// One line for the run's summary.
    pub fn describe(&self, path: &str) -> String {
        let mut s = format!("log: {} tick records written to {path}", self.written);
        if self.dropped > 0 {
            s.push_str(&format!(
                "; {} records DROPPED (the log queue was full: raise log.queue or log to a faster disk)",
                self.dropped
            ));
        }
        if let Some(e) = &self.error {
            s.push_str(&format!("; the log could not be written: {e}"));
            if self.lost > 0 {
                s.push_str(&format!("; {} records lost after it", self.lost));
            }
        }
        s
    }
}

/// The writer thread and what it reports at the end.
pub struct LogWriter {
    done: Arc<AtomicBool>,
    written: Arc<AtomicU64>,
    shared: Arc<Shared>,
    stats_json: Arc<std::sync::Mutex<Option<String>>>,
    thread: Option<JoinHandle<(u64, u64, Option<LogError>)>>,
    /// The file being written.
    pub path: PathBuf,
}

/// Open `path` (refusing to overwrite unless `overwrite`), write the header, schema, channels and
/// metadata, and start the writer thread.
pub fn start_log(
    path: &Path,
    capacity: usize,
    chunk_size: u64,
    compress: bool,
    metadata: BTreeMap<String, String>,
    overwrite: bool,
) -> Result<(LogProducer, LogWriter), LogError> {
    let pstr = path.display().to_string();
    if path.exists() && !overwrite {
        return Err(LogError::Io {
            path: pstr,
            source: std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                "file exists (pass --overwrite to replace it)",
            ),
        });
    }
    let file = File::create(path).map_err(|e| io_error(&pstr, e))?;
    let sink = FileSink(BufWriter::with_capacity(1 << 16, file));
    let (p, mut w) = start_log_to(sink, &pstr, capacity, chunk_size, compress, metadata)?;
    w.path = path.to_path_buf();
    Ok((p, w))
}

/// Where the writer puts the bytes: a file (synced at the end) or any other seekable sink.
pub trait LogSink: Write + Seek + Send + 'static {
    /// Make the written bytes durable (fsync for files).
    fn sync(&mut self) -> std::io::Result<()> {
        self.flush()
    }
}

struct FileSink(BufWriter<File>);

impl Write for FileSink {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.write(b)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.flush()
    }
}

impl Seek for FileSink {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        self.0.seek(pos)
    }
}

impl LogSink for FileSink {
    fn sync(&mut self) -> std::io::Result<()> {
        self.0.flush()?;
        self.0.get_ref().sync_all()
    }
}

impl LogSink for std::io::Cursor<Vec<u8>> {}

/// As [`start_log`] on any sink (`label` names it in errors); tests use it to make the disk
/// fill up mid-run.
pub fn start_log_to<W: LogSink>(
    sink: W,
    label: &str,
    capacity: usize,
    chunk_size: u64,
    compress: bool,
    metadata: BTreeMap<String, String>,
) -> Result<(LogProducer, LogWriter), LogError> {
    let pstr = label.to_string();
    let mcap_err = |e: mcap::McapError| mcap_error(&pstr, e);
    let compression = if compress {
        Some(mcap::Compression::Zstd)
    } else {
        None
    };
    let mut w = mcap::WriteOptions::new()
        .compression(compression)
        .chunk_size(Some(chunk_size))
        .profile("")
        .library(concat!("leg-driver ", env!("CARGO_PKG_VERSION")))
        .create(sink)
        .map_err(mcap_err)?;
    let tick_schema = w
        .add_schema("leg.Tick", "jsonschema", tick_schema().as_bytes())
        .map_err(mcap_err)?;
    let fault_schema = w
        .add_schema(
            "leg.Faults",
            "jsonschema",
            br#"{"type":"object","properties":{"t":{"type":"number"},"tick":{"type":"integer"},"bits":{"type":"integer"},"names":{"type":"string"}}}"#,
        )
        .map_err(mcap_err)?;
    let stats_schema = w
        .add_schema("leg.Stats", "jsonschema", br#"{"type":"object"}"#)
        .map_err(mcap_err)?;
    let none = BTreeMap::new();
    let tick_ch = w
        .add_channel(tick_schema, TICK_TOPIC, "json", &none)
        .map_err(mcap_err)?;
    let fault_ch = w
        .add_channel(fault_schema, FAULT_TOPIC, "json", &none)
        .map_err(mcap_err)?;
    let stats_ch = w
        .add_channel(stats_schema, STATS_TOPIC, "json", &none)
        .map_err(mcap_err)?;
    w.write_metadata(&mcap::records::Metadata {
        name: "run".into(),
        metadata,
    })
    .map_err(mcap_err)?;
    // Header, schemas and channels reach the disk now, so a killed run still has them.
    w.flush().map_err(mcap_err)?;

    let (producer, mut consumer) = rtrb::RingBuffer::<TickRecord>::new(capacity);
    let done = Arc::new(AtomicBool::new(false));
    let written = Arc::new(AtomicU64::new(0));
    let shared = Arc::new(Shared {
        writer_alive: AtomicBool::new(true),
        ..Default::default()
    });
    let stats_json: Arc<std::sync::Mutex<Option<String>>> = Arc::default();
    let ids = Channels {
        tick: tick_ch,
        fault: fault_ch,
        stats: stats_ch,
    };
    let thread = {
        let (done, written, shared, stats_json) = (
            done.clone(),
            written.clone(),
            shared.clone(),
            stats_json.clone(),
        );
        std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || {
                let mut st = WriterState {
                    w: Some(w),
                    label: pstr,
                    ids,
                    buf: Vec::with_capacity(2048),
                    seq: 0,
                    last_faults: 0,
                    last_log_time: 0,
                    n: 0,
                    epoch_written: false,
                };
                let mut lost = 0u64;
                let mut error: Option<LogError> = None;
                loop {
                    let finished = done.load(Ordering::Acquire);
                    let mut any = false;
                    while let Ok(rec) = consumer.pop() {
                        any = true;
                        if error.is_some() {
                            lost += 1;
                            continue;
                        }
                        if let Err(e) = st.write_tick(&rec, &shared) {
                            error = Some(e);
                            lost += 1;
                            // The loop must not wait for a writer that cannot write.
                            shared.writer_alive.store(false, Ordering::Release);
                            continue;
                        }
                        written.store(st.n, Ordering::Relaxed);
                    }
                    if finished && !any {
                        break;
                    }
                    if !any {
                        std::thread::sleep(Duration::from_millis(2));
                    }
                }
                shared.writer_alive.store(false, Ordering::Release);
                if error.is_none() {
                    let stats = stats_json.lock().ok().and_then(|mut g| g.take());
                    if let Err(e) = st.finish(stats.as_deref()) {
                        error = Some(e);
                    }
                }
                (st.n, lost, error)
            })
            .map_err(|e| LogError::Thread(e.to_string()))?
    };
    Ok((
        LogProducer::new(producer, shared.clone()),
        LogWriter {
            done,
            written,
            shared,
            stats_json,
            thread: Some(thread),
            path: PathBuf::from(label),
        },
    ))
}

struct Channels {
    tick: u16,
    fault: u16,
    stats: u16,
}

/// The writer thread's side.
struct WriterState<W: LogSink> {
    w: Option<mcap::Writer<W>>,
    label: String,
    ids: Channels,
    buf: Vec<u8>,
    seq: u32,
    last_faults: u32,
    last_log_time: u64,
    n: u64,
    epoch_written: bool,
}

impl<W: LogSink> WriterState<W> {
    fn mcap_err(&self, e: mcap::McapError) -> LogError {
        mcap_error(&self.label, e)
    }

    fn json_err(&self, e: serde_json::Error) -> LogError {
        LogError::Mcap {
            path: self.label.clone(),
            message: e.to_string(),
        }
    }

    fn write_tick(&mut self, rec: &TickRecord, shared: &Shared) -> Result<(), LogError> {
        let epoch = shared.epoch_ns.load(Ordering::Acquire);
        let Some(w) = self.w.as_mut() else {
            return Ok(());
        };
        if !self.epoch_written {
            self.epoch_written = true;
            let mut m = BTreeMap::new();
            m.insert("loop_start_unix_ns".to_string(), epoch.to_string());
            m.insert("loop_start_utc".to_string(), iso_utc(epoch));
            w.write_metadata(&mcap::records::Metadata {
                name: "clock".into(),
                metadata: m,
            })
            .map_err(|e| mcap_error(&self.label, e))?;
        }
        let t_ns = if rec.t.is_finite() {
            (rec.t * 1e9).max(0.0) as u64
        } else {
            0
        };
        let log_time = epoch.saturating_add(t_ns);
        self.last_log_time = log_time;
        self.buf.clear();
        if let Err(e) = serde_json::to_writer(&mut self.buf, rec) {
            return Err(self.json_err(e));
        }
        self.seq = self.seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: self.ids.tick,
            sequence: self.seq,
            log_time,
            publish_time: log_time,
        };
        let Some(w) = self.w.as_mut() else {
            return Ok(());
        };
        if let Err(e) = w.write_to_known_channel(&header, &self.buf) {
            return Err(self.mcap_err(e));
        }
        let steady = rec.faults & !fault::DEADLINE_MISS;
        if steady != self.last_faults {
            self.last_faults = steady;
            let msg = serde_json::json!({
                "t": rec.t, "tick": rec.tick, "bits": rec.faults,
                "names": fault::describe(rec.faults),
            });
            self.buf.clear();
            if let Err(e) = serde_json::to_writer(&mut self.buf, &msg) {
                return Err(self.json_err(e));
            }
            let header = mcap::records::MessageHeader {
                channel_id: self.ids.fault,
                ..header
            };
            if let Some(w) = self.w.as_mut()
                && let Err(e) = w.write_to_known_channel(&header, &self.buf)
            {
                return Err(self.mcap_err(e));
            }
        }
        self.n += 1;
        // Close the chunk and push it to the disk every FLUSH_EVERY records: at most that much
        // is lost to a kill -9.
        if self.n.is_multiple_of(FLUSH_EVERY)
            && let Some(w) = self.w.as_mut()
            && let Err(e) = w.flush()
        {
            return Err(self.mcap_err(e));
        }
        Ok(())
    }

    fn finish(&mut self, stats: Option<&str>) -> Result<(), LogError> {
        let Some(mut w) = self.w.take() else {
            return Ok(());
        };
        let label = self.label.clone();
        if let Some(s) = stats {
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: self.ids.stats,
                    sequence: self.seq.wrapping_add(1),
                    log_time: self.last_log_time,
                    publish_time: self.last_log_time,
                },
                s.as_bytes(),
            )
            .map_err(|e| mcap_error(&label, e))?;
        }
        w.finish().map_err(|e| mcap_error(&label, e))?;
        let mut inner = w.into_inner();
        inner.sync().map_err(|e| io_error(&label, e))?;
        Ok(())
    }
}

impl LogWriter {
    /// Records written so far.
    pub fn written(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    /// Tell the writer no more records come, add the stats message, wait for the file to be
    /// finished. The report says how many tick records were written, dropped and lost, and
    /// why the writer failed if it did.
    pub fn finish(mut self, stats_json: Option<String>) -> LogReport {
        if let Ok(mut g) = self.stats_json.lock() {
            *g = stats_json;
        }
        self.done.store(true, Ordering::Release);
        let (written, lost, error) = match self.thread.take() {
            Some(t) => t.join().unwrap_or_else(|_| {
                (
                    self.written(),
                    0,
                    Some(LogError::Thread("writer thread panicked".into())),
                )
            }),
            None => (0, 0, None),
        };
        LogReport {
            written,
            dropped: self.shared.dropped.load(Ordering::Relaxed),
            lost,
            error,
        }
    }
}

impl Drop for LogWriter {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// JSON schema of `/leg/tick` (for Foxglove). Numbers that can be missing are
/// `["number", "null"]`: `null` is "no value" (NaN).
pub fn tick_schema() -> String {
    let num =
        |d: &str| format!(r#"{{"type":["number","null"],"description":"{d} (null: no value)"}}"#);
    let arr = |d: &str| {
        format!(
            r#"{{"type":"array","items":{{"type":["number","null"]}},"description":"{d} (null: no value)"}}"#
        )
    };
    let fields = [
        ("tick", r#"{"type":"integer","description":"tick number since the loop started"}"#.to_string()),
        (
            "t",
            r#"{"type":"number","description":"loop time since tick 0, s (the message's log time is Unix-epoch ns)"}"#
                .to_string(),
        ),
        ("t_traj", num("time on the trajectory, s")),
        (
            "mode",
            r#"{"type":"string","enum":["Homing","Running","Damping","Off"]}"#.to_string(),
        ),
        (
            "faults",
            r#"{"type":"integer","description":"fault bits"}"#.to_string(),
        ),
        ("q", arr("joint angles, rad")),
        ("dq", arr("joint velocities, rad/s")),
        ("tau", arr("commanded joint torques, N m")),
        ("q_d", arr("joint angle references, rad")),
        ("dq_d", arr("joint velocity references, rad/s")),
        ("h_d", num("desired hip height, m")),
        ("motor_torque", arr("motor-reported torques, motor side, N m")),
        ("stage1", num("learned stage-1 GRF estimate, N")),
        ("bridged", num("learned bridged GRF estimate, N")),
        ("est_valid", r#"{"type":"boolean"}"#.to_string()),
        ("observers", arr("observer GRF estimates, N")),
        ("grf", num("load-cell GRF, N")),
        ("loadcell_age", num("age of the load-cell value, s")),
        ("sim_grf", num("simulator: true vertical GRF, N")),
        ("sim_grf_x", num("simulator: horizontal GRF, N")),
        ("sim_z", num("simulator: base height, m")),
        ("sim_contact", num("simulator: contact 1/0")),
        ("period_error_ns", r#"{"type":"integer"}"#.to_string()),
        ("compute_ns", r#"{"type":"integer"}"#.to_string()),
        (
            "replies",
            r#"{"type":"array","items":{"type":"integer"}}"#.to_string(),
        ),
        (
            "dropped",
            r#"{"type":"integer","description":"log records dropped before this one"}"#
                .to_string(),
        ),
    ];
    let props: Vec<String> = fields
        .iter()
        .map(|(k, v)| format!(r#""{k}":{v}"#))
        .collect();
    format!(
        r#"{{"type":"object","title":"leg.Tick","properties":{{{}}}}}"#,
        props.join(",")
    )
}

/// What is wrong with a stretch of a log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProblemKind {
    /// A chunk whose CRC does not match or that cannot be decompressed or parsed.
    BadChunk,
    /// Bytes that are not a valid record (damaged framing); reading resumed at the next intact
    /// chunk.
    Damaged,
    /// A message that is not a valid record of its topic.
    BadMessage,
    /// The data-section CRC does not match although every chunk does (damage outside the
    /// chunks: metadata, schemas).
    DataCrc,
    /// Tick records the loop dropped (its log queue was full).
    Dropped,
    /// Tick records missing with no cause found in the file.
    Missing,
}

/// One damaged or missing stretch of a log, with where it is.
#[derive(Debug, Clone, PartialEq)]
pub struct LogProblem {
    /// What is wrong.
    pub kind: ProblemKind,
    /// Byte offset in the file where it is, when it is a place in the file.
    pub offset: Option<u64>,
    /// The tick numbers missing because of it, first..=last, when known.
    pub ticks: Option<(u64, u64)>,
    /// What was found.
    pub detail: String,
}

impl std::fmt::Display for LogProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(o) = self.offset {
            write!(f, "byte {o}: ")?;
        }
        f.write_str(&self.detail)?;
        if let Some((a, b)) = self.ticks {
            if a == b {
                write!(f, " (tick {a} missing)")?;
            } else {
                write!(f, " (ticks {a}..={b} missing, {} records)", b - a + 1)?;
            }
        }
        Ok(())
    }
}

/// What [`read_log`] found.
#[derive(Debug, Clone)]
pub struct LogContents {
    /// Tick records of the intact chunks, in file order.
    pub ticks: Vec<TickRecord>,
    /// The exit statistics message, if the run finished.
    pub stats: Option<serde_json::Value>,
    /// False when the file ended before its summary (killed run); the records are those of the
    /// complete chunks.
    pub complete: bool,
    /// Messages that could not be parsed (each also listed in `problems`).
    pub bad_messages: u64,
    /// The run's metadata record (`config`, `mode`, `model`, `observers`, ...); empty if absent.
    pub metadata: BTreeMap<String, String>,
    /// The `clock` metadata (`loop_start_unix_ns`, `loop_start_utc`); empty if absent.
    pub clock: BTreeMap<String, String>,
    /// Damage and gaps, in file order; empty for an intact log.
    pub problems: Vec<LogProblem>,
    /// Stretches of tick numbers the loop itself skipped (a real-time loop that fell behind
    /// skips the ticks it missed, counted as deadline misses): `(last tick before, first tick
    /// after)`. Not damage: nothing was lost from the log.
    pub skipped: Vec<(u64, u64)>,
    /// Where the file ends abruptly (byte offset of the incomplete record), if it does.
    pub cut_at: Option<u64>,
}

impl LogContents {
    /// Observer names in the order of [`TickRecord::observers`] (from the `observers` metadata).
    pub fn observer_names(&self) -> Vec<String> {
        self.metadata
            .get("observers")
            .map(|s| {
                s.split(',')
                    .filter(|n| !n.is_empty())
                    .map(str::to_string)
                    .collect()
            })
            .unwrap_or_default()
    }

    /// True when nothing is damaged or missing (a cut-short end is not counted: see
    /// [`LogContents::complete`]).
    pub fn is_intact(&self) -> bool {
        self.problems.is_empty()
    }
}

/// A thing found while walking the file, in file order.
enum Event {
    Tick(TickRecord),
    Problem(LogProblem),
}

const OP_HEADER: u8 = 0x01;
const OP_FOOTER: u8 = 0x02;
const OP_CHUNK: u8 = 0x06;
const OP_DATA_END: u8 = 0x0F;
/// Largest opcode the MCAP specification defines; bigger ones below 0x80 are not records.
const OP_LAST: u8 = 0x0F;

/// The top-level record at `pos`: `(opcode, body range)`, or `None` when it does not fit.
fn frame_at(bytes: &[u8], pos: usize) -> Option<(u8, usize, usize)> {
    let head = bytes.get(pos..pos.checked_add(9)?)?;
    let op = head[0];
    let len = u64::from_le_bytes(head[1..9].try_into().ok()?);
    let start = pos + 9;
    let end = start.checked_add(usize::try_from(len).ok()?)?;
    (end <= bytes.len()).then_some((op, start, end))
}

/// Decode one chunk fully (CRC checked); `Err` says why it is bad.
fn read_chunk(body: &[u8]) -> Result<Vec<mcap::records::Record<'static>>, String> {
    let rec = mcap::parse_record(OP_CHUNK, body).map_err(|e| e.to_string())?;
    let mcap::records::Record::Chunk { header, data } = rec else {
        return Err("not a chunk".into());
    };
    let reader = mcap::read::ChunkReader::new(header, &data).map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    for r in reader {
        out.push(r.map_err(|e| e.to_string())?.into_owned());
    }
    Ok(out)
}

/// The next offset after `from` where an intact chunk starts, if any (resynchronising after
/// damaged framing).
fn next_intact_chunk(bytes: &[u8], from: usize) -> Option<usize> {
    (from..bytes.len().saturating_sub(9)).find(|&p| {
        bytes[p] == OP_CHUNK
            && frame_at(bytes, p).is_some_and(|(_, s, e)| read_chunk(&bytes[s..e]).is_ok())
    })
}

/// Read a driver log: check every chunk's CRC and every message, keep every intact chunk, and
/// list what is damaged or missing ([`LogContents::problems`]). A truncated end is tolerated
/// ([`LogContents::complete`] false). Errors only when the file cannot be read or is not
/// MCAP.
pub fn read_log(path: &Path) -> Result<LogContents, LogError> {
    let pstr = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| LogError::Io {
        path: pstr.clone(),
        source,
    })?;
    read_log_bytes(&bytes, &pstr)
}

/// As [`read_log`] on the file's bytes (`label` names it in errors).
pub fn read_log_bytes(bytes: &[u8], label: &str) -> Result<LogContents, LogError> {
    if bytes.len() < 8 || bytes[..8] != *mcap::MAGIC {
        return Err(LogError::NotMcap { path: label.into() });
    }
    let mut channels: BTreeMap<u16, String> = BTreeMap::new();
    let mut events: Vec<Event> = Vec::new();
    let mut metadata = BTreeMap::new();
    let mut clock = BTreeMap::new();
    let mut stats = None;
    let mut bad_messages = 0u64;
    let mut complete = false;
    let mut cut_at = None;
    let mut chunk_problems = 0usize;
    let mut pos = 8usize;
    let mut chunk_no = 0usize;
    while pos < bytes.len() {
        if bytes.len() - pos == 8 && bytes[pos..] == *mcap::MAGIC {
            complete = true;
            break;
        }
        let frame = frame_at(bytes, pos)
            .filter(|(op, _, _)| (OP_HEADER..=OP_LAST).contains(op) || *op >= 0x80);
        let Some((op, s, e)) = frame else {
            // Damaged framing or a cut-short end: resume at the next intact chunk, if any.
            match next_intact_chunk(bytes, pos + 1) {
                Some(next) => {
                    events.push(Event::Problem(LogProblem {
                        kind: ProblemKind::Damaged,
                        offset: Some(pos as u64),
                        ticks: None,
                        detail: format!(
                            "{} damaged bytes (not a valid MCAP record); reading resumed at the next intact chunk",
                            next - pos
                        ),
                    }));
                    pos = next;
                    continue;
                }
                None => {
                    cut_at = Some(pos as u64);
                    break;
                }
            }
        };
        let body = &bytes[s..e];
        match op {
            OP_CHUNK => {
                chunk_no += 1;
                match read_chunk(body) {
                    Ok(recs) => {
                        for r in recs {
                            take_record(
                                r,
                                pos,
                                chunk_no,
                                &mut channels,
                                &mut events,
                                &mut stats,
                                &mut bad_messages,
                            );
                        }
                    }
                    Err(why) => {
                        chunk_problems += 1;
                        events.push(Event::Problem(LogProblem {
                            kind: ProblemKind::BadChunk,
                            offset: Some(pos as u64),
                            ticks: None,
                            detail: format!("chunk {chunk_no}: {why}"),
                        }));
                    }
                }
            }
            OP_DATA_END => {
                // The data-section CRC covers everything before this record (chunks and the
                // records between them): checked when every chunk was intact, to find damage
                // outside them.
                if let Ok(mcap::records::Record::DataEnd(d)) = mcap::parse_record(op, body)
                    && d.data_section_crc != 0
                    && chunk_problems == 0
                    && !events.iter().any(|e| matches!(e, Event::Problem(_)))
                {
                    let calc = crc32fast::hash(&bytes[..pos]);
                    if calc != d.data_section_crc {
                        events.push(Event::Problem(LogProblem {
                            kind: ProblemKind::DataCrc,
                            offset: Some(pos as u64),
                            ticks: None,
                            detail: format!(
                                "data-section CRC mismatch (saved {:08X}, computed {calc:08X}): damage outside the chunks (metadata or schemas)",
                                d.data_section_crc
                            ),
                        }));
                    }
                }
            }
            OP_FOOTER => {}
            _ => match mcap::parse_record(op, body) {
                Ok(mcap::records::Record::Metadata(m)) if m.name == "run" => metadata = m.metadata,
                Ok(mcap::records::Record::Metadata(m)) if m.name == "clock" => clock = m.metadata,
                Ok(r) => take_record(
                    r.into_owned(),
                    pos,
                    chunk_no,
                    &mut channels,
                    &mut events,
                    &mut stats,
                    &mut bad_messages,
                ),
                Err(e) => events.push(Event::Problem(LogProblem {
                    kind: ProblemKind::Damaged,
                    offset: Some(pos as u64),
                    ticks: None,
                    detail: format!("record {op:#04x} cannot be parsed: {e}"),
                })),
            },
        }
        pos = e;
    }
    Ok(assemble(
        events,
        stats,
        complete,
        bad_messages,
        metadata,
        clock,
        cut_at,
    ))
}

/// File one record of the data section (from a chunk or top level) into the events.
fn take_record(
    r: mcap::records::Record<'static>,
    chunk_pos: usize,
    chunk_no: usize,
    channels: &mut BTreeMap<u16, String>,
    events: &mut Vec<Event>,
    stats: &mut Option<serde_json::Value>,
    bad_messages: &mut u64,
) {
    use mcap::records::Record;
    match r {
        Record::Channel(c) => {
            channels.insert(c.id, c.topic);
        }
        Record::Message { header, data } => {
            let topic = channels.get(&header.channel_id).map(String::as_str);
            let problem = |what: String| {
                Event::Problem(LogProblem {
                    kind: ProblemKind::BadMessage,
                    offset: Some(chunk_pos as u64),
                    ticks: None,
                    detail: format!(
                        "chunk {chunk_no}, message {} (log time {} ns): {what}",
                        header.sequence, header.log_time
                    ),
                })
            };
            match topic {
                Some(TICK_TOPIC) => match serde_json::from_slice::<TickRecord>(&data) {
                    Ok(rec) => events.push(Event::Tick(rec)),
                    Err(e) => {
                        *bad_messages += 1;
                        events.push(problem(format!(
                            "{TICK_TOPIC} record cannot be parsed: {e}"
                        )));
                    }
                },
                Some(STATS_TOPIC) => match serde_json::from_slice(&data) {
                    Ok(v) => *stats = Some(v),
                    Err(e) => {
                        *bad_messages += 1;
                        events.push(problem(format!("{STATS_TOPIC} cannot be parsed: {e}")));
                    }
                },
                Some(_) => {}
                None => {
                    *bad_messages += 1;
                    events.push(problem(format!(
                        "message on unknown channel {}",
                        header.channel_id
                    )));
                }
            }
        }
        _ => {}
    }
}

/// Move `pending` problems into `problems`; the whole `gap` (missing ticks) goes to the first
/// one that can hold ticks (a bad chunk or damaged bytes lose whole runs of ticks, a bad message
/// one). Returns the gap when no problem took it.
fn flush_pending(
    pending: &mut Vec<LogProblem>,
    problems: &mut Vec<LogProblem>,
    mut gap: Option<(u64, u64)>,
) -> Option<(u64, u64)> {
    for mut p in pending.drain(..) {
        if matches!(
            p.kind,
            ProblemKind::BadChunk | ProblemKind::Damaged | ProblemKind::BadMessage
        ) && p.ticks.is_none()
        {
            p.ticks = gap.take();
        }
        problems.push(p);
    }
    gap
}

/// Turn the walk's events into the contents: ticks, and each problem with the ticks it cost;
/// gaps in the tick numbers with no damage next to them are queue drops (the records after
/// them count them) or, when nothing was dropped, ticks the loop skipped.
fn assemble(
    events: Vec<Event>,
    stats: Option<serde_json::Value>,
    complete: bool,
    bad_messages: u64,
    metadata: BTreeMap<String, String>,
    clock: BTreeMap<String, String>,
    cut_at: Option<u64>,
) -> LogContents {
    let mut ticks = Vec::new();
    let mut problems: Vec<LogProblem> = Vec::new();
    let mut skipped = Vec::new();
    let mut prev: Option<TickRecord> = None;
    // Problems seen since the last tick record (their missing ticks are known at the next).
    let mut pending: Vec<LogProblem> = Vec::new();
    for ev in events {
        match ev {
            Event::Problem(p) => pending.push(p),
            Event::Tick(rec) => {
                let expected = prev.map_or(0, |p| p.tick + 1);
                let gap = (rec.tick > expected).then(|| (expected, rec.tick - 1));
                let had_damage = !pending.is_empty();
                let rest = flush_pending(&mut pending, &mut problems, gap);
                if let Some((a, b)) = rest {
                    let dropped_here = rec.dropped.saturating_sub(prev.map_or(0, |p| p.dropped));
                    if dropped_here > 0 {
                        problems.push(LogProblem {
                            kind: ProblemKind::Dropped,
                            offset: None,
                            ticks: Some((a, b)),
                            detail: format!(
                                "{dropped_here} tick records dropped by the loop (log queue full)"
                            ),
                        });
                    } else if had_damage || prev.is_none() {
                        problems.push(LogProblem {
                            kind: ProblemKind::Missing,
                            offset: None,
                            ticks: Some((a, b)),
                            detail: "tick records missing".into(),
                        });
                    } else if let Some(p) = prev {
                        skipped.push((p.tick, rec.tick));
                    }
                }
                if rec.tick < expected {
                    problems.push(LogProblem {
                        kind: ProblemKind::Missing,
                        offset: None,
                        ticks: None,
                        detail: format!(
                            "tick {} follows tick {}: records out of order",
                            rec.tick,
                            expected.saturating_sub(1)
                        ),
                    });
                }
                prev = Some(rec);
                ticks.push(rec);
            }
        }
    }
    // Damage after the last intact tick record: the ticks it held are not known (the run's
    // statistics give the total when they survived).
    let last_tick = prev.map(|p| p.tick);
    let total = stats
        .as_ref()
        .and_then(|s| s.get("ticks"))
        .and_then(serde_json::Value::as_u64);
    let tail_gap = match (last_tick, total) {
        (Some(l), Some(n)) if n > l + 1 => Some((l + 1, n - 1)),
        (None, Some(n)) if n > 0 => Some((0, n - 1)),
        _ => None,
    };
    let had_tail_damage = !pending.is_empty();
    let rest = flush_pending(&mut pending, &mut problems, tail_gap);
    let total_dropped = stats
        .as_ref()
        .and_then(|s| s.get("dropped"))
        .and_then(serde_json::Value::as_u64)
        .unwrap_or(0);
    let late_drops = total_dropped.saturating_sub(prev.map_or(0, |p| p.dropped));
    if rest.is_some() || late_drops > 0 {
        let dropped = late_drops > 0 && !had_tail_damage;
        problems.push(LogProblem {
            kind: if dropped {
                ProblemKind::Dropped
            } else {
                ProblemKind::Missing
            },
            offset: None,
            ticks: rest,
            detail: if dropped {
                format!("{late_drops} tick records dropped by the loop at the end (log queue full)")
            } else {
                "tick records missing at the end".to_string()
            },
        });
    }
    LogContents {
        ticks,
        stats,
        complete,
        bad_messages,
        metadata,
        clock,
        problems,
        skipped,
        cut_at,
    }
}
