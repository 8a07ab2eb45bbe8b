"""``grf-train sweep table4|table5``: the paper's architecture and bridge-input sweeps.

* ``table4``: stage 1 with activation swish/softsign x 3/9/27 linear layers x 8/16/32 nodes
  (18 models) on simulated logs: validation RMSE (held-out runs) and the time of one estimate
  measured through grf-infer (``engine.time_estimate``), not torch.
* ``table5``: the bridge with intervals 1/5/10/20/50 ms x counts 5/10/20/50 (20 models) on the
  Sim2Real CSV: MSE and R^2 on the contiguous held-out part, or with ``--split random`` on 10 %
  of the windows drawn at random.

``table4 --protocol paper`` scores the paper's way as its text reads: the data collector's rows
only (``grf_train.rows.collector_rows``), 10 % of them at random for validation; the default
(``runs``) holds out whole runs and scores all their rows and, besides, their collector rows.

Trials are independent function calls (:func:`run_trial`): on local processes by default
(``concurrent.futures.ProcessPoolExecutor``), or as Ray tasks with ``--engine ray`` (a running
cluster with ``--address``, else a local Ray instance). Results: ``DIR/<table>.csv`` and
``DIR/<table>.md`` with the paper's figures alongside.

Each finished trial is recorded at once in ``DIR/<table>-trials.jsonl`` (``grf_train.trials``),
so an interrupted or failed sweep keeps it: ``--resume`` reuses the recorded trials of the same
cells, budget and data, and trains only the others. On an interrupt the local workers are
terminated rather than drained (``grf_train.pool``), and pending Ray tasks are cancelled.

Table 4's time column: each trial times its model, but next to the other workers' training, so
once all trials are done every model file this machine can read is timed again, one at a time
(:func:`retime`). ``sweep table4 --retime --out DIR`` does only that for a sweep already in
``DIR``: after an engine change, the times follow without training the 18 models again.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import io
import json
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from grf_train import paper
from grf_train.pool import worker_pool
from grf_train.training import atomic_write_text
from grf_train.trials import TrialRecord, data_key, spec_key

NAME = "sweep"
HELP = "regenerate the paper's Table 4 (stage-1 architectures) or Table 5 (bridge inputs)"

ROOT = Path(__file__).resolve().parents[3]
SIM2REAL = ROOT.parent / "shared" / "data" / "sim2real" / "sim2real-head.csv"

#: The paper's figures per cell (``grf_train.paper``), as text: Table 4 by (activation, layers,
#: nodes), Table 5 by (count, interval ms).
PAPER_TABLE4 = {(r.activation, r.layers, r.nodes):
                {"rmse": r.rmse_text, "time_us": "" if r.time_us is None else paper.printed(r.time_us)}
                for r in paper.TABLE4}
PAPER_TABLE5 = {(count, interval): {"mse": paper.printed(mse)}
                for (interval, count), mse in paper.TABLE5.items()}

#: The Table 4 trials' default training recipe (Adam, the paper's adaptive batch rule from
#: ``batch``, checkpoint 0.1 N^2); ``--lr``, ``--batch``, ``--max-batch`` and ``--schedule``
#: change it (a trial's spec names only the settings that differ, so trials recorded before
#: these options existed keep their identity).
TABLE4_RECIPE: dict[str, Any] = {"lr": 3e-3, "batch": 64, "max_batch": 65536,
                                 "schedule": "constant"}

TABLE4_GRID = [(a, layers, nodes) for a in ("swish", "softsign") for layers in (3, 9, 27)
               for nodes in (8, 16, 32)]
TABLE5_GRID = [(count, interval) for interval in (1, 5, 10, 20, 50) for count in (5, 10, 20, 50)]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line options."""
    parser.add_argument("table", choices=["table4", "table5"])
    parser.add_argument("--data", nargs="*", default=[],
                        help="table4: simulated measured log(s); table5: Sim2Real CSV "
                        f"(default {SIM2REAL})")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--engine", choices=["local", "ray"], default="local")
    parser.add_argument("--address",
                        help="--engine ray: a running cluster's head, host:port (`ray start "
                        "--head`), ray://host:port or auto (default: a local instance). Ray "
                        "clusters use token authentication by default: the cluster's token "
                        "goes in ~/.ray/auth_token or the file RAY_AUTH_TOKEN_PATH names")
    parser.add_argument("--workers", type=int, default=2, help="local worker processes / Ray CPUs")
    parser.add_argument("--epochs", type=int, default=0, help="epochs per model (0: table default)")
    parser.add_argument("--max-seconds", type=float, default=0.0,
                        help="training time budget per model (0: table default)")
    parser.add_argument("--max-rows", type=int, default=0,
                        help="table4: training rows per model (0: table default)")
    parser.add_argument("--init", choices=["torch", "variance"], default="torch",
                        help="table4 weight init: torch (nn.Linear's default; 27-layer stacks "
                        "stay near the constant predictor) or variance (keeps the signal's size "
                        "through deep stacks, at some cost to shallow softsign nets)")
    parser.add_argument("--activations", nargs="+", choices=["swish", "softsign"],
                        help="table4: only these activations (default both)")
    parser.add_argument("--layers", nargs="+", type=int,
                        help="table4: only these linear-layer counts, of 3 9 27 (default all)")
    parser.add_argument("--nodes", nargs="+", type=int,
                        help="table4: only these widths, of 8 16 32 (default all)")
    parser.add_argument("--lr", type=float, default=0.0,
                        help=f"table4: Adam learning rate (0: the sweep's {TABLE4_RECIPE['lr']:g})")
    parser.add_argument("--batch", type=int, default=0,
                        help="table4: first batch of the adaptive schedule (0: the sweep's "
                        f"{TABLE4_RECIPE['batch']}; the paper's Algorithm 1 starts at 16)")
    parser.add_argument("--max-batch", type=int, default=0,
                        help="table4: largest batch the adaptive schedule doubles to (0: the "
                        f"sweep's {TABLE4_RECIPE['max_batch']})")
    parser.add_argument("--schedule", choices=["constant", "cosine"], default="constant",
                        help="table4: learning rate constant, or a cosine decay over the epochs "
                        "or the time budget, whichever runs out first")
    parser.add_argument("--protocol", choices=["runs", "paper"], default="runs",
                        help="table4 scoring: runs (held-out runs, all their rows; also scored "
                        "on their collector rows) or paper (the paper's text: the collector's "
                        "rows only, 10 %% of them at random for validation)")
    parser.add_argument("--split", choices=["contiguous", "random"], default="contiguous",
                        help="table5: contiguous (the last ~22 %% of the rows held out) or "
                        "random (10 %% of the windows at random, what the paper most likely did)")
    parser.add_argument("--quick", action="store_true", help="short budgets on the full grid")
    parser.add_argument("--tiny", action="store_true",
                        help="two trials with tiny budgets (tests)")
    parser.add_argument("--retime", action="store_true",
                        help="table4: time the models of the sweep already in --out again, one "
                        "at a time, and rewrite its tables; no training")
    parser.add_argument("--resume", action="store_true",
                        help="reuse the finished trials recorded in DIR/<table>-trials.jsonl "
                        "(same cell, budget and data, model file still there) and train only "
                        "the others; without it the record starts afresh")
    parser.add_argument("--json", action="store_true", help="print the result rows as JSON")


