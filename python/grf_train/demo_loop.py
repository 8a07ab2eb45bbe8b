"""The second half of the README's main job: the driver loop and close-the-loop.

1. A short ``leg-driver run --sim --fast`` session (the 1 kHz loop speaking MIT-protocol CAN
   bytes to the rapier simulator behind a mock bus) with the exported stage-1 estimator inside
   and an effect the model does not know (``knee_coulomb``); its MCAP log is exported to the
   measured-log CSV and the estimate is plotted against the simulated GRF.
2. Close-the-loop on a simulated "measured" log of a robot carrying an undeclared effect: the
   residual is traced to the effect, the model updated, and the before/after table printed.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np

from grf_train import cli

ROOT = Path(__file__).resolve().parents[2]


def _driver_binary() -> str:
    """The ``leg-driver`` executable: ``.venv/bin``, ``target/release``, then ``PATH``."""
    for cand in (ROOT / ".venv" / "bin" / "leg-driver", ROOT / "target" / "release" / "leg-driver"):
        if cand.exists():
            return str(cand)
    found = shutil.which("leg-driver")
    if found is None:
        raise FileNotFoundError("leg-driver not found: run scripts/setup first")
    return found


def driver_session(model: Path, out: Path, duration: float = 10.0) -> dict:
    """Run the driver against the simulator with ``model`` inside; returns the estimate's scores."""
    from grf_train.plots import estimate_vs_measured

    exe = _driver_binary()
    out.mkdir(parents=True, exist_ok=True)
    mcap, csv = out / "driver-run.mcap", out / "driver-run.csv"
    for p in (mcap, csv):
        p.unlink(missing_ok=True)
    run = subprocess.run(
        [exe, "run", "--sim", "--fast", "--no-realtime", "--duration", str(duration),
         "--trajectory", "sine", "--model", str(model), "--effect", "knee_coulomb=0.2",
         "--log", str(mcap)],
        capture_output=True, text=True, check=False,
    )
    if run.returncode != 0:
        raise RuntimeError(f"leg-driver run failed ({run.returncode}): {run.stderr.strip()}")
    stats = [ln for ln in (run.stdout + run.stderr).splitlines()
             if "deadline" in ln or "dropped" in ln or "p99" in ln]
    exp = subprocess.run([exe, "export", str(mcap), "--csv", str(csv)],
                         capture_output=True, text=True, check=False)
    if exp.returncode != 0:
        raise RuntimeError(f"leg-driver export failed ({exp.returncode}): {exp.stderr.strip()}")
    data = np.genfromtxt(csv, delimiter=",", names=True)
    truth = data["grf_true"] if "grf_true" in data.dtype.names else data["grf"]
    est = data["stage1"]
    ok = np.isfinite(est) & np.isfinite(truth)
    err = est[ok] - truth[ok]
    rmse = float(np.sqrt(np.mean(err**2)))
    r2 = float(1.0 - np.sum(err**2) / np.sum((truth[ok] - truth[ok].mean()) ** 2))
    plot = estimate_vs_measured(
        out / "driver-run.png", data["t"][ok], truth[ok], {"stage-1 estimate (in the loop)": est[ok]},
        f"leg-driver run --sim: estimate vs simulated GRF (undeclared knee friction): "
        f"RMSE {rmse:.3g} N", measured_label="simulated GRF")
    return {"rmse": rmse, "r2": r2, "n": int(ok.sum()), "csv": str(csv), "plot": plot,
            "stats": stats}


def close_loop(out: Path, seed: int = 3) -> dict:
    """Simulate a robot with an undeclared effect, then run ``grf-train close-loop`` on it."""
    out.mkdir(parents=True, exist_ok=True)
    measured = out / "measured.csv"
    measured.unlink(missing_ok=True)
    with contextlib.redirect_stdout(io.StringIO()):
        rc = cli.main(["simulate", "--robot", "default", "--trajectory", "sine-grid",
                       "--samples", "60000", "--seed", str(seed),
                       "--effect", "knee_coulomb=0.3", "--effect", "encoder_noise=1e-4",
                       "--effect", "grf_noise=0.2", "--out", str(measured)])
    if rc != 0:
        raise RuntimeError("grf-train simulate failed for the close-the-loop log")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(["close-loop", "--measured", str(measured), "--robot", "default",
                       "--out", str(out / "close-loop"), "--json", "--quiet"])
    if rc != 0:
        raise RuntimeError("grf-train close-loop failed")
    return json.loads(buf.getvalue()[buf.getvalue().index("{"):])
