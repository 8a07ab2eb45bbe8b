"""``grf-train train-bridge``: the Sim2Real bridge from measured data.

Reads the paper's two-column Sim2Real CSV (stage-1 estimate, load-cell GRF; headerless, or
headed ``stage1,grf`` / ``estimate,grf``) or a measured log
(stage-1 outputs computed from it with ``--stage1 M``, or without it the log's own ``stage1``
column, the estimate ``leg-driver`` computed on the robot). Reports a contiguous split in time
(cut in a rest period: train | held-out test, the last ~22 % of the rows; ``--validation`` adds
an early-stopping part before the test part; the rows before a rest near 15 % are left out of
every part's training data, ``--drop-head``; ``--from-row N`` puts the test part at rows N..)
and a random row split, then trains the deployed bridge on all rows and writes
``DIR/bridge.safetensors``, ``DIR/metrics.json`` and ``DIR/bridge.png`` (the contiguous-split
model on its held-out part). The default recipe
carries a thermal drift correction (``--drift``, :mod:`grf_train.drift`), its state run from
the first row.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from grf_train import paper, weights
from grf_train.bridge import (
    STANCE_AUTO_FRACTION,
    BridgeRecipe,
    contiguous_cuts,
    drift_ref,
    drift_state,
    evaluate_windows,
    head_cut,
    random_split,
    stance_gate,
    train_bridge,
    windows,
)
from grf_train.commands import force_or_none
from grf_train.data import DataError, check_history, detect_kind, read_log, read_sim2real, run_ids
from grf_train.data import run_segments as runs_of
from grf_train.metrics import fmt
from grf_train.models import describe, to_format
from grf_train.plots import estimate_vs_measured
from grf_train.training import atomic_write_text

NAME = "train-bridge"
HELP = "train the Sim2Real bridge on measured data (contiguous and random splits)"

#: The paper's Sim2Real figure (20 x 20 ms, split not stated). The issue reads it as an MSE in
#: N^2; the paper's abstract calls it an RMSE in N ("The root mean squared error (RMSE) is
#: 0.9949 N"), which is an MSE of 0.990 N^2: within 1 % either way.
PAPER_MSE = paper.TABLE5[paper.TABLE5_CHOSEN]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line options."""
    d = BridgeRecipe()
    parser.add_argument("--data", required=True, help="Sim2Real 2-column CSV or a measured log")
    parser.add_argument("--stage1", help="stage-1 model (safetensors) for measured logs "
                        "(default: the log's own stage1 column, when it has one)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--count", type=int, default=d.count,
                        help=f"stage-1 samples per window (default {d.count}; the paper's 20)")
    parser.add_argument("--interval", type=int, default=d.interval_ms,
                        help=f"sample spacing, ms (default {d.interval_ms}; the paper's 20: "
                        "grf_train.bridge says why)")
    parser.add_argument("--hidden", default="8x6", help="hidden layers, e.g. 8x6 or 16,16,8")
    parser.add_argument("--activation", default=d.activation)
    parser.add_argument("--design", default=d.design, choices=["offsets", "raw"],
                        help="input design: x(t) plus offsets to it (folded on export) or raw")
    parser.add_argument("--epochs", type=int, default=d.epochs)
    parser.add_argument("--lr", type=float, default=d.lr, help="peak learning rate")
    parser.add_argument("--weight-decay", type=float, default=d.weight_decay)
    parser.add_argument("--batch", type=int, default=d.batch)
    parser.add_argument("--schedule", default=d.schedule, choices=["onecycle", "cosine",
                                                                   "constant"])
    parser.add_argument("--ensemble", type=int, default=d.ensemble,
                        help=f"seeds averaged into one block-diagonal network (default {d.ensemble}; "
                        "grf-infer runs 8 members of at most 8 units one per SIMD lane, about "
                        "as fast as 4; fewer members are noisier: grf_train.bridge says why)")
    parser.add_argument("--skip", default=d.skip, choices=["linear", "none"],
                        help="linear: learn the residual of g ~ a x(t) + b (folded on export)")
    parser.add_argument("--drop-head", type=float, default=d.drop_head,
                        help="leave out the rows before a rest near this fraction (0: none)")
    parser.add_argument("--validation", action="store_true",
                        help="hold out a contiguous validation part for early stopping")
    parser.add_argument("--drift", default=d.drift, choices=["thermal", "none"],
                        help="slow-drift correction carried in the model (default thermal: a "
                        "first-order thermal state driven by the squared stage-1 estimate, its "
                        "correction fitted with the skip line; grf_train.drift)")
    parser.add_argument("--drift-tau", type=float, default=d.drift_tau_s, metavar="S",
                        help=f"the thermal state's time constant, s (default {d.drift_tau_s:g})")
    parser.add_argument("--from-row", type=int, metavar="N",
                        help="put the contiguous test part at data rows N.. (0-based; trained "
                        "on the rows before): every state, windows and the thermal state, runs "
                        "from the first row (default: a rest near 78 %% of the rows)")
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--stance-min", type=gate_option, default=d.stance_min,
                        help="stance gate, N, 'none' or 'auto' (default: "
                        f"{STANCE_AUTO_FRACTION:g} x the training part's median stage-1 value): "
                        "the bridge answers, and is trained, only where every stage-1 value in "
                        "its window is at least this; elsewhere (flight) the two-stage estimate "
                        "is stage 1's")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes for the seeds")
    parser.add_argument("--no-random", action="store_true", help="skip the random-split report")
    parser.add_argument("--quick", action="store_true", help="few epochs, 2 seeds (tests, demo)")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")


