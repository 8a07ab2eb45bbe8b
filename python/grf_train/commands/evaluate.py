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
)
from grf_train.metrics import fmt, scores
from grf_train.plots import estimate_vs_measured
from grf_train.rows import (
    away_from_stops,
    collector_rows,
    on_friction_cone,
    stance_rows,
    warm_rows,
)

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
