"""Close-the-loop's drift section on simulated joint logs with an injected drift of known
parameters: the thermal torque-constant drift (``thermal_tau``, ``thermal_gain``) and the
load-cell zero drift (``loadcell_drift``, ``loadcell_drift_tau``), carried by the simulated plant
(``leg_sim::thermal``, ``leg_sim::sensors``), from ``grf-train simulate --trajectory-file`` and
from ``leg-driver run --sim``.

The trajectory alternates stance squats at a low and a high hip height (more and less knee
torque, so more and less heating): the thermal state then rises and falls with the heating,
where a load-cell zero follows the clock. Logs are 30 s (short time constants, so the drift
settles within the fit part): each case is one close-loop run of about 15 s on this kind of
machine. The CI set runs four cases; every case runs with ``GRF_CLOSELOOP_FULL=1``.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import tomllib
from grf_train.closeloop.experiments import to_toml
from grf_train.closeloop.logio import read_measured
from grf_train.closeloop.pipeline import Options, run_joint

ROOT = Path(__file__).resolve().parents[2]
FULL = os.environ.get("GRF_CLOSELOOP_FULL") == "1"
SECONDS = 30.0
NOISE = ["encoder_noise=0.0005", "grf_noise=0.3"]
THERMAL = {"thermal_tau": 5.0, "thermal_gain": 0.004}
ZERO = {"loadcell_drift": -1.5, "loadcell_drift_tau": 6.0}
CASES = {"thermal": THERMAL, "zero": ZERO, "clean": {}}
CI = [("sim", "thermal"), ("sim", "zero"), ("driver", "thermal"), ("driver", "clean")]
ALL = [(src, case) for src in ("sim", "driver") for case in CASES]


def squats(path: Path, seconds: float = SECONDS) -> Path:
    """Hip-height sinusoids alternating about a low and a high mean, as a trajectory file."""
    parts: list[dict] = [{"kind": "hold", "h": 0.295, "duration": 1.0}]
    top, t, i = 0.295, 1.0, 0
    while t < seconds:
        h0, a = (0.28, 0.015) if i % 2 == 0 else (0.35, 0.01)
        parts.append({"kind": "cubic", "from": top, "to": h0 + a, "move_time": 0.8, "hold": 0.2})
        parts.append({"kind": "sine", "h0": h0, "amplitude": a, "frequency": 0.8, "phase": math.pi / 2,
                      "duration": 7.5})
        top, t, i = h0 + a, t + 8.5, i + 1
    path.write_text(to_toml({"kind": "sequence", "parts": parts}))
    return path


def driver_binary() -> Path:
    for cand in (ROOT / ".venv/bin/leg-driver", ROOT / "target/release/leg-driver"):
        if cand.exists():
            return cand
    found = shutil.which("leg-driver")
    if not found:
        pytest.skip("leg-driver binary not built (run scripts/setup)")
    return Path(found)


def record(tmp: Path, source: str, effects: dict[str, float]) -> tuple[Path, str]:
    """The log of ``source`` (``sim``: grf-train simulate on the default robot; ``driver``:
    leg-driver run --sim on its built-in seed robot, exported with its homing, so the log starts
    when the motors do) and the robot to analyse it with."""
    traj = squats(tmp / "squats.toml")
    fx = [f"{k}={v}" for k, v in effects.items()] + NOISE
    csv = tmp / f"{source}.csv"
    if source == "sim":
        cmd = [sys.executable, "-m", "grf_train.cli", "simulate", "--robot", "default", "--trajectory-file",
               str(traj), "--samples", str(int(SECONDS * 1000)), "--out", str(csv), "--no-progress"]
        for e in fx:
            cmd += ["--effect", e]
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        return csv, "default"
    drv = driver_binary()
    mcap = tmp / "driver.mcap"
    cmd = [str(drv), "run", "--sim", "--fast", "--trajectory", str(traj), "--duration", str(SECONDS),
           "--log", str(mcap)]
    for e in fx:
        cmd += ["--effect", e]
    run = subprocess.run(cmd, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    exp = subprocess.run([str(drv), "export", str(mcap), "--csv", str(csv), "--all"], capture_output=True, text=True)
    assert exp.returncode == 0, exp.stderr
    return csv, "seed"


@pytest.mark.parametrize(("source", "case"), ALL if FULL else CI)
def test_an_injected_drift_is_named_with_its_parameters(tmp_path: Path, source: str, case: str) -> None:
    effects = CASES[case]
    csv, robot = record(tmp_path, source, effects)
    opts = Options(robot=robot, resim=False, bootstrap=40, log_names=[csv.name])
    r = run_joint(read_measured(str(csv)), 0.001, tmp_path / "out", opts)
    d = r["drift"]
    updated = tomllib.loads((tmp_path / "out" / "robot.toml").read_text())["effects"]
    if case == "clean":
        assert d["effect"] == "none", d["verdict"]
        assert updated.get("thermal_gain", 0.0) == 0.0 and updated.get("loadcell_drift", 0.0) == 0.0
        return
    if case == "thermal":
        assert d["effect"] == "thermal", d["verdict"]
        ph = d["physical"]
        assert d["params"]["tau_s"] == pytest.approx(THERMAL["thermal_tau"], rel=0.2)
        assert ph["thermal_gain_per_nm2"] == pytest.approx(THERMAL["thermal_gain"], rel=0.2)
        # the static torque scale the drift's mean pulled down is put back near the plant's 1
        assert ph["torque_scale"] == pytest.approx(1.0, abs=0.05)
        assert updated["thermal_tau"] == pytest.approx(d["params"]["tau_s"])
        assert updated["thermal_gain"] == pytest.approx(ph["thermal_gain_per_nm2"])
    else:
        # a zero drift is not mistaken for the thermal one
        assert d["effect"] == "load_cell_zero", d["verdict"]
        assert d["params"]["zero_offset"] == pytest.approx(ZERO["loadcell_drift"], rel=0.2)
        assert d["params"]["zero_tau_s"] == pytest.approx(ZERO["loadcell_drift_tau"], rel=0.2)
        assert updated["loadcell_drift"] == pytest.approx(d["params"]["zero_offset"])
        assert updated.get("thermal_gain", 0.0) == 0.0
    assert d["heldout_rmse_after"] < 0.5 * d["heldout_rmse_before"]
    assert d["heldout_rmse_after"] < d["heldout_rmse_null"]
