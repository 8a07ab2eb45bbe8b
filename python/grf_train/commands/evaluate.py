"""``grf-train evaluate``: score a model on a dataset through the Rust engine.

``--data`` may be a measured log (both stages, or stage 1 alone with ``--stage1-only``), the
authors' 15-column RaiSim CSV (stage 1 on ready-made feature rows) or the paper's 2-column
Sim2Real CSV, headerless or headed ``stage1,grf`` / ``estimate,grf`` (then ``--model`` holds
a bridge, fed with the CSV's stage-1 column; with
``--stage1-only`` that column itself is scored, on the rows the bridge scores). Prints RMSE,
MSE, R^2, max error and n (``--json``: one JSON object), optionally a PNG of estimate vs
measured over time. Rows before the estimator's histories are full are not scored, nor (with
``--from-row N``) rows before N, through which the estimator still runs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from grf_train import engine
from grf_train.data import (
    DataError,
    check_history,
    detect_kind,
    read_log,
    read_raisim,
    read_sim2real,
    run_ids,
    run_segments,
)
from grf_train.metrics import fmt, scores
from grf_train.plots import estimate_vs_measured

NAME = "evaluate"
HELP = "score a model on a log, the RaiSim CSV or the Sim2Real CSV: RMSE, R^2, plot"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line options."""
    parser.add_argument("--model", required=True, help="weights file (grf-mlp/1 safetensors)")
    parser.add_argument("--data", required=True,
                        help="measured log, RaiSim 15-column CSV or Sim2Real 2-column CSV "
                        "(headerless, or headed stage1,grf / estimate,grf)")
    parser.add_argument("--stage1-only", action="store_true",
                        help="score stage 1 even when the model holds a bridge (on a Sim2Real "
                        "CSV: its own stage-1 column, on the rows the bridge is scored on)")
    parser.add_argument("--plot", help="write a PNG of estimate vs measured over time here")
    parser.add_argument("--title", help="plot title")
    parser.add_argument("--robot",
                        help="the log's robot (default, authors or a file): rows at its joint "
                        "stops are scored with flight/landing, not settled stance; settled rows "
                        "with the foot force on its friction cone's edge (a simulated log's "
                        "grf_x) are also scored apart, as friction_cone in --json")
    parser.add_argument("--from-row", type=int, default=0, metavar="N",
                        help="score only data rows N.. (0-based; e.g. a session's later part "
                        "after a warm-up): every state (histories, the bridge's thermal drift "
                        "state) still runs from the first row")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def evaluate(model: str | Path, data: str | Path, stage1_only: bool = False,
             robot: str | None = None, from_row: int = 0
             ) -> tuple[dict, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Score ``model`` on ``data``: ``(result, time s, measured, {name: estimate})``.

    ``result`` holds ``rmse, mse, r2, max_error, bias, n`` of the main estimate (the bridged one
    when present and not ``stage1_only``), plus ``kind``, ``engine`` and per-stage scores. On a
    log with contact flags it also scores settled stance and flight/landing apart; with
    ``robot`` (a robot spec) the rows at a joint stop (:func:`away_from_stops`) go with the
    latter. ``from_row`` (0-based data row) leaves the rows before it unscored; the estimator
    still runs through them.
    """
    if not Path(model).exists():
        raise DataError(model, "no such model file")
    if from_row < 0:
        raise ValueError(f"--from-row {from_row}: a data row, 0 or more")
    kind = detect_kind(data)
    result: dict = {"model": str(model), "data": str(data), "kind": kind}
    if kind == "raisim":
        feats, grf = read_raisim(data)
        est, eng = engine.stage1_rows(model, feats)
        keep = scored_from(data, len(grf), from_row)
        s = scores(est[keep], grf[keep])
        result.update(s)
        result.update({"stage": "stage1", "engine": eng, "stage1": s})
        return result, np.arange(len(grf))[keep] / 1000.0, grf[keep], {"stage 1": est[keep]}
    if kind == "sim2real":
        x, y = read_sim2real(data)
        b, valid, eng = engine.bridge_series(model, x)
        from grf_train import weights

        spec = weights.load_model(model)["bridge_features"] or weights.BRIDGE_FEATURES
        check_history(data, len(x), int(spec["count"]), int(spec["interval_ms"]))
        valid = valid & scored_from(data, len(x), from_row)
        s, s1 = scores(b[valid], y[valid]), scores(x[valid], y[valid])
        result.update(s1 if stage1_only else s)  # stage 1 alone: the CSV's own column
        result.update({"stage": "stage1" if stage1_only else "bridge",
                       "engine": "the CSV's column" if stage1_only else eng,
                       "bridge": s, "stage1": s1})
        t = np.arange(len(y))[valid] / 1000.0
        return result, t, y[valid], {"stage 1 (given)": x[valid], "bridge": b[valid]}
    cols = read_log(data, period=model_period(model))
    out, eng = engine.estimate_log(model, data, cols)
    valid = np.asarray(out["valid"], dtype=bool) & warm_rows(model, cols)
    valid &= scored_from(data, len(valid), from_row)
    if not valid.any():
        raise DataError(data, "too few rows for the estimator's history: no valid estimate",
                        row=len(valid))
    grf = cols["grf"]
    s1 = np.asarray(out["stage1"], dtype=np.float64)
    br = np.asarray(out["bridged"], dtype=np.float64)
    has_bridge = bool(np.isfinite(br[valid]).any())
    s_1 = scores(s1[valid], grf[valid])
    result.update({"engine": eng, "stage1": s_1})
    estimates = {"stage 1": s1[valid]}
    if has_bridge:
        result["bridge"] = scores(br[valid], grf[valid])
        estimates["both stages"] = br[valid]
    if "contact" in cols:
        settled = stance_rows(cols, robot)[valid]
        cone = np.zeros(int(valid.sum()), dtype=bool)
        if robot is not None:
            result["stop_rows"] = int((~away_from_stops(cols, robot)[valid]).sum())
            cone = on_friction_cone(cols, robot)[valid]
            result["cone_rows"] = int(cone.sum())
        est = br[valid] if has_bridge and not stage1_only else s1[valid]
        result["settled_stance"] = scores(est[settled], grf[valid][settled])
        if (~settled).any():
            result["flight_landing"] = scores(est[~settled], grf[valid][~settled])
        if (settled & cone).any():
            result["friction_cone"] = scores(est[settled & cone], grf[valid][settled & cone])
        kept, cuts = collector_rows(cols)
        kept = kept[valid]
        if kept.any():
            result["collector_rows"] = {**scores(est[kept], grf[valid][kept]), "runs_cut": cuts}
    main = "stage1" if stage1_only or not has_bridge else "bridge"
    result.update(result[main])
    result["stage"] = main
    return result, cols["t"][valid], grf[valid], estimates


def scored_from(data: str | Path, n_rows: int, from_row: int) -> np.ndarray:
    """Rows ``from_row..`` of ``n_rows`` (0-based data rows); a DataError when none is left."""
    if from_row >= n_rows:
        raise DataError(data, f"--from-row {from_row}: the data has {n_rows} rows, so none "
                        "would be scored", row=n_rows)
    return np.arange(n_rows) >= from_row


def model_period(model: str | Path) -> float:
    """The control period the model's features were built at, s (a log's ``t`` must step by it)."""
    from grf_train import weights

    meta = weights.read_metadata(model)
    spec = json.loads(meta.get("stage1.features") or meta.get("bridge.features") or "{}")
    return int(spec.get("period_ms", 1)) / 1000.0


def clear_of(events: np.ndarray, back: int, ahead: int = 0) -> np.ndarray:
    """Rows with no event from ``back`` rows before to ``ahead`` rows after them (inclusive)."""
    c = np.concatenate([[0], np.cumsum(events)])
    idx = np.arange(len(events))
    return (c[np.minimum(idx + ahead + 1, len(events))] - c[np.maximum(idx - back, 0)]) == 0


def settled_stance(contact: np.ndarray, after_ms: int = 100) -> np.ndarray:
    """Rows in contact with no flight in the previous ``after_ms`` rows (1 kHz): excludes
    flight phases and the landing impacts, which the 20 ms feature lags cannot resolve."""
    return clear_of(np.asarray(contact) < 0.5, after_ms)


#: A joint within this much of a limit of the robot file is at its stop, rad.
STOP_MARGIN_RAD = 0.02
#: Rows left out before and after a stop contact, ms (the feature lags and the impact's ringing).
STOP_BEFORE_MS, STOP_AFTER_MS = 5, 40


def at_stops(cols: dict[str, np.ndarray], robot_spec: str) -> np.ndarray:
    """Rows with a joint at its stop: within ``STOP_MARGIN_RAD`` of a joint limit of
    ``robot_spec``."""
    from grf_train.closeloop.robot import load_params

    p = load_params(robot_spec)
    at = np.zeros(len(cols["q1"]), dtype=bool)
    for q, (lo, hi) in (("q1", p.hip_limits), ("q2", p.knee_limits)):
        at |= (cols[q] <= lo + STOP_MARGIN_RAD) | (cols[q] >= hi - STOP_MARGIN_RAD)
    return at


def away_from_stops(cols: dict[str, np.ndarray], robot_spec: str) -> np.ndarray:
    """Rows with no joint at its stop (:func:`at_stops`) from ``STOP_BEFORE_MS`` ahead to
    ``STOP_AFTER_MS`` back (1 kHz rows).

    A stop's reaction torque is never in the logged motor torques, so no estimator that reads
    them can know the GRF there (on the authors' robot a crouch onto the knee stop makes
    100-300 N spikes); these rows are scored apart, like landings."""
    return clear_of(at_stops(cols, robot_spec), STOP_AFTER_MS, STOP_BEFORE_MS)


#: A row in contact is on the friction cone when its horizontal foot force reaches this fraction
#: of the cone's edge: ``|grf_x| >= CONE_FRACTION * mu * grf``.
CONE_FRACTION = 0.99


def on_friction_cone(cols: dict[str, np.ndarray], robot_spec: str) -> np.ndarray:
    """Rows in contact whose foot force lies on the edge of the friction cone of
    ``robot_spec`` (``foot_friction``, see :data:`CONE_FRACTION`): the foot slides, or rests
    where it stopped sliding, so the horizontal force is friction's bound and not what the
    joint torques alone would set (on the authors' robot, in a deep crouch, the joint PD
    presses the foot sideways with twice the normal force, its friction coefficient). All
    False without a ``grf_x`` column (the simulator logs it; a load cell does not)."""
    from grf_train.closeloop.robot import load_params

    n = len(cols["t"])
    if "grf_x" not in cols or "contact" not in cols:
        return np.zeros(n, dtype=bool)
    mu = load_params(robot_spec).foot_friction
    fz = cols["grf"]
    return (cols["contact"] > 0.5) & (fz > 0) & \
        (np.abs(cols["grf_x"]) >= CONE_FRACTION * mu * fz)


def stance_rows(cols: dict[str, np.ndarray], robot_spec: str | None,
                away: np.ndarray | None = None) -> np.ndarray:
    """The rows scored (and trained on) as settled stance: :func:`settled_stance`, and with a
    robot spec also :func:`away_from_stops` (or ``away``, that mask computed already)."""
    rows = settled_stance(cols["contact"])
    if robot_spec is None:
        return rows
    return rows & (away if away is not None else away_from_stops(cols, robot_spec))


#: The authors' RaiSim data collector (``collectData`` in their Estimation-GRF code) ends a run
#: at its first row with zero GRF (flight), a GRF above this ("RaiSim error 1"), N ...
COLLECTOR_MAX_GRF = 80.0
#: ... or a knee-torque step from the previous tick above this ("RaiSim error 2"), N m.
COLLECTOR_MAX_TORQUE_STEP = 1.0


def collector_rows(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, int]]:
    """The rows the authors' data collector would have kept: each run up to its first row in
    flight (``contact`` 0 or GRF <= 0), with a GRF above ``COLLECTOR_MAX_GRF`` or a knee-torque
    step above ``COLLECTOR_MAX_TORQUE_STEP``. Returns the row mask and how many runs each rule
    cut (``flight``, ``grf``, ``torque_step``; ``whole`` for runs kept to their end).

    Their training and validation rows were collected this way, so none of them holds a
    flight, a landing or the knee's tick-by-tick torque chatter."""
    grf = cols["grf"]
    flight = grf <= 0
    if "contact" in cols:
        flight |= cols["contact"] < 0.5
    keep = np.zeros(len(grf), dtype=bool)
    cuts = {"whole": 0, "flight": 0, "grf": 0, "torque_step": 0}
    for a, b in run_segments(run_ids(cols)):
        tau2 = cols["tau2"][a:b]
        step = np.abs(np.diff(tau2, prepend=tau2[0]))
        rules = (("flight", flight[a:b]), ("grf", grf[a:b] > COLLECTOR_MAX_GRF),
                 ("torque_step", step > COLLECTOR_MAX_TORQUE_STEP))
        first = {name: int(np.argmax(bad)) for name, bad in rules if bad.any()}
        if not first:
            keep[a:b] = True
            cuts["whole"] += 1
            continue
        name = min(first, key=first.__getitem__)
        keep[a:a + first[name]] = True
        cuts[name] += 1
    return keep, cuts