def budget(args: argparse.Namespace) -> dict[str, Any]:
    """Per-trial training budget the options select."""
    for flag, value in (("--epochs", args.epochs), ("--max-seconds", args.max_seconds),
                        ("--max-rows", args.max_rows)):
        if not value >= 0:  # also refuses NaN
            raise ValueError(f"sweep {args.table} {flag} {value}: zero (the table's default) "
                             "or positive")
    if args.workers < 1:
        raise ValueError(f"sweep {args.table} --workers {args.workers}: at least 1")
    if args.table == "table4":
        b = {"epochs": 40, "max_seconds": 240.0, "max_rows": 200_000}
        if args.quick:
            b = {"epochs": 6, "max_seconds": 40.0, "max_rows": 30_000}
        if args.tiny:
            b = {"epochs": 1, "max_seconds": 10.0, "max_rows": 2_000}
    else:
        b = {"epochs": 30, "max_seconds": 0.0, "max_rows": 0}
        if args.quick:
            b["epochs"] = 6
        if args.tiny:
            b = {"epochs": 1, "max_seconds": 0.0, "max_rows": 3_000}
    if args.epochs:
        b["epochs"] = args.epochs
    if args.max_seconds:
        b["max_seconds"] = args.max_seconds
    if args.max_rows:
        b["max_rows"] = args.max_rows
    return b


