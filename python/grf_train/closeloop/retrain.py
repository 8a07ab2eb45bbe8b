"""Re-training stage 1 on the current and on the updated model's simulation (quick profile).

Training data: ``grf_rs.simulate(robot, "sine-grid", samples, seed)`` (rapier). Training:
``grf-train train-stage1 --quick`` (in-process). Returns the two weights files.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

import numpy as np

#: Columns of the training log: the measured-log columns, the contact flag (so the quick
#: profile can fit settled stance) and the run id (so the split is by run).
COLUMNS = ("t", "q1", "q2", "dq1", "dq2", "tau1", "tau2", "grf", "contact", "run")


def simulate_training_log(robot_spec: str, path: Path, seconds: float = 60.0, seed: int = 7) -> str:
    """Simulate a training log for ``robot_spec`` with ``grf_rs.simulate`` (sine-grid) and write
    it as CSV; returns the simulator's name."""
    import grf_rs

    robot = grf_rs.Robot.load(robot_spec)
    cols = grf_rs.simulate(robot, "sine-grid", int(seconds * 1000), seed)
    cols = {k: np.asarray(v, float) for k, v in cols.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    names = [c for c in COLUMNS if c in cols]
    np.savetxt(path, np.stack([cols[c] for c in names], axis=1), delimiter=",",
               header=",".join(names), comments="", fmt="%.9g")
    return "grf_rs.simulate"


def train_quick(data: Path, out: Path, robot_spec: str, seconds: float = 0.0) -> Path:
    """``grf-train train-stage1 --quick --data DATA --out OUT --robot ROBOT`` (the robot's
    geometry sets the static-map prior), with ``--max-seconds SECONDS`` when ``seconds > 0``
    (else the quick profile's budget); returns the weights path."""
    from grf_train.commands import train_stage1

    parser = argparse.ArgumentParser()
    train_stage1.add_arguments(parser)
    # No coverage runs: before and after are trained on each model's own simulation only.
    args = parser.parse_args(["--data", str(data), "--out", str(out), "--quick",
                              "--robot", robot_spec, "--coverage-runs", "0",
                              "--max-seconds", str(seconds)])
    # stdout belongs to the calling command (close-loop --json prints one JSON object there).
    with contextlib.redirect_stdout(sys.stderr):
        code = train_stage1.run(args)
    if code:
        raise ValueError(f"train-stage1 failed with exit code {code}")
    return out / "stage1.safetensors"


def retrain_pair(robot_spec: str, updated_robot: Path, out: Path,
                 seconds: float = 0.0) -> tuple[str, str, dict]:
    """Train stage 1 on the current and on the updated model's simulation, each within
    ``seconds`` of wall time (0: the quick profile's budget)."""
    t0 = time.perf_counter()
    info: dict = {}
    paths = []
    for tag, spec in (("before", robot_spec), ("after", str(updated_robot))):
        log = out / f"train_{tag}.csv"
        engine = simulate_training_log(spec, log)
        w = train_quick(log, out / f"stage1_{tag}", spec, seconds)
        paths.append(str(w))
        info[tag] = {"robot": spec, "data": str(log), "simulator": engine, "weights": str(w)}
    info["seconds"] = time.perf_counter() - t0
    return paths[0], paths[1], info
