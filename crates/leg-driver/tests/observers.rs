//! The model-based observers in the driver loop: selected by `--observer` or by the config's
//! `estimator.observers`, logged next to the learned estimate, exported as `smo` / `momentum`.

use std::path::PathBuf;
use std::process::Command;

use leg_driver::mcaplog::read_log;
use leg_driver::record::Mode;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_leg-driver"))
}

/// A fresh directory for one test's files, removed when the test ends (also when it fails).
fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("leg-driver-obs-test-")
        .tempdir()
        .expect("temporary directory")
}

/// Header and rows of a CSV of numbers (`nan` parses to NaN).
fn read_csv(path: &PathBuf) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(|c| c.parse::<f64>().unwrap()).collect())
        .collect();
    (header, rows)
}

#[test]
fn fast_sim_run_with_both_observers_tracks_the_stance_grf() {
    let dir = scratch();
    let log = dir.path().join("obs.mcap");
    let csv = dir.path().join("obs.csv");
    let out = bin()
        .args(["run", "--sim", "--fast", "--duration", "2", "--log"])
        .arg(&log)
        .args(["--observer", "smo", "--observer", "momentum"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let c = read_log(&log).unwrap();
    assert_eq!(c.observer_names(), ["smo", "momentum"]);

    let out = bin()
        .arg("export")
        .arg(&log)
        .arg("--csv")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(out.status.success());
    let (header, rows) = read_csv(&csv);
    let col = |n: &str| {
        header
            .iter()
            .position(|h| h == n)
            .unwrap_or_else(|| panic!("{n} not in {header:?}"))
    };
    let (truth, contact) = (col("grf_true"), col("contact"));
    assert!(
        !header.iter().any(|h| h.starts_with("observer")),
        "{header:?}"
    );
    assert_eq!(rows.len(), 2000);
    for name in ["smo", "momentum"] {
        let k = col(name);
        assert!(
            rows.iter().all(|r| r[k].is_finite()),
            "{name}: NaN in a running row"
        );
        // In stance (the simulator's contact flag), after the first 0.2 s of the trajectory.
        let stance: Vec<&Vec<f64>> = rows.iter().skip(200).filter(|r| r[contact] > 0.5).collect();
        assert!(stance.len() > 1000, "{}", stance.len());
        let n = stance.len() as f64;
        let rmse = (stance
            .iter()
            .map(|r| (r[k] - r[truth]).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        let mean = stance.iter().map(|r| r[truth]).sum::<f64>() / n;
        let swing = {
            let lo = stance
                .iter()
                .map(|r| r[truth])
                .fold(f64::INFINITY, f64::min);
            let hi = stance
                .iter()
                .map(|r| r[truth])
                .fold(f64::NEG_INFINITY, f64::max);
            hi - lo
        };
        eprintln!("{name}: stance rmse {rmse:.3} N, mean grf {mean:.2} N, swing {swing:.2} N");
        assert!(mean > 20.0, "{mean}");
        assert!(rmse < 0.05 * mean, "{name}: rmse {rmse} N vs mean {mean} N");
    }
}

#[test]
fn config_selects_the_observers() {
    let dir = scratch();
    let cfg = dir.path().join("obs.toml");
    let log = dir.path().join("cfg.mcap");
    std::fs::write(
        &cfg,
        format!(
            "{}\n[estimator]\nobservers = [\"momentum\"]\n",
            leg_driver::config::SIM_CONFIG
        ),
    )
    .unwrap();
    let out = bin()
        .args(["run", "--sim", "--fast", "--duration", "0.5", "--config"])
        .arg(&cfg)
        .arg("--log")
        .arg(&log)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let c = read_log(&log).unwrap();
    assert_eq!(c.observer_names(), ["momentum"]);
    let running: Vec<_> = c.ticks.iter().filter(|r| r.mode == Mode::Running).collect();
    assert!(running.iter().all(|r| r.observers[0].is_finite()));
    assert!(running.iter().all(|r| r.observers[1].is_nan()));
    // An unknown name on the command line is refused, naming it.
    let out = bin()
        .args([
            "run",
            "--sim",
            "--fast",
            "--duration",
            "0.1",
            "--observer",
            "kalman",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("kalman"));
}