def _resolve(data: Any) -> dict[str, np.ndarray]:
    if isinstance(data, (str, Path)):
        with np.load(data) as z:
            return {k: z[k] for k in z.files}
    return data


def run_trial(spec: dict[str, Any], data: Any) -> dict[str, Any]:
    """One sweep cell: train, export, score; returns a result row.

    ``data`` is the prepared arrays (a dict, or the path of an ``.npz``): for table4
    ``x_tr, y_tr, x_va, y_va`` (stage-1 features and GRF); for table5 the series ``x, y``.
    """
    import torch

    from grf_train import engine, weights
    from grf_train.models import MLP, to_format
    from grf_train.training import TrainConfig, fit

    torch.set_num_threads(1)
    arrays = _resolve(data)
    out = Path(spec["out"])
    t0 = time.perf_counter()
    if spec["table"] == "table4":
        act, layers, nodes = spec["activation"], spec["layers"], spec["nodes"]
        xtr = torch.tensor(arrays["x_tr"], dtype=torch.float32)
        ytr = torch.tensor(arrays["y_tr"], dtype=torch.float32)
        xva = torch.tensor(arrays["x_va"], dtype=torch.float32)
        yva = torch.tensor(arrays["y_va"], dtype=torch.float32)
        rows = spec["max_rows"]
        if rows and len(xtr) > rows:
            idx = torch.randperm(len(xtr), generator=torch.Generator().manual_seed(0))[:rows]
            xtr, ytr = xtr[idx], ytr[idx]
        torch.manual_seed(0)
        model = MLP(14, [nodes] * (layers - 1), act, init=spec.get("init", "torch"))
        model.set_normalisation(xtr, ytr)
        r = {**TABLE4_RECIPE, **{k: spec[k] for k in TABLE4_RECIPE if k in spec}}
        cfg = TrainConfig(epochs=spec["epochs"], max_seconds=spec["max_seconds"], lr=r["lr"],
                          batch=r["batch"], max_batch=r["max_batch"], schedule=r["schedule"],
                          adaptive=True, seed=0)
        path = table4_model(out, act, layers, nodes)
        live = path.with_name(path.stem + "-curve.jsonl")
        live.unlink(missing_ok=True)

        def record(rec: dict) -> None:
            with live.open("a") as f:  # the curve so far, one epoch a line (a long trial)
                f.write(json.dumps(rec) + "\n")

        hist = fit(model, xtr, ytr, xva, yva, cfg, progress=False, on_record=record)
        weights.save_model(path, stage1=to_format(model), info={"sweep": spec}, force=True)
        curve = path.with_name(path.stem + "-curve.json")
        atomic_write_text(curve, json.dumps({"recipe": r, "rows": len(xtr),
                                             "history": hist.to_dict()}) + "\n")
        est, eng = engine.stage1_rows(path, arrays["x_va"])
        err = est - arrays["y_va"]
        rmse = float(np.sqrt(np.mean(err ** 2)))
        coll = np.asarray(arrays.get("c_va", np.ones(len(err), bool)), bool)
        rmse_c = float(np.sqrt(np.mean(err[coll] ** 2))) if coll.any() else float("nan")
        ns, how = engine.time_estimate(path)
        return {"activation": act, "layers": layers, "nodes": nodes, "rmse_n": rmse,
                "rmse_collector_n": rmse_c, "protocol": spec.get("protocol", "runs"),
                "time_us": ns / 1000.0, "timing": how, "score_engine": eng,
                "epochs": len(hist.epochs), "train_s": hist.seconds,
                "train_rows": len(xtr), "best_epoch": hist.best_epoch, "stopped": hist.stopped,
                "wall_s": time.perf_counter() - t0, "model": str(path), "curve": str(curve)}
    from grf_train.bridge import (
        BridgeRecipe,
        contiguous_cuts,
        evaluate_windows,
        head_cut,
        random_split,
        stance_gate,
        train_bridge,
        windows,
    )

    count, interval = spec["count"], spec["interval"]
    x, y = arrays["x"], arrays["y"]
    if spec["max_rows"]:
        x, y = x[: spec["max_rows"]], y[: spec["max_rows"]]
    # The window table compares window shapes alone, as the paper's Table 5 does: no drift.
    recipe = BridgeRecipe(count=count, interval_ms=interval, epochs=spec["epochs"],
                          ensemble=spec.get("ensemble", 1), drift="none")
    _, c2 = contiguous_cuts(x)
    h0 = head_cut(x, recipe.drop_head, c2)  # the oldest rows are left out, as in train-bridge
    if spec.get("split", "contiguous") == "random":
        # Random rows of all windows after the head cut, 10 % scored (neighbours leak).
        wall, tall, _ = windows(x, y, [(h0, len(x))], count, interval)
        i_tr, _, i_te = random_split(len(wall), 0, (1.0 - paper.VALID_FRACTION, 0.0))
        wtr, ttr, wte, tte = wall[i_tr], tall[i_tr], wall[i_te], tall[i_te]
        recipe.stance_min = stance_gate(recipe.stance_min, x[h0:])
    else:
        wtr, ttr, _ = windows(x, y, [(h0, c2)], count, interval)
        wte, tte, _ = windows(x, y, [(c2, len(x))], count, interval)
        recipe.stance_min = stance_gate(recipe.stance_min, x[h0:c2])
    model, _, secs = train_bridge(wtr, ttr, wtr[:0], ttr[:0], recipe)
    s, _ = evaluate_windows(model, wte, tte, recipe.stance_min)
    path = out / f"table5-{count}x{interval}ms.safetensors"
    weights.save_model(path, bridge=to_format(model),
                       bridge_features={"count": count, "interval_ms": interval, "period_ms": 1},
                       info={"sweep": spec}, force=True)
    return {"count": count, "interval_ms": interval, "split": spec.get("split", "contiguous"),
            "mse": s["mse"], "r2": s["r2"],
            "rmse_n": s["rmse"], "n": s["n"], "train_s": secs,
            "wall_s": time.perf_counter() - t0, "model": str(path)}


