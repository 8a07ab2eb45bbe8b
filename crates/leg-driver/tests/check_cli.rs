//! `leg-driver check --config FILE` as acceptance runs it: each unsafe configuration exits
//! non-zero naming the field; a robot path that is not a robot file is not echoed.

use std::process::Command;

fn check(text: &str) -> (bool, String) {
    let dir = tempfile::Builder::new()
        .prefix("leg-driver-check-")
        .tempdir()
        .expect("temporary directory");
    let cfg = dir.path().join("robot.toml");
    std::fs::write(&cfg, text).expect("write config");
    let out = Command::new(env!("CARGO_BIN_EXE_leg-driver"))
        .env("RUST_BACKTRACE", "0")
        .arg("check")
        .arg("--config")
        .arg(&cfg)
        .output()
        .expect("run check");
    let all = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), all)
}

const EXAMPLE: &str = include_str!("../config/robot.example.toml");

#[test]
fn unsafe_configs_exit_non_zero_naming_the_field() {
    let (ok, out) = check(EXAMPLE);
    assert!(ok, "{out}");
    let mnm = format!(
        "{}\n[motor_models.mnm]\np_min = -12.5\np_max = 12.5\nv_min = -45.0\nv_max = 45.0\nt_min = -45000.0\nt_max = 45000.0\nkp_max = 500.0\nkd_max = 5.0\n",
        EXAMPLE.replacen("model = \"seed\"", "model = \"mnm\"", 1)
    );
    for (text, field) in [
        (mnm, "motors.hip.model.t_max"),
        (EXAMPLE.replace("kp = 70.0", "kp = 1e9"), "pd.kp"),
        (
            EXAMPLE.replacen("torque = \"13 N m\"", "torque = 1e9", 1),
            "limits.hip.torque",
        ),
        (
            EXAMPLE.replace("motor_timeout = \"5 ms\"", "motor_timeout = \"999 ms\""),
            "watchdog.motor_timeout",
        ),
        (
            EXAMPLE.replace("knee_coupling = 1.0", "knee_coupling = 1e9"),
            "transmission.knee_coupling",
        ),
        (
            EXAMPLE.replace("baud = 115200", "baud = 0"),
            "loadcell.baud",
        ),
        // Two motors on one CAN id would both obey the hip's frames.
        (EXAMPLE.replacen("id = 2", "id = 1", 1), "motors.knee.id"),
        // A direction other than +-1 scales the joint instead of mirroring it.
        (
            EXAMPLE.replacen("direction = 1.0", "direction = 0.5", 1),
            "transmission.hip.direction",
        ),
        (
            EXAMPLE.replacen("torque = \"13 N m\"", "torque = \"0 N m\"", 1),
            "limits.hip.torque",
        ),
        (
            EXAMPLE.replacen("torque = \"13 N m\"", "torque = \"-13 N m\"", 1),
            "limits.hip.torque",
        ),
        (
            EXAMPLE.replacen("velocity = \"30 rad/s\"", "velocity = \"0 rad/s\"", 1),
            "limits.hip.velocity",
        ),
        (
            EXAMPLE.replace("motor_timeout = \"5 ms\"", "motor_timeout = \"0 ms\""),
            "watchdog.motor_timeout",
        ),
    ] {
        let (ok, out) = check(&text);
        assert!(!ok, "{field}: accepted\n{out}");
        assert!(out.contains(&format!("`{field}`")), "{field}: {out}");
    }
    let (ok, out) = check(&EXAMPLE.replace("robot = \"seed\"", "robot = \"/etc/passwd\""));
    assert!(!ok);
    assert!(out.contains("`robot`") && !out.contains("root:"), "{out}");
}
