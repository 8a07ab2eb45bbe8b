"""``grf-train close-loop`` end to end, in the command form acceptance runs."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomllib
from support import testdata
from support.cli import Ran, grf_train

REQUIRED = ("effects", "rmse_before", "rmse_after", "r2_before", "r2_after", "unexplained")


def console(*args: str) -> subprocess.CompletedProcess:
    """``grf-train close-loop`` through the console entry point in a fresh interpreter."""
    return subprocess.run([sys.executable, "-m", "grf_train.cli", "close-loop", *args],
                          capture_output=True, text=True, timeout=600)


def run(*args: str) -> Ran:
    """``grf-train close-loop`` in this process (no interpreter start-up)."""
    return grf_train("close-loop", *args)


def test_help() -> None:
    p = run("--help")
    assert p.returncode == 0 and "--measured" in p.stdout


def test_command_on_a_log_with_extra_base_mass(tmp_path: Path) -> None:
    log = testdata.make_log(tmp_path / "log.csv", {"extra_base_mass": 0.5}, seconds=20.0, seed=4)
    out = tmp_path / "out"
    p = console("--measured", str(log), "--robot", "default", "--out", str(out), "--json", "--bootstrap", "50")
    assert p.returncode == 0, p.stderr
    report = json.loads(p.stdout)
    for k in REQUIRED:
        assert k in report
    assert json.loads((out / "report.json").read_text())["decision"] == report["decision"]
    e = report["effects"][0]
    assert e["name"] == "extra_base_mass" and set(e) >= {"name", "params", "uncertainty", "heldout_gain"}
    assert e["params"]["extra_base_mass"] == pytest.approx(0.5, rel=0.2)
    assert e["driven_by"] == "momentum"
    assert report["rmse_after"] < 0.5 * report["rmse_before"]
    robot = tomllib.loads((out / "robot.toml").read_text())
    assert robot["effects"]["extra_base_mass"] == pytest.approx(0.5, rel=0.2)
    assert (out / "report.md").read_text().startswith("# Close-the-loop report")
    assert (out / "residual_before_after.png").is_file()


def test_bad_input_names_the_problem(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("t,q1,q2\n0,1,2\n")
    p = run("--measured", str(bad), "--out", str(tmp_path / "o"))
    assert p.returncode == 1 and "lacks columns" in p.stderr
    nan = tmp_path / "nan.csv"
    rows = np.zeros((5, 8))
    rows[3, 7] = np.nan
    np.savetxt(nan, rows, delimiter=",", header="t,q1,q2,dq1,dq2,tau1,tau2,grf", comments="")
    p = run("--measured", str(nan), "--out", str(tmp_path / "o"))
    assert p.returncode == 1 and "row 4" in p.stderr and "grf" in p.stderr
    p = run("--measured", str(nan), "--out", str(tmp_path / "o"), "--bootstrap", "0")
    assert p.returncode == 1 and "--bootstrap 0: at least 2" in p.stderr


def test_retrain_keeps_stdout_one_json_object_and_trains_on_stance(tmp_path: Path) -> None:
    log = testdata.make_log(tmp_path / "log.csv", {"knee_coulomb": 0.3}, seconds=20.0, seed=5)
    out = tmp_path / "out"
    p = run("--measured", str(log), "--robot", "default", "--out", str(out), "--json",
            "--bootstrap", "20", "--retrain", "--retrain-seconds", "6")
    assert p.returncode == 0, p.stderr
    report = json.loads(p.stdout)  # the stage-1 trainings print to stderr, not here
    header = (out / "train_before.csv").read_text().splitlines()[0].split(",")
    assert "contact" in header and "run" in header
    trained = json.loads((out / "stage1_after" / "metrics.json").read_text())
    assert trained["train_on"] == "stance"
    s1 = report["stage1"]
    assert s1["after"]["stage1"]["rmse"] < s1["before"]["stage1"]["rmse"]
