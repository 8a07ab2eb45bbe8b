//! The binary as acceptance runs it: `run --sim --fast`, `export`, a real-time `run --sim`,
//! SIGTERM (safe stop, valid file) and kill -9 (readable up to the last complete chunk).

mod common;

use std::process::Stdio;
use std::time::{Duration, Instant};

use common::child::{bin, spawn_running};

use leg_driver::mcaplog::read_log;
use leg_driver::record::Mode;

/// A fresh directory for one test's files, removed when the test ends (also when it fails).
fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("leg-driver-test-")
        .tempdir()
        .expect("temporary directory")
}

#[test]
fn fast_sim_run_then_export_to_measured_log_csv() {
    let dir = scratch();
    let log = dir.path().join("run.mcap");
    let csv = dir.path().join("run.csv");
    let out = bin()
        .args(["run", "--sim", "--fast", "--duration", "2", "--log"])
        .arg(&log)
        .args(["--effect", "knee_coulomb=0.4"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    for words in ["deadline misses", "dropped", "p99", "compute time per tick"] {
        assert!(stdout.contains(words), "{words}: {stdout}");
    }
    assert!(stderr.contains("no estimator model"), "{stderr}");
    assert!(stderr.contains("knee_coulomb=0.4"), "{stderr}");
    let c = read_log(&log).unwrap();
    assert!(c.complete && c.stats.is_some());
    assert!(c.ticks.iter().filter(|r| r.mode == Mode::Running).count() >= 2000);
    // Standing on the ground: the simulated load cell carries the robot's weight on average
    // (the sine's accelerations average out; a 10 % band catches a load-cell scale error).
    let running: Vec<_> = c.ticks.iter().filter(|r| r.mode == Mode::Running).collect();
    let mean = running.iter().map(|r| r.grf).sum::<f64>() / running.len() as f64;
    let weight = leg_driver::config::Config::from_str(leg_driver::config::SIM_CONFIG, "sim", None)
        .unwrap()
        .robot
        .weight();
    assert!(
        (mean - weight).abs() < 0.1 * weight,
        "mean grf {mean} N, weight {weight} N"
    );

    let out = bin()
        .arg("export")
        .arg(&log)
        .arg("--csv")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(
        header.starts_with("t,q1,q2,dq1,dq2,tau1,tau2,grf,"),
        "{header}"
    );
    // No model: the all-NaN estimate columns are left out; the simulator's truth is in.
    assert!(
        header.contains("grf_true") && !header.contains("stage1"),
        "{header}"
    );
    assert_eq!(lines.count(), 2000);
    // Refuses to overwrite.
    let again = bin()
        .arg("export")
        .arg(&log)
        .arg("--csv")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(!again.status.success());
}

#[test]
fn bad_config_is_refused_naming_the_field() {
    let dir = scratch();
    let cfg = dir.path().join("bad.toml");
    let text = leg_driver::config::SIM_CONFIG.replace("model = \"seed\" }", "model = \"nope\" }");
    std::fs::write(&cfg, text).unwrap();
    let out = bin()
        .args(["run", "--sim", "--fast", "--duration", "1", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("motors.hip.model") && e.contains("nope"), "{e}");
}

#[test]
fn sigterm_stops_safely_and_kill9_leaves_a_readable_file() {
    let dir = scratch();
    // SIGTERM: safe stop, complete file.
    let log = dir.path().join("term.mcap");
    let running = spawn_running(
        bin()
            .args(["run", "--sim", "--duration", "30", "--no-realtime", "--log"])
            .arg(&log),
        "SIGTERM",
    );
    running.signal(libc::SIGTERM);
    let (status, stdout, stderr) = running.finish(Duration::from_secs(30));
    assert!(status.success(), "{stderr}");
    assert!(stdout.contains("stop requested"), "{stdout}");
    let c = read_log(&log).unwrap();
    assert!(c.complete);
    assert_eq!(c.ticks.last().unwrap().mode, Mode::Off);
    assert!(c.ticks.iter().any(|r| r.mode == Mode::Damping));

    // kill -9: readable up to the last complete chunk.
    let log = dir.path().join("killed.mcap");
    let mut running = spawn_running(
        bin()
            .args(["run", "--sim", "--duration", "30", "--no-realtime", "--log"])
            .arg(&log),
        "kill -9",
    );
    // Kill once the file on disk holds more than 500 ticks, some of them past homing (its
    // chunks are flushed as it runs).
    let on_disk = |c: &leg_driver::mcaplog::LogContents| {
        let running = c.ticks.iter().filter(|r| r.mode == Mode::Running).count();
        c.ticks.len() > 500 && running > 100
    };
    let end = Instant::now() + Duration::from_secs(30);
    while !read_log(&log).is_ok_and(|c| on_disk(&c)) {
        assert!(
            Instant::now() < end,
            "the running driver's log never held 100 running ticks"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let child = &mut running.child;
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let c = read_log(&log).unwrap();
    assert!(!c.complete);
    assert!(c.ticks.len() > 500, "{} ticks recovered", c.ticks.len());
    // Records are in order from the start.
    assert_eq!(c.ticks[0].tick, 0);
    assert!(c.ticks.windows(2).all(|w| w[1].tick > w[0].tick));
    let csv = dir.path().join("killed.csv");
    let out = bin()
        .arg("export")
        .arg(&log)
        .arg("--csv")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("cut short"));
}

#[test]
fn emulate_answers_a_run_over_a_vcan_interface() {
    // Needs a virtual CAN interface named vcan0 (`ip link add dev vcan0 type vcan`, `ip link
    // set vcan0 up`); kernels without the vcan module cannot have one.
    if !std::path::Path::new("/sys/class/net/vcan0").exists() {
        eprintln!("skipped: no vcan0 interface (needs the vcan kernel module, absent here)");
        return;
    }
    let dir = scratch();
    let cfg = dir.path().join("vcan.toml");
    let text =
        leg_driver::config::SIM_CONFIG.replace("interface = \"mock\"", "interface = \"vcan0\"");
    std::fs::write(&cfg, text).unwrap();
    let mut emu = bin()
        .args(["emulate", "--can", "vcan0", "--config"])
        .arg(&cfg)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let log = dir.path().join("vcan.mcap");
    let out = bin()
        .args(["run", "--duration", "1", "--no-realtime", "--config"])
        .arg(&cfg)
        .arg("--log")
        .arg(&log)
        .output()
        .unwrap();
    // SAFETY: signalling our own child.
    unsafe {
        libc::kill(emu.id() as i32, libc::SIGINT);
    }
    let _ = emu.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let c = read_log(&log).unwrap();
    assert!(c.ticks.iter().filter(|r| r.mode == Mode::Running).count() >= 900);
}

#[test]
fn emulate_names_an_interface_that_does_not_exist() {
    let out = bin()
        .args(["emulate", "--can", "nosuchcan9"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("nosuchcan9"), "{e}");
}
