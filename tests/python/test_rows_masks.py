"""The row masks of ``grf_train.rows`` at their edges: window bounds, strict and inclusive
thresholds, both joint limits, runs back to back. Fast (no training): these guard the file
under mutation testing (``scripts/mutants``)."""

from __future__ import annotations

import sys
import types

import grf_train
import numpy as np
import pytest
from grf_train import rows
from grf_train.closeloop.robot import RobotParams, load_params
from grf_train.rows import (
    COLLECTOR_MAX_GRF,
    COLLECTOR_MAX_TORQUE_STEP,
    CONE_FRACTION,
    STOP_MARGIN_RAD,
    at_stops,
    clear_of,
    collector_rows,
    on_friction_cone,
    settled_stance,
    stance_rows,
    warm_rows,
)

pytest.importorskip("grf_rs")


def test_clear_of_counts_back_and_ahead_inclusively() -> None:
    events = np.zeros(12, dtype=bool)
    events[5] = True
    # back 2: rows 5, 6, 7 see the event; ahead 1: row 4 too.
    assert np.flatnonzero(~clear_of(events, 2)).tolist() == [5, 6, 7]
    assert np.flatnonzero(~clear_of(events, 2, 1)).tolist() == [4, 5, 6, 7]
    assert np.flatnonzero(~clear_of(events, 0)).tolist() == [5]
    # At the ends the windows are cut, not wrapped.
    first, last = np.zeros(6, dtype=bool), np.zeros(6, dtype=bool)
    first[0], last[5] = True, True
    assert np.flatnonzero(~clear_of(first, 2, 3)).tolist() == [0, 1, 2]
    assert np.flatnonzero(~clear_of(last, 2, 3)).tolist() == [2, 3, 4, 5]
    assert clear_of(np.zeros(4, dtype=bool), 10, 10).all()


def test_settled_stance_needs_contact_above_one_half() -> None:
    contact = np.array([1.0, 0.5, 0.49, 1.0, 1.0, 1.0])
    assert settled_stance(contact, after_ms=1).tolist() == [True, True, False, False, True, True]
    assert settled_stance(contact, after_ms=0).tolist() == [True, True, False, True, True, True]
    # By default a landing is settled 100 rows (ms) after the last flight row.
    landing = np.ones(300)
    landing[50:60] = 0.0
    assert np.flatnonzero(~settled_stance(landing)).tolist() == list(range(50, 160))


def test_both_limits_of_both_joints_are_stops() -> None:
    p = rows_params()
    (h_lo, h_hi), (k_lo, k_hi) = p.hip_limits, p.knee_limits
    mid_h, mid_k = 0.5 * (h_lo + h_hi), 0.5 * (k_lo + k_hi)
    inside = STOP_MARGIN_RAD * 1.01
    q1 = [mid_h, h_lo + STOP_MARGIN_RAD, h_hi - STOP_MARGIN_RAD, h_lo + inside, h_hi - inside,
          mid_h, mid_h, mid_h, mid_h, h_hi + 0.1, h_lo - 0.1, mid_h, mid_h]
    q2 = [mid_k, mid_k, mid_k, mid_k, mid_k, k_lo + STOP_MARGIN_RAD, k_hi - STOP_MARGIN_RAD,
          k_lo + inside, k_hi - inside, mid_k, mid_k, k_hi, k_lo]
    cols = {"q1": np.array(q1), "q2": np.array(q2)}
    assert at_stops(cols, "authors").tolist() == [False, True, True, False, False, True, True,
                                                  False, False, True, True, True, True]


def test_a_stop_leaves_out_5_rows_before_and_40_after() -> None:
    p = rows_params()
    n = 200
    cols = {"q1": np.full(n, 0.5 * sum(p.hip_limits)), "q2": np.full(n, 0.5 * sum(p.knee_limits))}
    cols["q1"][100:103] = p.hip_limits[1]
    out = np.flatnonzero(~rows.away_from_stops(cols, "authors"))
    assert out.tolist() == list(range(95, 143))


def test_stance_rows_combine_settled_stance_and_the_stops() -> None:
    p = rows_params()
    n = 300
    cols = {"t": np.arange(n) * 1e-3, "contact": np.ones(n),
            "q1": np.full(n, 0.5 * sum(p.hip_limits)), "q2": np.full(n, 0.5 * sum(p.knee_limits))}
    cols["q2"][200] = p.knee_limits[0]
    assert stance_rows(cols, None).all()
    with_robot = stance_rows(cols, "authors")
    assert not with_robot[200] and with_robot[:150].all() and with_robot[250:].all()
    # A mask computed already is used as it is.
    away = np.ones(n, dtype=bool)
    away[7] = False
    assert np.flatnonzero(~stance_rows(cols, "authors", away)).tolist() == [7]


def test_the_friction_cone_needs_contact_a_normal_force_and_the_edge() -> None:
    mu = rows_params().foot_friction
    edge = CONE_FRACTION * mu * 10.0
    cols = {"t": np.arange(7) * 1e-3, "contact": np.array([1.0, 0.5, 1.0, 1.0, 1.0, 1.0, 1.0]),
            "grf": np.array([10.0, 10.0, 10.0, -10.0, 10.0, 0.5, 0.0]),
            "grf_x": np.array([edge, edge, -edge, -edge, edge * 0.999,
                               CONE_FRACTION * mu * 0.5, 0.0])}
    cone = on_friction_cone(cols, "authors")
    assert cone.dtype == bool  # a mask, not row numbers or counts
    assert cone.tolist() == [True, False, True, False, False, True, False]
    del cols["contact"]
    assert not on_friction_cone(cols, "authors").any()


