//! `grf-infer bench --json` prints one JSON object with the acceptance keys.

mod common;

use std::process::Command;

#[test]
fn bench_json_has_medians_and_p99s() {
    let out = Command::new(env!("CARGO_BIN_EXE_grf-infer"))
        .args(["bench", "--json", "--batches", "50", "--per-batch", "5"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "stage1_ns",
        "bridge_ns",
        "update_ns",
        "stage1_p99_ns",
        "bridge_p99_ns",
        "update_p99_ns",
    ] {
        let x = v[key].as_f64().unwrap_or(f64::NAN);
        assert!(x > 0.0 && x.is_finite(), "{key}: {x}");
    }
    assert_eq!(v["stage1_macs"], 7648);
    assert_eq!(v["bridge_macs"], 488);
    assert_eq!(v["model"], "random");
}

/// `grf-infer bench --json` on the model at `p`, few batches: the process output and its JSON
/// (null when it printed none).
fn quick_bench(p: &std::path::Path) -> (std::process::Output, serde_json::Value) {
    let out = Command::new(env!("CARGO_BIN_EXE_grf-infer"))
        .args([
            "bench",
            "--json",
            "--batches",
            "20",
            "--per-batch",
            "2",
            "--model",
        ])
        .arg(p)
        .output()
        .unwrap();
    let v = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out, v)
}

#[test]
fn bench_with_model_and_info() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let p = dir.join("m.safetensors");
    std::fs::write(&p, common::paper_file()).unwrap();
    let (out, v) = quick_bench(&p);
    assert!(out.status.success());
    assert_eq!(v["bridge_model"].as_str().unwrap(), p.display().to_string());
    let info = Command::new(env!("CARGO_BIN_EXE_grf-infer"))
        .arg("info")
        .arg(&p)
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(v["stage1"]["sizes"][0], 14);
    let bad = Command::new(env!("CARGO_BIN_EXE_grf-infer"))
        .args(["bench", "--model", "/nonexistent.safetensors"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("/nonexistent.safetensors"));
}

#[test]
fn bench_takes_a_bridge_file_alone_behind_a_paper_stage1() {
    // `train-bridge` writes a bridge without stage 1; the bench times it behind stage 1 of the
    // paper's shapes (random weights) and says so.
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("bridge.safetensors");
    let meta = common::meta(&[
        ("format", "grf-mlp/1"),
        ("bridge.activation", "swish"),
        ("bridge.features", common::BRIDGE_FEATURES),
    ]);
    std::fs::write(
        &p,
        common::file(&common::stage("bridge", &[20, 16, 16, 1], 3), meta),
    )
    .unwrap();
    let (out, v) = quick_bench(&p);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(v["stage1_macs"], 7648);
    assert_eq!(v["bridge_sizes"], serde_json::json!([20, 16, 16, 1]));
    assert!(
        v["model"].as_str().unwrap().contains("holds no stage 1"),
        "{}",
        v["model"]
    );
    assert_eq!(v["bridge_model"].as_str().unwrap(), p.display().to_string());
    assert!(v["update_ns"].as_f64().unwrap() > 0.0);
}

#[test]
fn info_into_a_closed_pipe_ends_quietly() {
    use std::process::Stdio;
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("m.safetensors");
    std::fs::write(&p, common::paper_file()).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_grf-infer"))
        .arg("info")
        .arg(&p)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Close the reading end before the tool writes (as `| head -c 10` does once satisfied).
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
}