def warm_rows(model: str | Path, cols: dict[str, np.ndarray]) -> np.ndarray:
    """Rows whose estimator histories hold only samples of their own run (one log may hold
    several runs back to back; the estimator runs straight through them)."""
    from grf_train import weights

    loaded = weights.load_model(model)
    spec1 = loaded["stage1_features"] or weights.STAGE1_FEATURES
    need = max(int(v) for v in spec1["lags_ms"]) // int(spec1.get("period_ms", 1))
    if loaded["bridge"] is not None:
        spec = loaded["bridge_features"] or weights.BRIDGE_FEATURES
        need += (int(spec["count"]) - 1) * int(spec["interval_ms"]) // int(spec.get("period_ms", 1))
    runs = run_ids(cols)
    start = np.zeros(len(runs), dtype=np.int64)
    for a, b in run_segments(runs):
        start[a:b] = a
    return np.arange(len(runs)) - start >= need


def run(args: argparse.Namespace) -> int:
    """Evaluate and print."""
    result, t, measured, estimates = evaluate(args.model, args.data, args.stage1_only, args.robot,
                                              args.from_row)
    result["from_row"] = args.from_row
    if args.stage1_only:
        estimates = {k: v for k, v in estimates.items() if k.startswith("stage 1")}
    if args.plot:
        title = args.title or (f"{Path(args.model).name} on {Path(args.data).name}: "
                               f"RMSE {result['rmse']:.4g} N, R^2 {result['r2']:.4f}")
        result["plot"] = estimate_vs_measured(args.plot, t, measured, estimates, title)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['stage']} ({result['engine']}) on {args.data}: {fmt(result)}")
        if result.get("plot"):
            print(f"plot: {result['plot']}")
    return 0