def gate_option(text: str) -> float | str | None:
    """``--stance-min``: ``auto``, ``none`` or a finite force in N."""
    return "auto" if text.strip().lower() == "auto" else force_or_none(text)


def parse_hidden(text: str) -> tuple[int, ...]:
    """``8x6`` -> (8,)*6; ``16,16,8`` -> (16, 16, 8)."""
    try:
        if "x" in text:
            width, depth = text.split("x")
            return (int(width),) * int(depth)
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--hidden {text!r}: expected WIDTHxDEPTH or a comma list") from None


def recipe_from_args(args: argparse.Namespace) -> BridgeRecipe:
    """The recipe the options select (``--quick`` shortens it)."""
    r = BridgeRecipe(count=args.count, interval_ms=args.interval,
                     hidden=parse_hidden(args.hidden), activation=args.activation,
                     design=args.design, epochs=args.epochs, lr=args.lr,
                     weight_decay=args.weight_decay, batch=args.batch, schedule=args.schedule,
                     ensemble=args.ensemble, validation=args.validation, skip=args.skip,
                     drop_head=args.drop_head, seed=args.seed, stance_min=args.stance_min,
                     drift=args.drift, drift_tau_s=args.drift_tau)
    if args.quick:
        r.epochs = min(r.epochs, 6)
        r.ensemble = min(r.ensemble, 2)
    if args.jobs < 1:
        raise ValueError(f"--jobs {args.jobs}: at least 1")
    return r.check()