# Rounds of timing over all Table 4 models when re-timing (each model takes its median).
RETIME_RUNS = 7


def table4_model(out: Path, activation: str, layers: int, nodes: int) -> Path:
    """Where a Table 4 trial saves its model."""
    return out / f"table4-{activation}-{layers}x{nodes}.safetensors"


def retime(rows: list[dict], out: Path) -> list[dict]:
    """Time each Table 4 row's model again (``engine.time_estimate``): ``RETIME_RUNS`` rounds
    over all models, one model at a time, each row taking the median of its rounds (a slow
    spell of a shared machine then touches every model a little, not one model entirely).
    Rows whose model file is not on this machine (a Ray cluster without a shared disk) keep the
    time their trial measured."""
    from grf_train import engine

    paths = [table4_model(out, r["activation"], int(r["layers"]), int(r["nodes"])) for r in rows]
    here = [k for k, p in enumerate(paths) if p.is_file()]
    times: dict[int, list[float]] = {k: [] for k in here}
    hows: dict[int, str] = {}
    with tqdm(total=RETIME_RUNS * len(here), desc="time", unit="run") as bar:
        for _ in range(RETIME_RUNS):
            for k in here:
                ns, hows[k] = engine.time_estimate(paths[k])
                times[k].append(ns)
                bar.update(1)
    for k, r in enumerate(rows):
        if k in times:
            r["time_us"] = float(np.median(times[k])) / 1000.0
            r["timing"] = (f"{hows[k]}, median of {RETIME_RUNS} rounds over the models, "
                           "after the sweep")
        elif "in the trial" not in r["timing"]:
            r["timing"] = f"{r['timing']} (in the trial, next to other training)"
    return rows


