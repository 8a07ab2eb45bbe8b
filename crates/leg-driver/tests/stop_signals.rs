//! Every stop is a safe stop: SIGINT, SIGHUP and SIGQUIT sent to `leg-driver run --sim` (as
//! SIGTERM in `cli.rs`), or a write to its `--stop-socket`, damp, then switch the motors off,
//! finish the log, and the output ends with `final mode: off`. The signal is sent once the driver says it is running (a handshake
//! on its stderr), and every wait has a deadline.

mod common;

use std::io::Read;
use std::process::Stdio;
use std::time::Duration;

use common::child::{bin, spawn_running, wait_within};

/// The tests here run real-time drivers, whose watchdogs (a few ms) would trip if several ran
/// at once on a small machine: each holds this lock for its whole run.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

use leg_driver::mcaplog::read_log;
use leg_driver::record::Mode;

/// How a test stops the run.
enum Stop {
    Signal(libc::c_int),
    Socket,
}

/// Start a real-time simulated run, wait until it reports running, stop it, and check the
/// safe stop: exit 0, output ending with `final mode: off`, a finished log ending off.
fn stop_with(how: Stop, name: &str) {
    let _serial = one_at_a_time();
    let dir = tempfile::Builder::new()
        .prefix("leg-driver-signal-")
        .tempdir()
        .expect("temporary directory");
    let log = dir.path().join("run.mcap");
    let sock = dir.path().join("estop.sock");
    let running = spawn_running(
        bin()
            .args(["run", "--sim", "--duration", "20", "--no-realtime", "--log"])
            .arg(&log)
            .arg("--stop-socket")
            .arg(&sock)
            .stdin(Stdio::null()),
        name,
    );
    match how {
        Stop::Signal(sig) => running.signal(sig),
        Stop::Socket => {
            use std::io::Write;
            let mut c = std::os::unix::net::UnixStream::connect(&sock).expect("connect");
            c.write_all(b"stop\n").expect("write to the stop socket");
        }
    }
    let (status, stdout, stderr) = running.finish(Duration::from_secs(30));
    assert!(!sock.exists(), "{name}: the stop socket was left behind");
    assert!(status.success(), "{name}: {status:?}\n{stdout}\n{stderr}");
    assert!(
        stdout.trim_end().ends_with("final mode: off"),
        "{name}: {stdout}"
    );
    assert!(stdout.contains("stop requested"), "{name}: {stdout}");
    if let Stop::Signal(_) = how {
        assert!(
            stdout.contains(&format!("stopped by {name}")),
            "{name}: {stdout}"
        );
    }
    let c = read_log(&log).expect("log");
    assert!(c.complete, "{name}: log not finished");
    assert!(c.ticks.iter().any(|r| r.mode == Mode::Damping), "{name}");
    assert_eq!(c.ticks.last().expect("ticks").mode, Mode::Off, "{name}");
}

#[test]
fn sighup_stops_safely() {
    stop_with(Stop::Signal(libc::SIGHUP), "SIGHUP");
}

#[test]
fn sigquit_stops_safely() {
    stop_with(Stop::Signal(libc::SIGQUIT), "SIGQUIT");
}

#[test]
fn sigint_stops_safely() {
    stop_with(Stop::Signal(libc::SIGINT), "SIGINT");
}

#[test]
fn a_write_to_the_stop_socket_stops_safely() {
    stop_with(Stop::Socket, "stop socket");
}

#[test]
fn a_run_that_cannot_open_its_bus_leaves_no_log_behind() {
    // A robot run on a CAN interface that does not exist: refused before any file is made.
    let dir = tempfile::Builder::new()
        .prefix("leg-driver-start-")
        .tempdir()
        .expect("temporary directory");
    let cfg = dir.path().join("robot.toml");
    let text =
        leg_driver::config::SIM_CONFIG.replace("interface = \"mock\"", "interface = \"nocan7\"");
    std::fs::write(&cfg, text).expect("write config");
    let log = dir.path().join("run.mcap");
    let out = bin()
        .args(["run", "--duration", "1", "--no-realtime", "--config"])
        .arg(&cfg)
        .arg("--log")
        .arg(&log)
        .output()
        .expect("run");
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("nocan7"), "{e}");
    assert!(!log.exists(), "a failed start left {}", log.display());
}

#[test]
fn bringup_reads_back_asks_before_zeroing_and_soft_starts_into_homing() {
    let _serial = one_at_a_time();
    use std::io::Write;
    // The simulated leg stands loaded on the ground and folds under zero torque: a short
    // read-back. The operator answers "no": nothing is zeroed, then the soft start and homing.
    let mut child = bin()
        .args([
            "bringup",
            "--sim",
            "--watch",
            "0.1",
            "--no-realtime",
            "--set-zero",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn bringup");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(b"no\n")
        .expect("answer");
    let status = wait_within(&mut child, Duration::from_secs(60), "bringup");
    let mut stdout = String::new();
    child
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut stdout)
        .expect("stdout");
    let mut stderr = String::new();
    child
        .stderr
        .take()
        .expect("stderr")
        .read_to_string(&mut stderr)
        .expect("stderr");
    assert!(status.success(), "{stdout}\n{stderr}");
    for words in [
        "bus: Active",
        "within the joint limits",
        "hip",
        "[-170.0, +170.0]",
        "not zeroed",
        "soft start into homing",
    ] {
        assert!(stdout.contains(words), "{words}: {stdout}");
    }
    assert!(stderr.contains("type `zero`"), "{stderr}");
    assert!(stdout.trim_end().ends_with("final mode: off"), "{stdout}");
}
