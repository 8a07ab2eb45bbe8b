"""Close-the-loop on a pair of ``leg-driver run --sim`` logs of one robot: a stance log (cubic
moves) and a lifted log (``--lifted``, following the lifted joint sweep close-loop proposes,
read from its trajectory file), both with the same undeclared hip Coulomb friction. In stance
hip and knee friction are confounded; the lifted log's hip torque view names the hip. The
lifted log is resimulated on the lifted leg before and after (its torque views), and the
updated robot file carries the effect. One close-loop run of about 20 s on this kind of machine.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import tomllib
from grf_train.closeloop.experiments import lifted_sweep, to_toml
from grf_train.closeloop.logio import read_measured
from grf_train.closeloop.pipeline import Options, run_joint
from grf_train.closeloop.robot import load_params

ROOT = Path(__file__).resolve().parents[2]
HIP = 0.3  # N m
NOISE = ["encoder_noise=0.0002", "grf_noise=0.2", f"hip_coulomb={HIP}"]


def driver() -> Path:
    for cand in (ROOT / ".venv/bin/leg-driver", ROOT / "target/release/leg-driver"):
        if cand.exists():
            return cand
    found = shutil.which("leg-driver")
    if not found:
        pytest.skip("leg-driver binary not built (run scripts/setup)")
    return Path(found)


def record(tmp: Path, name: str, args: list[str]) -> Path:
    drv = driver()
    mcap, csv = tmp / f"{name}.mcap", tmp / f"{name}.csv"
    cmd = [str(drv), "run", "--sim", "--fast", *args, "--log", str(mcap)]
    for e in NOISE:
        cmd += ["--effect", e]
    run = subprocess.run(cmd, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    exp = subprocess.run([str(drv), "export", str(mcap), "--csv", str(csv)], capture_output=True, text=True)
    assert exp.returncode == 0, exp.stderr
    return csv


def test_a_driver_stance_and_lifted_pair_names_the_hip_friction(tmp_path: Path) -> None:
    sweep = tmp_path / "experiment_lifted.toml"
    sweep.write_text(to_toml(lifted_sweep(load_params("seed"), 15.0)))
    stance = record(tmp_path, "stance", ["--trajectory", "cubic", "--duration", "24"])
    lifted = record(tmp_path, "lifted", ["--lifted", "--trajectory", str(sweep), "--duration", "15"])
    lifted_cols = read_measured(str(lifted))
    assert abs(lifted_cols["grf"]).max() < 2.0  # the foot never touched: the load cell's noise
    opts = Options(robot="seed", bootstrap=80, log_names=["stance.csv", "lifted.csv"])
    r = run_joint([read_measured(str(stance)), lifted_cols], 0.001, tmp_path / "out", opts)
    claims = {e["name"]: e["params"][e["name"]] for e in r["effects"] if e["role"] == "identified"}
    assert set(claims) == {"hip_coulomb"}, r["decision"]
    assert claims["hip_coulomb"] == pytest.approx(HIP, rel=0.2)
    assert r["rmse_after"] <= 0.5 * r["rmse_before"]
    # resimulated per log and per view: the lifted log's hip torque on the lifted leg
    logs = {lg["name"]: lg for lg in r["resim"]["logs"]}
    hip = logs["lifted.csv"]["views"]["hip_torque"]
    assert hip["rmse_after"] < 0.5 * hip["rmse_before"], hip
    assert "grf" in logs["stance.csv"]["views"]
    updated = tomllib.loads((tmp_path / "out" / "robot.toml").read_text())["effects"]
    assert updated["hip_coulomb"] == pytest.approx(claims["hip_coulomb"])