def test_the_collector_keeps_its_thresholds_and_cuts_at_the_first_rule() -> None:
    n = 40
    cols = {"t": np.arange(n) * 1e-3, "run": np.repeat(np.arange(4.0), 10),
            "grf": np.full(n, 20.0), "tau2": np.zeros(n)}
    assert (COLLECTOR_MAX_GRF, COLLECTOR_MAX_TORQUE_STEP) == (80.0, 1.0)  # the authors' rules
    cols["grf"][3] = 80.0  # on the bound: kept
    cols["tau2"][5:10] = COLLECTOR_MAX_TORQUE_STEP  # a step of exactly the bound: kept
    cols["grf"][14] = 0.0  # no contact column: zero GRF alone is flight
    cols["grf"][26] = 80.5
    cols["tau2"][28:30] = COLLECTOR_MAX_TORQUE_STEP + 0.01  # a later rule does not cut first
    cols["tau2"][30:] = 5.0  # a run's first row is no step, whatever the previous run held
    cols["tau2"][37:] = 5.0 + COLLECTOR_MAX_TORQUE_STEP + 0.01
    keep, cuts = collector_rows(cols)
    kept = [int(keep[a:a + 10].sum()) for a in range(0, n, 10)]
    assert kept == [10, 4, 6, 7]
    assert cuts == {"whole": 1, "flight": 1, "grf": 1, "torque_step": 1}
    assert keep[30:37].all() and not keep[37:].any()
    # Flight is contact below one half, or a GRF of zero or below (a little above is stance).
    runs = np.repeat(np.arange(5.0), 10)
    cols = {"t": np.arange(50) * 1e-3, "run": runs, "grf": np.full(50, 20.0),
            "tau2": np.zeros(50), "contact": np.ones(50)}
    cols["contact"][2] = 0.5
    cols["contact"][14] = 0.2
    cols["contact"][23] = 0.0
    cols["grf"][31] = -1.0
    cols["grf"][45] = 0.5
    keep, cuts = collector_rows(cols)
    assert [int(keep[a:a + 10].sum()) for a in range(0, 50, 10)] == [10, 4, 3, 1, 10]
    assert cuts == {"whole": 2, "flight": 3, "grf": 0, "torque_step": 0}
    # A run's first row has no step: the second row's 2 N m step is the first cut.
    cols = {"t": np.arange(10) * 1e-3, "grf": np.full(10, 20.0),
            "tau2": np.array([0.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, -3.0])}
    keep, cuts = collector_rows(cols)
    assert keep.tolist() == [True] + [False] * 9 and cuts["torque_step"] == 1


def test_warm_rows_wait_for_each_runs_own_history(monkeypatch: pytest.MonkeyPatch) -> None:
    # A stand-in for grf_train.weights (which imports torch, seconds per mutant under mutation
    # testing) holding only what warm_rows reads: the model loader and the default specs.
    model = {"stage1_features": {"lags_ms": [0, 10, 4], "period_ms": 2}, "bridge": None,
             "bridge_features": None}
    fake = types.SimpleNamespace(
        load_model=lambda _: model,
        STAGE1_FEATURES={"lags_ms": [0, 20, 40]},
        BRIDGE_FEATURES={"count": 20, "interval_ms": 20, "period_ms": 1})
    monkeypatch.setitem(sys.modules, "grf_train.weights", fake)
    monkeypatch.setattr(grf_train, "weights", fake, raising=False)
    cols = {"t": np.arange(100) * 1e-3, "run": np.repeat([0.0, 1.0], [60, 40])}
    # Stage 1 only: the longest lag, 10 ms at 2 ms a row, is 5 rows of history.
    assert np.flatnonzero(~warm_rows("m", cols)).tolist() == [*range(5), *range(60, 65)]
    # With a bridge: (count - 1) intervals more, 3 x 6 ms at 2 ms a row = 9 rows.
    model.update(bridge={}, bridge_features={"count": 4, "interval_ms": 6, "period_ms": 2})
    assert np.flatnonzero(~warm_rows("m", cols)).tolist() == [*range(14), *range(60, 74)]
    # Without stored feature specs the defaults apply (40 ms of lags, 19 x 20 ms of windows;
    # a spec without a period is at 1 ms a row).
    model.update(stage1_features=None, bridge_features=None)
    need = 40 + 19 * 20
    cols = {"t": np.arange(need + 3) * 1e-3}
    assert np.flatnonzero(warm_rows("m", cols)).tolist() == [need, need + 1, need + 2]
    fake.BRIDGE_FEATURES = {"count": 3, "interval_ms": 5}
    assert np.flatnonzero(~warm_rows("m", cols)).tolist() == list(range(50))
    # Rows are whole: a history of 10 ms at 3 ms a row needs 3 rows, 3 x 5 ms at 2 ms 7 rows.
    model.update(stage1_features={"lags_ms": [10], "period_ms": 3}, bridge_features=None)
    fake.BRIDGE_FEATURES = {"count": 1, "interval_ms": 5}
    assert np.flatnonzero(~warm_rows("m", cols)).tolist() == [0, 1, 2]
    model.update(stage1_features={"lags_ms": [0]},
                 bridge_features={"count": 4, "interval_ms": 5, "period_ms": 2})
    assert np.flatnonzero(~warm_rows("m", cols)).tolist() == list(range(7))


def rows_params() -> RobotParams:
    """The authors' robot file, whose limits and friction the masks read."""
    p = load_params("authors")
    assert np.isfinite(p.foot_friction) and rows.STOP_MARGIN_RAD > 0
    return p
