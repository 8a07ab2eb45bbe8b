"""Row classes used for scoring and training: settled stance and rows at a joint stop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from grf_train.rows import (
    STOP_AFTER_MS,
    STOP_BEFORE_MS,
    away_from_stops,
    collector_rows,
    on_friction_cone,
    settled_stance,
)

pytest.importorskip("grf_rs")


def test_rows_at_the_knee_stop_are_left_out_with_their_margins() -> None:
    n = 1000
    cols = {"q1": np.full(n, 1.0), "q2": np.full(n, -2.0)}
    cols["q2"][500:510] = -2.79  # the authors' knee stop is at -160 deg = -2.7925 rad
    away = away_from_stops(cols, "authors")
    out = np.flatnonzero(~away)
    assert out[0] == 500 - STOP_BEFORE_MS
    assert out[-1] == 509 + STOP_AFTER_MS
    assert len(out) == 10 + STOP_BEFORE_MS + STOP_AFTER_MS
    # A knee bent as far, but on a robot file without that stop, is not at a stop.
    cols["q2"][500:510] = -2.5
    assert away_from_stops(cols, "authors").all()


def test_a_foot_force_on_the_edge_of_the_friction_cone_is_found() -> None:
    n = 6
    # The authors' robot file: foot_friction 2.0. Rows: inside the cone, on its edge (both
    # signs), just inside the 0.99 line, in flight, and a zero normal force.
    cols = {"t": np.arange(n) * 1e-3, "contact": np.array([1, 1, 1, 1, 0, 1.0]),
            "grf": np.array([20.0, 20.0, 20.0, 20.0, 20.0, 0.0]),
            "grf_x": np.array([30.0, 40.0, -40.0, 39.5, 40.0, 1.0])}
    assert on_friction_cone(cols, "authors").tolist() == [False, True, True, False, False, False]
    # A load cell logs no horizontal force: no row is called on the cone.
    del cols["grf_x"]
    assert not on_friction_cone(cols, "authors").any()


def test_settled_stance_waits_after_landing() -> None:
    contact = np.ones(400)
    contact[100:150] = 0
    s = settled_stance(contact, after_ms=100)
    assert not s[100:250].any() and s[250:].all() and s[:100].all()


def test_zero_weight_rows_do_not_move_the_fit() -> None:
    import torch
    from grf_train.models import MLP
    from grf_train.training import TrainConfig, fit, predict

    g = torch.Generator().manual_seed(0)
    x = torch.rand(2000, 3, generator=g)
    y = x.sum(dim=1)
    bad = torch.arange(2000) % 10 == 0
    y_corrupt = torch.where(bad, torch.full_like(y, 1e4), y)
    cfg = TrainConfig(epochs=30, lr=1e-2, batch=100, adaptive=False)
    scores = {}
    for name, w in (("weighted", (~bad).float()), ("plain", None)):
        torch.manual_seed(0)
        m = MLP(3, [16, 16], "swish")
        m.set_normalisation(x[~bad], y[~bad])
        fit(m, x, y_corrupt, None, None, cfg, progress=False, w_train=w)
        err = predict(m, x[~bad]) - y[~bad].double().numpy()
        scores[name] = float(np.sqrt(np.mean(err ** 2)))
    assert scores["weighted"] < 0.05  # the corrupted rows had no say
    assert scores["plain"] > 10 * scores["weighted"]
    with pytest.raises(ValueError, match="w_train"):
        fit(MLP(3, [4], "swish"), x, y, None, None, cfg, progress=False,
            w_train=-torch.ones(2000))


def test_quick_profile_trains_on_stance_with_the_rest_down_weighted() -> None:
    import argparse

    from grf_train.commands import train_stage1 as ts

    p = argparse.ArgumentParser()
    ts.add_arguments(p)
    quick = p.parse_args(["--out", "x", "--quick"])
    ts.resolve_profile(quick)
    assert (quick.train_on, quick.others_weight) == ("stance", ts.QUICK_OTHERS_WEIGHT)
    assert quick.coverage_runs == ts.QUICK_COVERAGE_RUNS > 0
    cfg = ts.config_from_args(quick)
    assert not cfg.adaptive and cfg.schedule == "cosine" and cfg.batch == ts.QUICK_BATCH
    plain = p.parse_args(["--out", "x"])
    ts.resolve_profile(plain)
    assert (plain.train_on, plain.others_weight, plain.coverage_runs) == ("all", 0.0, 0)
    assert ts.config_from_args(plain).adaptive  # the paper's Algorithm 1 stays the default
    mine = p.parse_args(["--out", "x", "--quick", "--train-on", "all"])
    ts.resolve_profile(mine)
    assert (mine.train_on, mine.others_weight) == ("all", 0.0)
    with pytest.raises(ValueError, match="--train-on all"):
        ts.resolve_profile(p.parse_args(["--out", "x", "--others-weight", "0.1"]))
    with pytest.raises(ValueError, match="--coverage-runs -1"):
        ts.resolve_profile(p.parse_args(["--out", "x", "--coverage-runs", "-1"]))


def test_others_weight_out_of_range_is_refused_before_any_work(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from grf_train import cli

    rc = cli.main(["train-stage1", "--data", str(tmp_path / "missing.csv"), "--out",
                   str(tmp_path / "o"), "--train-on", "stance", "--others-weight", "2"])
    assert rc != 0
    assert "--others-weight 2" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_collector_rows_end_each_run_at_its_first_bad_row() -> None:
    # Four runs of 100 rows: whole; a flight at row 60; a 1.5 N m knee-torque step at row 30
    # (then a flight at 70: the earlier rule cuts); a 90 N row at 10.
    n = 400
    cols = {"t": np.arange(n) * 1e-3, "run": np.repeat(np.arange(4.0), 100),
            "grf": np.full(n, 20.0), "contact": np.ones(n), "tau2": np.full(n, 0.5)}
    cols["tau2"][:100] += 0.9 * (np.arange(100) % 2)  # a 0.9 N m zig-zag is below the bound
    cols["grf"][160:170], cols["contact"][160:170] = 0.0, 0.0
    cols["tau2"][230:] += 1.5
    cols["contact"][270:300] = 0.0
    cols["grf"][310] = 90.0
    keep, cuts = collector_rows(cols)
    assert cuts == {"whole": 1, "flight": 1, "grf": 1, "torque_step": 1}
    kept = [int(keep[a:a + 100].sum()) for a in range(0, n, 100)]
    assert kept == [100, 60, 30, 10]
    assert keep[:100].all() and keep[100:160].all() and not keep[160:200].any()


def test_by_run_finds_the_run_and_the_rows_that_hold_the_error() -> None:
    from grf_train.metrics import by_run

    runs = np.repeat([3, 8, 5], 100)
    measured = np.full(300, 20.0)
    estimate = measured + 0.001
    estimate[150:155] += 100.0  # run 8: five rows at a stop far off
    stop = np.zeros(300, dtype=bool)
    stop[148:160] = True
    estimate[20] = np.nan  # left out, as in scores()
    out = by_run(estimate, measured, runs, {"stop": stop})
    assert [r["run"] for r in out][0] == 8
    worst = out[0]
    assert worst["share"] > 0.999 and worst["stop_rows"] == 12
    assert worst["stop_share"] > 0.9999
    assert {r["run"]: r["rows"] for r in out} == {3: 99, 8: 100, 5: 100}
    assert out[1]["rmse"] == pytest.approx(0.001)
    assert sum(r["share"] for r in out) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="differ"):
        by_run(estimate, measured[:10], runs)
