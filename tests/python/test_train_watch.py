"""``train-stage1 --watch``: the network scored on extra logs after every epoch, and the training
time to reach the target on them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from grf_train.cli import main


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("watch")
    sim, cubic = d / "sim.csv", d / "cubic.csv"
    assert main(["simulate", "--robot", "authors", "--trajectory", "sine-grid", "--samples",
                 "8000", "--seed", "5", "--out", str(sim), "--no-progress"]) == 0
    assert main(["simulate", "--robot", "authors", "--trajectory", "cubic", "--samples", "3000",
                 "--seed", "6", "--out", str(cubic), "--no-progress"]) == 0
    return sim, cubic


def _train(sim: Path, out: Path, *extra: str) -> dict:
    assert main(["train-stage1", "--data", str(sim), "--out", str(out), "--quick", "--coverage-runs", "0", "--epochs",
                 "3", "--json", *extra]) == 0
    return json.loads((out / "metrics.json").read_text())["watch"]


def test_watch_scores_every_epoch_and_reports_the_time_to_target(
        logs: tuple[Path, Path], tmp_path: Path) -> None:
    sim, cubic = logs
    w = _train(sim, tmp_path / "a", "--watch", str(cubic), "--watch-target", "1e6")
    assert [r["epoch"] for r in w["epochs"]] == [0, 1, 2]
    assert all(r["cubic"] > 0 for r in w["epochs"])
    # elapsed training time at each epoch's end: never goes back (no claim on how fast)
    assert all(b["seconds"] >= a["seconds"] >= 0 for a, b in zip(w["epochs"], w["epochs"][1:],
                                                                strict=False))
    c = w["logs"]["cubic"]
    assert c["rows"] > 2000 and c["last_rmse"] == w["epochs"][-1]["cubic"]
    # Any RMSE is below 1e6 N: reached after the first epoch, at that epoch's time.
    assert c["first_epoch_below"] == 0 and c["seconds_to_target"] == w["epochs"][0]["seconds"]
    assert c["stays_below_from_epoch"] == 0
    # The same run's scores, a target no 3-epoch network reaches.
    never = _train(sim, tmp_path / "b", "--watch", str(cubic), "--watch-target", "1e-9")
    assert never["logs"]["cubic"]["seconds_to_target"] is None
    assert never["logs"]["cubic"]["first_epoch_below"] is None
    assert never["logs"]["cubic"]["stays_below_from_epoch"] is None


def test_the_epoch_from_which_a_log_stays_below_the_target() -> None:
    from grf_train.watch import Watch

    w = Watch([], lambda v: v, None, 0.01)
    w.logs["cubic"] = (np.zeros((5, 14)), np.zeros(5), np.zeros(5))
    w.epochs = [{"epoch": k, "cubic": r} for k, r in enumerate([0.02, 0.008, 0.012, 0.009, 0.007])]
    c = w.summary([{"epoch": k, "seconds": 10.0 * (k + 1)} for k in range(5)])["logs"]["cubic"]
    assert (c["first_epoch_below"], c["seconds_to_target"]) == (1, 20.0)
    assert (c["stays_below_from_epoch"], c["seconds_to_stay_below"]) == (3, 40.0)
    assert c["best_rmse"] == 0.007 and c["last_rmse"] == 0.007


def test_a_bad_watched_log_is_refused_before_training(logs: tuple[Path, Path],
                                                      tmp_path: Path) -> None:
    sim, _ = logs
    bad = tmp_path / "bad.csv"
    bad.write_text("t,q1\n0,1\n")
    out = tmp_path / "out"
    assert main(["train-stage1", "--data", str(sim), "--out", str(out), "--quick", "--coverage-runs", "0",
                 "--watch", str(bad)]) != 0
    assert not (out / "stage1.safetensors").exists()
    assert main(["train-stage1", "--data", str(sim), "--out", str(out), "--quick", "--coverage-runs", "0",
                 "--watch", str(sim), "--watch-target", "0"]) != 0


def test_the_held_out_collector_rows_are_always_watched(logs: tuple[Path, Path],
                                                        tmp_path: Path) -> None:
    from grf_train.commands.train_stage1 import HELDOUT_WATCH

    sim, _ = logs
    out = tmp_path / "h"
    assert main(["train-stage1", "--data", str(sim), "--out", str(out), "--quick", "--coverage-runs", "0", "--epochs",
                 "3", "--json"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    h = m["watch"]["logs"][HELDOUT_WATCH]
    assert h["rows"] == m["val_collector_rows"]["n"] > 0
    # The kept network is the best-validation epoch's: its watched score is the final one.
    best = m["history"]["best_epoch"]
    rec = next(r for r in m["watch"]["epochs"] if r["epoch"] == best)
    assert rec[HELDOUT_WATCH] == pytest.approx(m["val_collector_rows"]["rmse"], rel=1e-4)
