"""The slow stance set and the --train-on row selection of train-stage1."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from grf_train import cli
from grf_train.slowset import SLOW_HIGH, SLOW_LOW, height_band, slow_trajectories


def _end_height(part: dict, h: float) -> float:
    if part["kind"] == "cubic":
        assert part["from"] == pytest.approx(h)
        return part["to"]
    if part["kind"] == "sine":
        # starts at rest at its top, the current height; reaches down to h - 2 amplitude
        assert part["phase"] == pytest.approx(np.pi / 2)
        assert part["h0"] + part["amplitude"] == pytest.approx(h)
        assert SLOW_LOW - 1e-12 <= h - 2 * part["amplitude"]
        # whole periods: ends where it started
        assert part["duration"] * part["frequency"] == pytest.approx(
            round(part["duration"] * part["frequency"]))
        return h
    assert part["h"] == pytest.approx(h)
    return h


def test_slow_runs_are_continuous_deterministic_and_in_range() -> None:
    runs = slow_trajectories(5, 15.0, seed=3)
    assert runs == slow_trajectories(5, 15.0, seed=3)
    assert runs != slow_trajectories(5, 15.0, seed=4)
    for run in runs:
        parts = run["parts"]
        assert parts[0]["kind"] == "hold"
        h = parts[0]["h"]
        assert SLOW_LOW <= h <= SLOW_HIGH
        for p in parts[1:]:
            h = _end_height(p, h)
            assert SLOW_LOW <= h <= SLOW_HIGH


def test_slow_runs_stay_inside_a_robots_reach() -> None:
    # the built-in robots reach 0.080..0.46 m: their band (and so their runs) is unchanged
    assert height_band((0.0799, 0.46)) == (SLOW_LOW, SLOW_HIGH)
    assert slow_trajectories(3, 10.0, seed=3, reach=(0.0799, 0.46)) == slow_trajectories(
        3, 10.0, seed=3)
    # a robot with shorter reach: every commanded height inside it, margin kept
    reach = (0.124, 0.30)
    low, high = height_band(reach)
    assert low == pytest.approx(0.126) and high == pytest.approx(0.298)
    for run in slow_trajectories(6, 15.0, seed=5, reach=reach):
        h = run["parts"][0]["h"]
        for p in run["parts"][1:]:
            if p["kind"] == "sine":
                assert h - 2 * p["amplitude"] >= low - 1e-12
            h = p["to"] if p["kind"] == "cubic" else h
            assert low <= h <= high
    with pytest.raises(ValueError, match="no band"):
        height_band((0.2, 0.21))


def test_slow_run_simulates_without_flight() -> None:
    grf_rs = pytest.importorskip("grf_rs")
    robot = grf_rs.Robot.load("authors")
    cols = grf_rs.simulate(robot, slow_trajectories(1, 6.0, seed=1), seed=1)
    assert np.all(cols["contact"] > 0.5)
    assert np.max(np.abs(cols["dq1"])) < 3.0 and np.max(np.abs(cols["dq2"])) < 6.0


def hopping_log(path: Path, runs: int = 6, n: int = 1500) -> Path:
    """A log with a contact column: every run has a 100-row flight phase (GRF 0)."""
    rng = np.random.default_rng(2)
    out = ["t,q1,q2,dq1,dq2,tau1,tau2,grf,contact,run"]
    for r in range(runs):
        t = np.arange(n) / 1000.0
        f = rng.uniform(0.5, 2.0)
        q1 = 0.5 + 0.3 * np.sin(2 * np.pi * f * t)
        q2 = -1.0 + 0.4 * np.sin(2 * np.pi * f * t + 1.0)
        dq1, dq2 = np.gradient(q1, t), np.gradient(q2, t)
        tau1, tau2 = np.sin(3 * t + r), np.cos(2 * t)
        contact = np.ones(n)
        contact[700:800] = 0.0
        grf = np.where(contact > 0.5, 20 + 5 * tau1 - 3 * tau2, 0.0)
        for row in zip(t, q1, q2, dq1, dq2, tau1, tau2, grf, contact, strict=True):
            out.append(",".join(f"{v:.6f}" for v in row) + f",{r}")
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.mark.parametrize(("mode", "dropped"), [("stance", 200), ("no-landing", 100)])
def test_train_on_selects_rows_and_reports_parts(tmp_path: Path, mode: str,
                                                 dropped: int) -> None:
    log = hopping_log(tmp_path / "hop.csv")
    out = tmp_path / mode
    rc = cli.main(["train-stage1", "--data", str(log), "--out", str(out), "--epochs", "2",
                   "--batch", "256", "--fixed-batch", "--layers", "3", "--nodes", "8",
                   "--train-on", mode, "--json"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["train_on"] == mode
    # 5 training runs of 1460 feature rows, each losing its flight (100) and/or landing rows
    assert m["train_rows"] == 5 * (1460 - dropped)
    # scores still cover every held-out row, split into the two parts
    assert m["val"]["n"] == 1460
    assert m["val_settled_stance"]["n"] == 1460 - 200
    assert m["val_flight_landing"]["n"] == 200
    # the authors' collector keeps each run up to its first flight row (700; features from 40)
    assert m["val_collector_rows"]["n"] == 700 - 40


def test_split_keeps_training_only_runs_out_of_the_held_out_choice() -> None:
    from grf_train.commands.train_stage1 import split

    runs = np.repeat(np.arange(12), 50)
    tr0, va0, _ = split(runs, 0.25, 3)
    extra = np.concatenate([runs, np.repeat(np.arange(12, 16), 50)])
    only = extra >= 12
    tr, va, how = split(extra, 0.25, 3, only)
    # the same held-out runs as without the coverage runs, which all train
    assert np.array_equal(va, va0)
    assert np.array_equal(np.sort(tr), np.sort(np.concatenate([tr0, np.flatnonzero(only)])))
    assert "4 coverage runs in training only" in how
    # without the mask they join the choice (and change it)
    _, va_pool, _ = split(extra, 0.25, 3)
    assert not np.array_equal(va_pool, va0)


def test_coverage_runs_train_without_changing_the_held_out_runs(tmp_path: Path) -> None:
    pytest.importorskip("grf_rs")
    log = tmp_path / "sim.csv"
    assert cli.main(["simulate", "--robot", "authors", "--trajectory", "sine-grid", "--samples",
                     "8000", "--seed", "5", "--out", str(log), "--no-progress"]) == 0
    metrics = {}
    for runs in ("0", "2"):
        out = tmp_path / f"cov{runs}"
        assert cli.main(["train-stage1", "--data", str(log), "--out", str(out), "--quick",
                         "--epochs", "1", "--coverage-runs", runs, "--slow-seconds", "3",
                         "--json"]) == 0
        metrics[runs] = json.loads((out / "metrics.json").read_text())
    without, cov = metrics["0"], metrics["2"]
    assert len(cov["data"]) == len(without["data"]) + 1
    assert cov["data"][-1]["source"].startswith("coverage set (training only): 2 slow runs")
    assert "2 coverage runs in training only" in cov["split"]
    assert cov["val"]["n"] == without["val"]["n"]  # the same held-out rows
    assert cov["train_rows"] > without["train_rows"]


def test_rows_on_the_friction_cone_are_scored_and_attributed_apart(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The authors' leg in a deep crouch presses its foot sideways with twice the normal force,
    # its friction coefficient: the first two slow runs of seed 2000 have such rows.
    grf_rs = pytest.importorskip("grf_rs")
    from grf_train import weights
    from grf_train.commands.train_stage1 import slow_log
    from grf_train.rows import on_friction_cone

    cols = slow_log("authors", 2, 5.0, 2000)  # what train-stage1 --seed 0 --slow-runs 2 simulates
    on_cone = on_friction_cone(cols, "authors")
    assert on_cone.sum() > 100 and set(np.unique(cols["run"][on_cone])) == {0.0, 1.0}
    log = tmp_path / "slow.csv"
    grf_rs.write_log(str(log), cols)
    out = tmp_path / "s1"
    assert cli.main(["train-stage1", "--slow-runs", "2", "--slow-seconds", "5", "--seed", "0",
                     "--out", str(out), "--epochs", "1", "--layers", "3", "--nodes", "8",
                     "--robot", "authors", "--json"]) == 0
    (held,) = json.loads((out / "metrics.json").read_text())["val_runs"]
    assert held["cone_rows"] == int(on_cone[cols["run"] == held["source_run"]][40:].sum())
    assert 0.0 < held["cone_share"] <= 1.0
    model = weights.save_model(tmp_path / "m.safetensors", stage1=weights.Mlp([14, 8, 1]))
    capsys.readouterr()
    argv = ["evaluate", "--model", str(model), "--data", str(log), "--stage1-only", "--json"]
    assert cli.main([*argv, "--robot", "authors"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # scored: every row after its run's first 40 ms of history
    assert res["cone_rows"] == sum(int(on_cone[cols["run"] == r][40:].sum()) for r in (0, 1))
    assert 0 < res["friction_cone"]["n"] <= res["cone_rows"]
    assert cli.main(argv) == 0  # without the robot file there is no cone to measure against
    assert "cone_rows" not in json.loads(capsys.readouterr().out.strip().splitlines()[-1])