def read_table4(out: Path) -> tuple[list[dict], str]:
    """The rows of ``DIR/table4.csv`` (numbers parsed) and the wall-time line of its
    ``table4.md`` (empty when missing)."""
    path = out / "table4.csv"
    if not path.is_file():
        raise ValueError(f"sweep table4 --retime: {path} does not exist (run the sweep first)")
    kinds = {"layers": int, "nodes": int, "epochs": int, "rmse_n": float, "time_us": float,
             "train_s": float}
    rows = []
    with path.open(newline="") as f:
        for k, raw in enumerate(csv.DictReader(f), start=2):
            try:
                extra = {c: float(raw[c]) for c in ("rmse_collector_n",) if raw.get(c)}
                rows.append({**raw, **{c: kind(raw[c]) for c, kind in kinds.items()}, **extra})
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{path}, row {k}: not a table4 row ({exc})") from exc
    if not rows:
        raise ValueError(f"{path}: no rows")
    md = out / "table4.md"
    wall = [ln for ln in md.read_text().splitlines() if ln.startswith("Sweep wall time")] \
        if md.is_file() else []
    return rows, (wall[-1] + "\n") if wall else ""


def paper_split(collector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's protocol as its text reads: of the feature rows the collector keeps
    (``collector``, one bool per row), 10 % at random for validation (seed 0), the rest for
    training. Returns the training and validation row indices, each sorted."""
    keep = np.flatnonzero(collector)
    perm = np.random.default_rng(0).permutation(len(keep))
    n_va = max(1, int(round(paper.VALID_FRACTION * len(keep))))
    return np.sort(keep[perm[n_va:]]), np.sort(keep[perm[:n_va]])


def prepare(args: argparse.Namespace, out: Path) -> tuple[dict[str, np.ndarray], Path]:
    """Load and featurise the data once; also saved as ``DIR/<table>-data.npz``."""
    if args.table == "table4":
        from grf_train.commands.train_stage1 import split
        from grf_train.data import read_log, run_ids, stage1_features

        if not args.data:
            raise ValueError("table4 needs --data LOG (e.g. from grf-train simulate)")
        from grf_train.rows import collector_rows

        xs, ys, rs, cs = [], [], [], []
        offset = 0
        for k, p in enumerate(args.data):
            cols = read_log(p)
            x, y, rows = stage1_features(cols, p)
            r = run_ids(cols)[rows] if "run" in cols else np.full(len(y), -1 - k)
            if "run" in cols:
                r = r + offset
                offset = int(r.max()) + 1
            xs.append(x)
            ys.append(y)
            rs.append(r)
            cs.append(collector_rows(cols)[0][rows])
        x, y, r = np.concatenate(xs), np.concatenate(ys), np.concatenate(rs)
        c = np.concatenate(cs)
        if args.protocol == "paper":
            i_tr, i_va = paper_split(c)
        else:
            i_tr, i_va, _ = split(r, paper.VALID_FRACTION, 0)
        arrays = {"x_tr": x[i_tr], "y_tr": y[i_tr], "x_va": x[i_va], "y_va": y[i_va],
                  "c_va": c[i_va]}
    else:
        from grf_train.data import read_sim2real

        path = args.data[0] if args.data else SIM2REAL
        x, y = read_sim2real(path)
        arrays = {"x": x, "y": y}
    npz = out / f"{args.table}-data.npz"
    np.savez(npz, **arrays)
    return arrays, npz


def grid(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Trial specs of the selected table."""
    b = budget(args)
    if args.table == "table4":
        cells = TABLE4_GRID
        if args.tiny:
            cells = [("swish", 3, 8), ("softsign", 3, 8)]
        cells = _select(cells, args)
        if args.split != "contiguous":
            raise ValueError("sweep table4: --split is table5's; table4 takes --protocol")
        recipe = table4_recipe(args)
        return [{"table": "table4", "activation": a, "layers": lay, "nodes": n, "init": args.init,
                 "protocol": args.protocol, **b, **recipe} for a, lay, n in cells]
    used = [f for f in ("activations", "layers", "nodes", "lr", "batch", "max_batch")
            if getattr(args, f, None)]
    if getattr(args, "schedule", "constant") != "constant":
        used.append("schedule")
    if used:
        raise ValueError(f"sweep table5: --{used[0].replace('_', '-')} is for Table 4 "
                         "trials only")
    cells = TABLE5_GRID
    if args.tiny:
        cells = [(5, 1), (5, 5)]
    if args.protocol != "runs":
        raise ValueError("sweep table5: --protocol is table4's; table5 takes --split")
    return [{"table": "table5", "count": c, "interval": i, "split": args.split, **b}
            for c, i in cells]


def table4_recipe(args: argparse.Namespace) -> dict[str, Any]:
    """The Table 4 recipe settings the options change from ``TABLE4_RECIPE`` (only those)."""
    out: dict[str, Any] = {}
    for key, flag in (("lr", "--lr"), ("batch", "--batch"), ("max_batch", "--max-batch")):
        v = getattr(args, key, 0)
        if not (v >= 0 and np.isfinite(v)):
            raise ValueError(f"sweep table4 {flag} {v}: zero (the sweep's default) or positive")
        if v and v != TABLE4_RECIPE[key]:
            out[key] = v
    schedule = getattr(args, "schedule", "constant")
    if schedule != TABLE4_RECIPE["schedule"]:
        out["schedule"] = schedule
    batch = out.get("batch", TABLE4_RECIPE["batch"])
    top = out.get("max_batch", TABLE4_RECIPE["max_batch"])
    if top < batch:
        raise ValueError(f"sweep table4 --max-batch {top}: at least the first batch ({batch})")
    return out


def _select(cells: list[tuple[str, int, int]],
            args: argparse.Namespace) -> list[tuple[str, int, int]]:
    """The Table 4 cells that ``--activations``, ``--layers`` and ``--nodes`` keep; a value
    that is not in the table, or a selection that keeps nothing, is refused."""
    picks = (args.activations, args.layers, args.nodes)
    for k, (flag, pick) in enumerate(zip(("--activations", "--layers", "--nodes"), picks, strict=True)):
        allowed = sorted({c[k] for c in TABLE4_GRID})
        bad = [v for v in (pick or []) if v not in allowed]
        if bad:
            raise ValueError(f"sweep table4 {flag} {bad[0]}: not in the table (one of "
                             f"{' '.join(map(str, allowed))})")
    kept = [c for c in cells if all(p is None or c[k] in p for k, p in enumerate(picks))]
    if not kept:
        raise ValueError("sweep table4: --activations/--layers/--nodes keep no cell")
    return kept


def _run_local(specs: list[dict], npz: Path, workers: int,
               on_row: Callable[[dict, dict], None]) -> None:
    """Run the trials on local worker processes; ``on_row(spec, row)`` as each one finishes."""
    with worker_pool(workers) as pool:
        futures = {pool.submit(run_trial, s, str(npz)): s for s in specs}
        for fut in tqdm(cf.as_completed(futures), total=len(futures), desc="sweep",
                        unit="model"):
            on_row(futures[fut], fut.result())


#: Seconds :func:`check_reachable` waits for a cluster's head to accept a connection.
CONNECT_TIMEOUT_S = 5.0


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse a ``--address`` whose head node does not accept a TCP connection.

    ``host:port`` and ``ray://host:port`` are probed (``auto`` and ``local`` are left to Ray).
    Without this, ``ray.init`` waits minutes for an unreachable head before it fails.
    """
    if address in ("auto", "local"):
        return
    hostport = address.removeprefix("ray://")
    host, sep, port_text = hostport.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"--address {address!r}: expected host:port, ray://host:port or auto")
    try:
        socket.create_connection((host, int(port_text)), timeout=timeout).close()
    except OSError as exc:
        why = exc.strerror or f"no answer within {timeout:g} s"
        raise ValueError(f"--address {address}: no Ray head node at {host}:{port_text} ({why}); "
                         "start one there with `ray start --head` or check the address") from exc


def _run_ray(specs: list[dict], arrays: dict[str, np.ndarray], address: str | None,
             workers: int, on_row: Callable[[dict, dict], None]) -> None:
    """Run the trials as Ray tasks; ``on_row(spec, row)`` as each one finishes."""
    try:
        import ray
    except ImportError as exc:
        raise ValueError(f"--engine ray needs the ray package ({exc})") from exc
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_trial)
        ref = ray.put(arrays)
        refs = {remote.remote(s, ref): s for s in specs}
        pending = list(refs)
        try:
            with tqdm(total=len(pending), desc="sweep (ray)", unit="model") as bar:
                while pending:
                    done, pending = ray.wait(pending, num_returns=1)
                    for d in done:
                        on_row(refs[d], ray.get(d))
                    bar.update(len(done))
        except BaseException:
            if not started:  # on a cluster the tasks would run on; a local instance just stops
                for r in pending:
                    ray.cancel(r)
            raise
    finally:
        if started:
            ray.shutdown()


def tables(table: str, rows: list[dict]) -> tuple[str, str]:
    """CSV and markdown text of the result rows, with the paper's column."""
    if table == "table4":
        rows = sorted(rows, key=lambda r: (r["activation"], r["layers"], r["nodes"]))
        fields = ["activation", "layers", "nodes", "rmse_n", "rmse_collector_n", "protocol",
                  "time_us", "timing", "epochs", "train_s", "paper_rmse_n", "paper_time_us",
                  "train_rows", "best_epoch", "curve"]
        for r in rows:
            p = PAPER_TABLE4.get((r["activation"], r["layers"], r["nodes"]), {})
            r["paper_rmse_n"] = p.get("rmse", "")
            r["paper_time_us"] = p.get("time_us", "")
        head = ("| activation | linear layers | nodes | RMSE (N) | time/estimate (us) | "
                "epochs | train (s) | paper RMSE (N) | paper time (us) |\n"
                "|---|---|---|---|---|---|---|---|---|\n")
        body = "".join(
            f"| {r['activation']} | {r['layers']} | {r['nodes']} | {r['rmse_n']:.4g} | "
            f"{r['time_us']:.3g} | {r['epochs']} | {r['train_s']:.0f} | "
            f"{r['paper_rmse_n'] or '-'} | {r['paper_time_us'] or '-'} |\n" for r in rows)
        timing = sorted({r["timing"] for r in rows})
        note = f"\nTime per estimate measured with: {', '.join(timing)}.\n"
    else:
        rows = sorted(rows, key=lambda r: (r["interval_ms"], r["count"]))
        fields = ["count", "interval_ms", "split", "mse", "r2", "rmse_n", "n", "train_s",
                  "paper_mse"]
        for r in rows:
            r["paper_mse"] = PAPER_TABLE5.get((r["count"], r["interval_ms"]), {}).get("mse", "")
        head = ("| interval (ms) | count | window (ms) | MSE (N^2) | R^2 | train (s) | "
                "paper MSE (N^2) |\n|---|---|---|---|---|---|---|\n")
        body = "".join(
            f"| {r['interval_ms']} | {r['count']} | {(r['count'] - 1) * r['interval_ms']} | "
            f"{r['mse']:.4g} | {r['r2']:.4f} | {r['train_s']:.0f} | {r['paper_mse'] or '-'} |\n"
            for r in rows)
        from grf_train.bridge import BridgeRecipe

        d = BridgeRecipe()
        where = ("10 % of the windows at random (neighbouring windows leak into training)"
                 if any(r.get("split") == "random" for r in rows) else
                 "the contiguous held-out part (last ~22 % of the rows, cut in a rest period)")
        note = (f"\nMSE on {where}, default bridge recipe (the oldest rows left out, as in train-bridge) "
                f"with one seed per cell; the deployed default averages {d.ensemble} and uses a "
                f"{d.count} x {d.interval_ms} ms window, which is not a cell of this grid "
                "(grf_train.bridge says why).\n")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    note += "Paper column: the paper's figure for the same cell (grf_train.paper).\n"
    return buf.getvalue(), head + body + note


def train_trials(args: argparse.Namespace, out: Path) -> tuple[list[dict], float, int]:
    """Train the selected cells (those ``--resume`` finds recorded are reused), recording each
    trial as it finishes. Returns the rows in grid order, the wall time of the trials run now
    (s) and how many were reused."""
    cells = grid(args)  # a bad selection is refused before anything is read or written
    if args.address:
        if args.engine != "ray":
            raise ValueError("--address names a Ray cluster: it needs --engine ray")
        check_reachable(args.address)
    out.mkdir(parents=True, exist_ok=True)
    arrays, npz = prepare(args, out)
    specs = [{**s, "out": str(out.resolve())} for s in cells]
    record = TrialRecord(out / f"{args.table}-trials.jsonl", data_key(arrays), args.resume)
    reused, todo = record.take(specs)
    if args.resume:
        print(f"resume: {len(reused)} of {len(specs)} trials reused from {record.path}",
              file=sys.stderr)
    finished = dict(reused)

    def keep(spec: dict, row: dict) -> None:
        record.add(spec, row)
        finished[spec_key(spec)] = row

    t0 = time.perf_counter()
    try:
        if todo and args.engine == "ray":
            _run_ray(todo, arrays, args.address, args.workers, keep)
        elif todo:
            _run_local(todo, npz, args.workers, keep)
    except BaseException as exc:
        if len(finished) == len(reused) and not isinstance(exc, KeyboardInterrupt):
            raise  # failed before any trial finished: nothing to resume that was not there
        left = len(specs) - len(finished)
        then = f"trains only the other {left}" if left else "writes the tables, training none"
        print(f"sweep {args.table} stopped: {len(finished)} of {len(specs)} trials finished, "
              f"kept in {record.path}; the same command with --resume {then}", file=sys.stderr)
        raise
    return [finished[spec_key(s)] for s in specs], time.perf_counter() - t0, len(reused)


def run(args: argparse.Namespace) -> int:
    """Run the sweep and write the tables."""
    out = Path(args.out)
    if args.retime:
        if args.resume:
            raise ValueError("--resume continues a sweep's training; --retime trains nothing")
        if args.table != "table4":
            raise ValueError("--retime re-times Table 4's models; table5 has no time column")
        rows, wall_line = read_table4(out)
        csv_text, md = tables(args.table, retime(rows, out))
        md += wall_line
        wall = None
    else:
        rows, wall, reused = train_trials(args, out)
        if args.table == "table4":
            rows = retime(rows, out)
        csv_text, md = tables(args.table, rows)
        again = f" ({reused} of {len(rows)} trials reused from an earlier run)" if reused else ""
        md = f"{md}Sweep wall time {wall:.0f} s on engine {args.engine}{again}.\n"
    atomic_write_text(out / f"{args.table}.csv", csv_text)
    atomic_write_text(out / f"{args.table}.md", md)
    if args.json:
        print(json.dumps({"table": args.table, "rows": rows, "wall_s": wall}))
    else:
        print(md)
        print(f"wrote {out / (args.table + '.csv')}, {out / (args.table + '.md')}")
    return 0
