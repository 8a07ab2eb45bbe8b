//! `leg-driver run --sim --lifted` and `--trajectory FILE`: the carriage held, the foot never
//! touching, the joints following a joint-space file as close-loop writes it; bad files refused
//! before anything starts, naming what is wrong.

use std::process::Command;

use leg_driver::mcaplog::read_log;
use leg_driver::record::Mode;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_leg-driver"))
}

fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("leg-driver-lifted-")
        .tempdir()
        .expect("temporary directory")
}

/// A lifted sweep in the form `grf_train.closeloop.experiments.to_toml` writes.
const SWEEP: &str = "# Lifted joint sweep (grf-train close-loop): carriage held, foot in the air.
kind = \"joint_multisine\"
duration = 4.0
fade = 1.0
rest = [0.5, -1.0]
hip = [
  { frequency = 0.61, amplitude = 0.15, phase = 1.2 },
  { frequency = 1.37, amplitude = 0.07, phase = 0.4 },
]
knee = [
  { frequency = 0.83, amplitude = 0.17, phase = 2.0 },
  { frequency = 1.71, amplitude = 0.07, phase = 5.1 },
]
";

#[test]
fn a_lifted_sim_run_follows_the_joint_file_with_the_foot_in_the_air() {
    let dir = scratch();
    let file = dir.path().join("experiment_lifted.toml");
    std::fs::write(&file, SWEEP).expect("write");
    let log = dir.path().join("lifted.mcap");
    let out = bin()
        .args(["run", "--sim", "--fast", "--lifted", "--duration", "4"])
        .arg("--trajectory")
        .arg(&file)
        .arg("--log")
        .arg(&log)
        .args(["--effect", "hip_coulomb=0.3"])
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("lifted"), "{stderr}");
    let c = read_log(&log).expect("log");
    let running: Vec<_> = c.ticks.iter().filter(|r| r.mode == Mode::Running).collect();
    assert!(running.len() >= 3900, "{} running ticks", running.len());
    // The foot never touched and the carriage stayed on its stop.
    assert!(
        c.ticks
            .iter()
            .all(|r| r.sim_contact == 0.0 && r.sim_grf.abs() < 1e-6),
        "the foot touched"
    );
    let z0 = running[0].sim_z;
    assert!(running.iter().all(|r| (r.sim_z - z0).abs() < 1e-3));
    // The reference is the file's, and the joints follow it (independent hip and knee moves).
    let first = running[0];
    assert!((first.q_d[0] - 0.5).abs() < 1e-3 && (first.q_d[1] + 1.0).abs() < 1e-3);
    let span = |j: usize| {
        let v: Vec<f64> = running.iter().map(|r| r.q_d[j]).collect();
        v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
    };
    assert!(span(0) > 0.2 && span(1) > 0.2, "{} {}", span(0), span(1));
    let err = running
        .iter()
        .map(|r| (r.q[0] - r.q_d[0]).abs().max((r.q[1] - r.q_d[1]).abs()))
        .fold(0.0, f64::max);
    assert!(err < 0.1, "tracking error {err} rad");
}

#[test]
fn bad_trajectory_files_are_refused_naming_what_is_wrong_and_nothing_is_written() {
    let dir = scratch();
    let log = dir.path().join("never.mcap");
    let run = |name: &str, text: &str, lifted: bool, duration: &str| {
        let file = dir.path().join(name);
        std::fs::write(&file, text).expect("write");
        let mut cmd = bin();
        cmd.args(["run", "--sim", "--fast", "--duration", duration]);
        if lifted {
            cmd.arg("--lifted");
        }
        let out = cmd
            .arg("--trajectory")
            .arg(&file)
            .arg("--log")
            .arg(&log)
            .output()
            .expect("runs");
        assert!(!out.status.success(), "{name} accepted");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    // The knee sweeps past its limit (the seed robot's knee stops at -160 deg).
    let e = run(
        "wide.toml",
        &SWEEP.replace("amplitude = 0.17", "amplitude = 2.5"),
        true,
        "4",
    );
    assert!(e.contains("knee") && e.contains("joint limits"), "{e}");
    // Too fast for the joint's velocity limit.
    let e = run(
        "fast.toml",
        &SWEEP.replace(
            "frequency = 1.37, amplitude = 0.07",
            "frequency = 19.0, amplitude = 0.4",
        ),
        true,
        "4",
    );
    assert!(e.contains("hip") && e.contains("velocity limit"), "{e}");
    // Joint references with the foot on the ground.
    let e = run("ground.toml", SWEEP, false, "4");
    assert!(e.contains("needs --lifted"), "{e}");
    // Shorter than the run.
    let e = run("short.toml", SWEEP, true, "10");
    assert!(e.contains("--duration"), "{e}");
    // A misspelt field and an unknown kind.
    let e = run("typo.toml", &SWEEP.replace("fade", "fdae"), true, "4");
    assert!(e.contains("fdae"), "{e}");
    let e = run("kind.toml", "kind = \"spiral\"\n", true, "4");
    assert!(e.contains("spiral"), "{e}");
    // A hip-height file out of reach.
    let e = run(
        "high.toml",
        "kind = \"sine\"\nh0 = 0.3\namplitude = 0.5\nfrequency = 1.0\nduration = 5.0\n",
        false,
        "4",
    );
    assert!(e.contains("reachable"), "{e}");
    assert!(!log.exists(), "a refused run left a log");
}

#[test]
fn a_hip_height_file_runs_in_stance() {
    let dir = scratch();
    let file = dir.path().join("experiment_fast.toml");
    std::fs::write(
        &file,
        "kind = \"sequence\"\nparts = [\n  { kind = \"hold\", h = 0.33, duration = 0.5 },\n  { kind = \"sine\", h0 = 0.3, amplitude = 0.03, frequency = 1.5, phase = 1.5707963267948966, duration = 1.5 },\n]\n",
    )
    .expect("write");
    let log = dir.path().join("fast.mcap");
    let out = bin()
        .args(["run", "--sim", "--fast", "--duration", "2"])
        .arg("--trajectory")
        .arg(&file)
        .arg("--log")
        .arg(&log)
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let c = read_log(&log).expect("log");
    let running: Vec<_> = c.ticks.iter().filter(|r| r.mode == Mode::Running).collect();
    let h: Vec<f64> = running.iter().map(|r| r.h_d).collect();
    assert!((h[0] - 0.33).abs() < 1e-6, "{}", h[0]);
    let lo = h.iter().cloned().fold(f64::MAX, f64::min);
    assert!((lo - 0.27).abs() < 1e-3, "{lo}");
    let mean = running.iter().map(|r| r.grf).sum::<f64>() / running.len() as f64;
    assert!(mean > 20.0, "standing: mean grf {mean}");
}

#[test]
fn on_the_robot_config_the_file_is_checked_before_the_bus_is_opened() {
    let dir = scratch();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/config/robot.example.toml");
    let run = |text: &str| {
        let file = dir.path().join("sweep.toml");
        std::fs::write(&file, text).expect("write");
        bin()
            .args(["run", "--config", config, "--lifted", "--duration", "4"])
            .arg("--trajectory")
            .arg(&file)
            .output()
            .expect("runs")
    };
    // Outside the knee's range: refused naming it, before anything talks to hardware.
    let out = run(&SWEEP.replace("amplitude = 0.17", "amplitude = 2.5"));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(e.contains("knee") && e.contains("joint limits"), "{e}");
    assert!(!e.contains("CAN interface"), "{e}");
    // A good file passes the check; the run then stops at the bus (no robot here).
    let out = run(SWEEP);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(e.contains("CAN interface"), "{e}");
}