def load_series(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """(stage-1 series, measured GRF, run ids, engine) from ``--data``; the engine is ``"given"``
    for the paper's Sim2Real CSV, whose stage-1 column comes with the data."""
    path = Path(args.data)
    kind = detect_kind(path)
    if kind == "sim2real":
        x, y = read_sim2real(path)
        return x, y, np.zeros(len(x), dtype=np.int64), "given"
    if kind == "raisim":
        raise DataError(path, "a RaiSim stage-1 CSV has no measured series for the bridge")
    cols = read_log(path)
    if not args.stage1:
        if "stage1" in cols and np.isfinite(cols["stage1"]).any():
            return logged_series(cols)
        raise DataError(path, "a measured log needs --stage1 MODEL to compute stage-1 outputs "
                        "(or a stage1 column, as leg-driver export writes)")
    from grf_train.engine import estimate_log

    out, engine = estimate_log(args.stage1, path, cols)
    x = np.asarray(out["stage1"], dtype=np.float64)
    if not np.isfinite(x).all():
        bad = int(np.flatnonzero(~np.isfinite(x))[0])
        raise DataError(path, "stage-1 estimate not finite", row=bad + 1)
    return x, cols["grf"], run_ids(cols), engine


def logged_series(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """The series of a log's own ``stage1`` column (the estimate the driver computed on the
    robot, engine ``"logged"``): rows without one (warm-up, faults) are left out, and each
    stretch between them is a run of its own, so no window spans a gap."""
    x = np.asarray(cols["stage1"], dtype=np.float64)
    runs = run_ids(cols)
    ok = np.isfinite(x)
    starts = ok & ~np.concatenate([[False], ok[:-1] & (runs[1:] == runs[:-1])])
    return x[ok], cols["grf"][ok], np.cumsum(starts)[ok], "logged"


def split_by_runs(segments: list[tuple[int, int]], runs: np.ndarray) -> list[tuple[int, int]]:
    """Intersect row ranges with run boundaries (windows never span two runs)."""
    out = []
    for ra, rb in runs_of(runs):
        for a, b in segments:
            lo, hi = max(a, ra), min(b, rb)
            if hi > lo:
                out.append((lo, hi))
    return out


def run(args: argparse.Namespace) -> int:
    """Train, report, write the outputs."""
    recipe = recipe_from_args(args)
    x, y, runs, engine = load_series(args)
    n = len(x)
    interval = recipe.interval_ms  # 1 kHz data: 1 row per ms
    check_history(args.data, n, recipe.count, interval)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    c1, c2 = contiguous_cuts(x)
    span = (recipe.count - 1) * interval
    if args.from_row is not None:
        if not span < args.from_row < n:
            raise DataError(args.data, f"--from-row {args.from_row}: the test part must start "
                            f"after the first window ({span} rows) and before the last row "
                            f"({n})", row=n)
        c2 = args.from_row
        c1 = min(c1, c2)
    h0 = head_cut(x, recipe.drop_head, c1)
    if not recipe.validation:
        c1 = c2  # no validation part: train on everything before the test part
    elif not h0 < c1 < c2:
        raise DataError(args.data, f"--validation: no room for a validation part before the "
                        f"test part at row {c2}", row=c2)
    gate_setting = recipe.stance_min
    recipe.stance_min = stance_gate(gate_setting, x[h0:c1])  # N or None, for all three fits
    ref_n = drift_ref(x[h0:c1])
    theta = drift_state(x, recipe, ref_n)  # the thermal state from the first row, or None
    # With --from-row the test windows reach back before the cut (the state runs from the
    # first row); only rows from the cut on are scored.
    test_start = max(c2 - span, 0) if args.from_row is not None else c2
    seg = {
        "train": split_by_runs([(h0, c1)], runs),
        "val": split_by_runs([(c1, c2)], runs),
        "test": split_by_runs([(test_start, n)], runs),
    }
    w = {k: windows(x, y, s, recipe.count, interval) for k, s in seg.items()}

    def th(rows: np.ndarray) -> np.ndarray | None:
        return None if theta is None else theta[rows]

    def pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        return None if theta is None else (theta[a], theta[b])
    for k, (wk, _, _) in w.items():
        if len(wk) == 0 and (k != "val" or recipe.validation):
            raise DataError(args.data, f"the contiguous {k} part is too short for one window",
                            row=n)
    phases = 2 + (0 if args.no_random else 1)
    bar = tqdm(total=phases * recipe.ensemble, desc="bridge", unit="model",
               disable=args.json and not sys.stderr.isatty())
    # The paper's figure belongs to its Sim2Real data; a measured log of another robot is not
    # compared with it.
    paper = engine == "given"
    metrics: dict = {"data": str(args.data), "rows": n, "stage1_engine": engine,
                     "recipe": recipe.to_dict(), "paper_mse": PAPER_MSE if paper else None,
                     "cuts": {"train_start": h0, "val_start": c1, "test_start": c2},
                     "from_row": args.from_row,
                     "stance_gate": {"setting": gate_setting, "n": recipe.stance_min}}
    # 1. contiguous split: train | (validation for early stopping) | test
    wtr, ttr, rtr = w["train"]
    wva, tva, rva = w["val"]
    wte, tte, rte = w["test"]
    m_c, hists_c, secs_c = train_bridge(wtr, ttr, wva, tva, recipe, args.jobs, bar,
                                        pair(rtr, rva), ref_n)
    gate = recipe.stance_min
    s_te, p_te = evaluate_windows(m_c, wte, tte, gate, th(rte))
    metrics["contiguous"] = {"test": s_te,
                             "train": evaluate_windows(m_c, wtr, ttr, gate, th(rtr))[0],
                             "naive_test": _naive(wte, tte), "seconds": secs_c,
                             "train_rows": int(len(wtr)), "val_rows": int(len(wva)),
                             "best_epochs": [h["best_epoch"] for h in hists_c]}
    if len(wva):
        metrics["contiguous"]["val"] = evaluate_windows(m_c, wva, tva, gate, th(rva))[0]
    if m_c.drift is not None:
        metrics["contiguous"]["drift"] = _drift_summary(m_c.drift, plain_line_gain(wtr, ttr))
    # 2. random row split (the paper's setting; leaks neighbouring windows)
    if not args.no_random:
        wall, tall, rall = windows(x, y, split_by_runs([(h0, n)], runs), recipe.count,
                                   interval)
        i_tr, i_va, i_te = random_split(len(wall), recipe.seed)
        if not recipe.validation:
            i_tr, i_va = np.concatenate([i_tr, i_va]), i_va[:0]
        m_r, hists_r, secs_r = train_bridge(wall[i_tr], tall[i_tr], wall[i_va], tall[i_va],
                                            recipe, args.jobs, bar,
                                            pair(rall[i_tr], rall[i_va]), ref_n)
        metrics["random"] = {"test": evaluate_windows(m_r, wall[i_te], tall[i_te], gate,
                                                      th(rall[i_te]))[0],
                             "seconds": secs_r, "train_rows": int(len(i_tr)),
                             "best_epochs": [h["best_epoch"] for h in hists_r]}
    # 3. deployed bridge: all rows (with --validation: all but the validation part)
    fin_segments = seg["train"] + split_by_runs([(c2, n)], runs)
    w_fin = windows(x, y, fin_segments, recipe.count, interval)
    m_f, hists_f, secs_f = train_bridge(w_fin[0], w_fin[1], wva, tva, recipe, args.jobs, bar,
                                        pair(w_fin[2], rva), ref_n)
    bar.close()
    metrics["final"] = {"seconds": secs_f, "train_rows": int(len(w_fin[0])),
                        "architecture": describe(m_f),
                        "members": recipe.ensemble,
                        "member_architecture": f"{recipe.count}-{'-'.join(map(str, recipe.hidden))}-1",
                        "skip": recipe.skip,
                        "drift": (None if m_f.drift is None
                                  else _drift_summary(m_f.drift, plain_line_gain(*w_fin[:2]))),
                        "best_epochs": [h["best_epoch"] for h in hists_f]}
    metrics["seconds"] = secs_c + secs_f + metrics.get("random", {}).get("seconds", 0.0)
    info = {"kind": "bridge", "data": str(args.data), "recipe": recipe.to_dict(),
            "contiguous_test": s_te, "trained_on": "all rows" if not recipe.validation else "all rows but the validation part",
            "source": "An & Lee, PeerJ CS 2023 (data DOI 10.5281/zenodo.8219866)"}
    deployed = to_format(m_f)
    deployed.stance_min = gate
    deployed.drift = m_f.drift
    model_path = weights.save_model(
        out / "bridge.safetensors", bridge=deployed,
        bridge_features={"count": recipe.count, "interval_ms": interval, "period_ms": 1},
        info=info, force=True)
    # plot: the contiguous-split model on its test part, the naive estimate for reference
    t = rte / 1000.0
    title = (f"Sim2Real bridge on the contiguous held-out part: MSE {s_te['mse']:.3f} N^2, "
             f"R^2 {s_te['r2']:.3f}" + (f" (paper {PAPER_MSE})" if paper else ""))
    plot = estimate_vs_measured(
        out / "bridge.png", t, tte, {"stage 1 (naive)": wte[:, -1], "bridge": p_te}, title)
    metrics["model"] = str(model_path)
    metrics["plot"] = plot
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    if args.json:
        print(json.dumps(metrics))
    else:
        print(f"contiguous test: {fmt(s_te)}  (naive {fmt(metrics['contiguous']['naive_test'])})")
        if "random" in metrics:
            print(f"random test:     {fmt(metrics['random']['test'])}")
        if paper:
            print(f"paper {PAPER_MSE} (20 x 20 ms, split not stated; an MSE in N^2 as the issue "
                  f"reads it, an RMSE in N in the paper's abstract)")
        print(f"wrote {model_path} ({describe(m_f)}), {out / 'metrics.json'}, {plot}")
    return 0


def plain_line_gain(w: np.ndarray, t: np.ndarray) -> float:
    """The plain line's gain of the measured force on the newest stage-1 value (N/N)."""
    from grf_train.bridge import fit_line

    return fit_line(w, t)[0] if len(w) else float("nan")


def _drift_summary(d: object, line_gain: float) -> dict:
    """The fitted drift's parameters and what they would mean for a motor."""
    return {**d.to_json(), "physical": d.physical(line_gain)}


def _naive(w: np.ndarray, t: np.ndarray) -> dict:
    from grf_train.metrics import scores

    return scores(w[:, -1], t)
