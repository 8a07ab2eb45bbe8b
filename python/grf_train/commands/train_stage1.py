"""``grf-train train-stage1``: the paper's stage-1 GRF network from simulated measured logs.

Features as in ``docs/weights-format.md`` (q1, q2, dq1, dq2 at t, t-20 ms, t-40 ms; tau1, tau2
at t), never crossing run boundaries. Split 90/10 by run (by time when the log has no run ids).
MLP 14 -> linear layers of nodes -> 1, input/output normalisation, Adam with the paper's
adaptive batch size (Algorithm 1) or a fixed batch. ``--train-on stance`` fits settled stance;
``--others-weight`` keeps the other rows (flight, landings, stops) in the loss at a small
weight so the estimate stays bounded in flight. ``--quick`` is a fixed-batch cosine profile of
about 45 s on settled stance with the rest at weight 1e-4, with slow coverage runs on the
training side (``--coverage-runs``). The exported estimate is floored at
``--output-min`` (0 N by default). Writes ``DIR/stage1.safetensors``,
``DIR/metrics.json``, ``DIR/checkpoint.pt`` (each epoch, atomically) and ``DIR/stage1.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from grf_train import weights
from grf_train.commands import force_or_none
from grf_train.data import DataError, read_log, run_ids, stage1_features
from grf_train.metrics import by_run, fmt, scores
from grf_train.models import MLP, describe, to_format
from grf_train.plots import estimate_vs_measured, training_curves
from grf_train.prior import StaticMap
from grf_train.prior import spec_for as prior_spec
from grf_train.slowset import slow_trajectories
from grf_train.training import TrainConfig, atomic_write_text, fit, model_from_checkpoint, predict
from grf_train.watch import Watch

NAME = "train-stage1"
HELP = "train the stage-1 GRF network on simulated logs (adaptive batch, split by run)"

#: The ``--quick`` profile: training rows (random subset), epochs, wall budget (s), fixed batch,
#: peak learning rate (cosine decay), validation rows, and the loss weight of the rows outside
#: settled stance (flight, landings, stops). The budget keeps the command under 2 minutes on a
#: slow machine; when it binds, the cosine decay follows elapsed time instead of the epochs
#: (``anneal_by_time``), so a truncated run still ends at a low learning rate. The figures that
#: chose these numbers are in CHANGELOG.md and docs/results.md.
QUICK_TRAIN_ROWS = 200_000
QUICK_EPOCHS = 45
QUICK_SECONDS = 70.0
QUICK_BATCH = 512
QUICK_LR = 3e-3
QUICK_VAL_ROWS = 20_000
QUICK_OTHERS_WEIGHT = 1e-4
#: Slow stance runs (``grf_train.slowset``) the ``--quick`` profile trains on besides the data,
#: never held out (``--coverage-runs``); they share the row cap. They cover the near-static,
#: low-height poses (the RaiSim sets, the cubic moves) that the sine grid leaves thin.
QUICK_COVERAGE_RUNS = 16
#: Name under which every run watches its held-out runs' collector rows (``grf_train.watch``).
HELDOUT_WATCH = "held-out collector rows"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line options."""
    parser.add_argument("--data", nargs="*", default=[],
                        help="measured log(s) (.csv/.npz, leg-log format); runs kept apart")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--layers", type=int, default=9, help="linear layers (paper: 9)")
    parser.add_argument("--nodes", type=int, default=32, help="nodes per hidden layer")
    parser.add_argument("--activation", default="swish",
                        choices=["swish", "softsign", "tanh", "relu", "identity"])
    parser.add_argument("--epochs", type=int, default=300)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--batch", type=int, default=16, help="(initial) batch size")
    parser.add_argument("--fixed-batch", action="store_true",
                        help="plain fixed batch instead of the adaptive schedule")
    parser.add_argument("--schedule", choices=["constant", "cosine", "onecycle"],
                        default="constant", help="learning-rate schedule over --epochs (cosine: "
                        "over --max-seconds instead when that budget runs out first)")
    parser.add_argument("--checkpoint-loss", type=float, default=0.1,
                        help="Algorithm 1 loss checkpoint, N^2")
    parser.add_argument("--target", choices=["grf", "grf_true"], default="grf",
                        help="training target column (grf_true: before sensor effects)")
    parser.add_argument("--val-fraction", type=float, default=0.1)
    parser.add_argument("--target-rmse", type=float, default=0.0,
                        help="stop once validation RMSE (N) is below this (0: never)")
    parser.add_argument("--max-seconds", type=float, default=0.0,
                        help="wall-time budget of the training, s (0: none)")
    parser.add_argument("--max-rows", type=int, default=0,
                        help="at most this many training rows (random subset; 0: all)")
    parser.add_argument("--patience", type=int, default=0)
    parser.add_argument("--train-on", choices=["all", "stance", "no-landing"], default=None,
                        help="rows to train on and select the best epoch by (default all; "
                        "stance with --quick): all; stance = "
                        "settled stance only (in contact, no flight in the last 100 ms, no joint "
                        "of --robot at its stop); "
                        "no-landing = settled stance and flight, without the first 100 ms "
                        "after each touch-down (impacts the 20 ms lags cannot resolve). "
                        "Scores are always reported on all held-out rows too")
    parser.add_argument("--others-weight", type=float, default=None,
                        help="with --train-on stance|no-landing: also train on the rows it leaves "
                        "out, with this loss weight (0: leave them out; default 0, "
                        f"{QUICK_OTHERS_WEIGHT:g} with --quick), so flight estimates stay "
                        "bounded while settled stance sets the fit")
    parser.add_argument("--output-min", type=force_or_none, default=0.0,
                        help="floor of the exported estimate, N (default 0: a point foot only "
                        "pushes, so flight estimates cannot go negative); none: no floor")
    parser.add_argument("--prior", choices=["static-map", "none"], default="static-map",
                        help="static-map: the network learns the GRF minus the static stance "
                        "map -J^-T tau of --robot's geometry (grf_train.prior), which is added "
                        "back in the exported model; none: the paper's plain network")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--watch", nargs="+", default=[], metavar="LOG",
                        help="measured logs to score the network on after every epoch (e.g. "
                        "the cubic evaluation motions): metrics.json reports each one's RMSE "
                        "per epoch and the training time to reach --watch-target (the held-out "
                        "runs' collector rows are always watched)")
    parser.add_argument("--watch-target", type=float, default=0.01,
                        help="RMSE target on the watched logs, N (default %(default)s)")
    parser.add_argument("--quick", action="store_true",
                        help=f"small data (<= {QUICK_TRAIN_ROWS} rows), {QUICK_EPOCHS} epochs "
                        f"of fixed batch {QUICK_BATCH} with a cosine decay from {QUICK_LR:g}, "
                        f"<= {QUICK_SECONDS:.0f} s of training; unless given, --train-on stance "
                        f"--others-weight {QUICK_OTHERS_WEIGHT:g} "
                        f"--coverage-runs {QUICK_COVERAGE_RUNS}")
    parser.add_argument("--randomize", default="",
                        help="domain randomisation: simulate extra data with effects drawn "
                        "uniformly, e.g. knee_coulomb=0..0.5,hip_viscous=0..0.02")
    parser.add_argument("--robot", default="authors",
                        help="the data's robot: its geometry for --prior, and the robot of the "
                        "--randomize and --slow-runs data")
    parser.add_argument("--trajectory", default="sine-grid", help="trajectory for --randomize")
    parser.add_argument("--samples", type=int, default=100_000,
                        help="samples per randomised run")
    parser.add_argument("--sim-runs", type=int, default=4, help="randomised runs to simulate")
    parser.add_argument("--slow-runs", type=int, default=0,
                        help="also simulate this many slow stance runs (holds, small slow sines, "
                        "cubic moves over the whole height range; grf_train.slowset) on "
                        "--robot and train on them too")
    parser.add_argument("--slow-seconds", type=float, default=20.0,
                        help="length of each slow run, s")
    parser.add_argument("--coverage-runs", type=int, default=None,
                        help="slow stance runs as --slow-runs, on the training side only (never "
                        "held out, so the held-out runs stay those of the data given; "
                        f"default {QUICK_COVERAGE_RUNS} with --quick, else 0)")
    parser.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.pt")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")


def parse_ranges(text: str) -> dict[str, tuple[float, float]]:
    """``a=0..0.5,b=1..2`` -> ``{"a": (0, 0.5), "b": (1, 2)}``."""
    out: dict[str, tuple[float, float]] = {}
    if not text.strip():
        return out
    for part in text.split(","):
        name, _, rng = part.partition("=")
        lo, sep, hi = rng.partition("..")
        try:
            a, b = float(lo), float(hi if sep else lo)
        except ValueError:
            raise ValueError(f"--randomize {part!r}: expected NAME=LO..HI") from None
        if not name.strip() or b < a:
            raise ValueError(f"--randomize {part!r}: expected NAME=LO..HI with LO <= HI")
        out[name.strip()] = (a, b)
    return out


def randomized_logs(args: argparse.Namespace, ranges: dict[str, tuple[float, float]]
                    ) -> tuple[list[dict[str, np.ndarray]], list[dict[str, float]]]:
    """Simulate ``--sim-runs`` logs, each with effects drawn uniformly from ``ranges``."""
    try:
        import grf_rs  # type: ignore[import-not-found]
    except ImportError as exc:
        raise ValueError(f"--randomize needs the grf_rs extension ({exc})") from exc
    if not hasattr(grf_rs, "simulate"):
        raise ValueError("--randomize needs grf_rs.simulate (not in this build of grf_rs)")
    robot = grf_rs.Robot.load(args.robot)
    rng = np.random.default_rng(args.seed)
    logs, drawn = [], []
    for k in range(args.sim_runs):
        effects = {name: float(rng.uniform(a, b)) for name, (a, b) in ranges.items()}
        cols = grf_rs.simulate(robot, args.trajectory, args.samples, args.seed + 1000 + k,
                               effects=effects)
        logs.append({name: np.asarray(v, dtype=np.float64) for name, v in cols.items()})
        drawn.append(effects)
    return logs, drawn


def slow_log(robot_spec: str, runs: int, seconds: float, seed: int) -> dict[str, np.ndarray]:
    """Simulate the slow stance set (:mod:`grf_train.slowset`) as measured-log columns."""
    try:
        import grf_rs  # type: ignore[import-not-found]
    except ImportError as exc:
        raise ValueError(f"--slow-runs needs the grf_rs extension ({exc})") from exc
    if seconds <= 0:
        raise ValueError("--slow-seconds must be positive")
    robot = grf_rs.Robot.load(robot_spec)
    cols = grf_rs.simulate(robot, slow_trajectories(runs, seconds, seed, robot.height_range),
                          seed=seed)
    return {name: np.asarray(v, dtype=np.float64) for name, v in cols.items()}


def gather(args: argparse.Namespace
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict], dict[str, np.ndarray]]:
    """Features, targets, global run ids (runs renumbered to stay apart), sources and row
    masks: ``settled`` (in contact, no flight in the last 100 ms, no joint of ``--robot`` at
    its stop; all True without a ``contact`` column), ``flight`` (foot off the ground) and
    ``collector`` (the rows the authors' data collector keeps, ``rows.collector_rows``;
    all True without a ``contact`` column), ``stop`` (a joint of ``--robot`` at its stop,
    ``rows.away_from_stops``; all False without ``--robot``), ``cone`` (the foot force on
    the edge of the friction cone, ``rows.on_friction_cone``; all False without ``--robot``
    or a ``grf_x`` column), and per row the run id in its own source (``source_run``; -1
    without run ids) and the source's index (``source``)."""
    from grf_train.rows import (
        away_from_stops,
        collector_rows,
        on_friction_cone,
        stance_rows,
    )

    xs, ys, rs, ss, fs, cs, ps, cones, rids, srcs = [], [], [], [], [], [], [], [], [], []
    sources: list[dict] = []
    next_run = 0

    def add(cols: dict[str, np.ndarray], label: str) -> None:
        nonlocal next_run
        if args.target not in cols:
            raise DataError(label, f"missing column {args.target!r}", column=args.target)
        c = dict(cols)
        c["grf"] = cols[args.target]
        runs = run_ids(c)
        has_runs = "run" in cols
        x, y, rows = stage1_features(c, label)
        r = runs[rows]
        _, r = np.unique(r, return_inverse=True)
        xs.append(x)
        ys.append(y)
        away = away_from_stops(cols, args.robot) if args.robot is not None else None
        stop = ~away[rows] if away is not None else np.zeros(len(rows), dtype=bool)
        ss.append(stance_rows(cols, args.robot, away)[rows] if "contact" in cols
                  else np.ones(len(rows), dtype=bool))
        fs.append(cols["contact"][rows] < 0.5 if "contact" in cols
                  else np.zeros(len(rows), dtype=bool))
        cs.append(collector_rows(c)[0][rows] if "contact" in cols
                  else np.ones(len(rows), dtype=bool))
        ps.append(stop)
        cones.append(on_friction_cone(c, args.robot)[rows] if args.robot is not None
                  else np.zeros(len(rows), dtype=bool))
        rids.append(runs[rows] if has_runs else np.full(len(rows), -1))
        srcs.append(np.full(len(rows), len(sources)))
        rs.append(r + next_run if has_runs else np.full(len(y), -1 - len(sources)))
        next_run += int(r.max()) + 1
        sources.append({"source": label, "rows": int(len(cols["t"])), "feature_rows": len(y),
                        "runs": int(r.max()) + 1 if has_runs else None})

    for path in args.data:
        add(read_log(path), str(path))
    ranges = parse_ranges(args.randomize)
    if ranges:
        logs, drawn = randomized_logs(args, ranges)
        for k, (cols, eff) in enumerate(zip(logs, drawn, strict=True)):
            cols = dict(cols)
            cols.setdefault("run", np.zeros(len(cols["t"])))
            add(cols, f"simulated run {k} effects {json.dumps(eff)}")
    if args.slow_runs > 0:
        cols = slow_log(args.robot, args.slow_runs, args.slow_seconds, args.seed + 2000)
        add(cols, f"slow set: {args.slow_runs} runs x {args.slow_seconds:g} s, "
            f"seed {args.seed + 2000}")
    first_coverage_run = next_run
    if args.coverage_runs > 0:
        cols = slow_log(args.robot, args.coverage_runs, args.slow_seconds, args.seed + 3000)
        add(cols, f"coverage set (training only): {args.coverage_runs} slow runs x "
            f"{args.slow_seconds:g} s, seed {args.seed + 3000}")
    if not xs:
        raise ValueError("no training data: give --data, --randomize and/or --slow-runs")
    masks = {k: np.concatenate(v) for k, v in (("settled", ss), ("flight", fs), ("collector", cs),
                                               ("stop", ps), ("cone", cones), ("source_run", rids),
                                               ("source", srcs))}
    runs = np.concatenate(rs)
    masks["train_only"] = runs >= first_coverage_run
    return np.concatenate(xs), np.concatenate(ys), runs, sources, masks


def held_out_runs(estimate: np.ndarray, measured: np.ndarray, rows: np.ndarray,
                  runs: np.ndarray, masks: dict[str, np.ndarray], sources: list[dict]
                  ) -> list[dict]:
    """:func:`metrics.by_run` over the held-out ``rows`` (indices into :func:`gather`'s
    arrays), worst run first, each entry naming its source and its run id there, with the
    share of its squared error at joint stops, in flight and on the friction cone."""
    flags = {"stop": masks["stop"][rows], "flight": masks["flight"][rows],
             "cone": masks["cone"][rows]}
    out = by_run(estimate, measured, runs[rows], flags)
    ids, first = np.unique(runs[rows], return_index=True)
    first_row = {int(r): int(rows[k]) for r, k in zip(ids, first, strict=True)}
    for entry in out:
        i = first_row[int(entry["run"])]
        entry["source"] = sources[int(masks["source"][i])]["source"]
        entry["source_run"] = int(masks["source_run"][i])
    return out


def split(runs: np.ndarray, fraction: float, seed: int, train_only: np.ndarray | None = None
          ) -> tuple[np.ndarray, np.ndarray, str]:
    """Row indices (train, validation): by run ids where known, else the last rows of each
    source (negative ids mark sources without run ids). Rows marked ``train_only`` (the
    coverage runs) always train and take no part in the choice of held-out runs."""
    train, val = [], []
    pool = np.ones(len(runs), dtype=bool) if train_only is None else ~train_only
    known = (runs >= 0) & pool
    ids = np.unique(runs[known])
    how = []
    if len(ids) >= 2:
        rng = np.random.default_rng(seed)
        n_val = max(1, int(round(fraction * len(ids))))
        val_ids = rng.choice(ids, size=n_val, replace=False)
        is_val = np.isin(runs, val_ids) & known
        train.append(np.flatnonzero(known & ~is_val))
        val.append(np.flatnonzero(is_val))
        how.append(f"by run: {len(ids) - n_val} train runs, {n_val} validation runs")
    elif len(ids) == 1:
        rows = np.flatnonzero(known)
        cut = int(len(rows) * (1 - fraction))
        train.append(rows[:cut])
        val.append(rows[cut:])
        how.append("one run: split contiguously in time")
    for src in np.unique(runs[(runs < 0) & pool]):
        rows = np.flatnonzero(runs == src)
        cut = int(len(rows) * (1 - fraction))
        train.append(rows[:cut])
        val.append(rows[cut:])
        how.append("no run ids: split contiguously in time")
    if not pool.all():
        train.append(np.flatnonzero(~pool))
        how.append(f"{len(np.unique(runs[~pool]))} coverage runs in training only")
    return np.concatenate(train), np.concatenate(val), "; ".join(sorted(set(how)))


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The training configuration the options select."""
    cfg = TrainConfig(epochs=args.epochs, lr=args.lr, batch=args.batch,
                      adaptive=not args.fixed_batch, checkpoint=args.checkpoint_loss,
                      schedule=args.schedule,
                      patience=args.patience, target_rmse=args.target_rmse,
                      max_seconds=args.max_seconds, seed=args.seed)
    if args.quick:
        cfg.epochs = min(cfg.epochs, QUICK_EPOCHS)
        cfg.max_seconds = QUICK_SECONDS if cfg.max_seconds <= 0 else cfg.max_seconds
        cfg.batch = max(cfg.batch, QUICK_BATCH)
        cfg.lr = max(cfg.lr, QUICK_LR)
        cfg.adaptive = False
        cfg.schedule = "cosine"
    return cfg


def resolve_profile(args: argparse.Namespace) -> None:
    """Fill the row-selection options left unset: the ``--quick`` profile trains on settled
    stance with the other rows at a small weight, plus its coverage runs; otherwise all rows
    and no coverage runs."""
    if args.train_on is None:
        args.train_on = "stance" if args.quick else "all"
    if args.others_weight is None:
        args.others_weight = QUICK_OTHERS_WEIGHT if args.quick and args.train_on != "all" else 0.0
    elif args.others_weight > 0 and args.train_on == "all":
        raise ValueError("--others-weight weighs the rows --train-on stance|no-landing leaves "
                         "out; with --train-on all every row has weight 1")
    if args.coverage_runs is None:
        args.coverage_runs = QUICK_COVERAGE_RUNS if args.quick else 0
    if args.coverage_runs < 0:
        raise ValueError(f"--coverage-runs {args.coverage_runs}: zero or more runs")


def make_prior(args: argparse.Namespace) -> StaticMap | None:
    """The stage-1 prior the options select (geometry of ``--robot``)."""
    if args.prior == "none":
        return None
    try:
        import grf_rs  # type: ignore[import-not-found]
    except ImportError as exc:
        raise ValueError(f"--prior static-map needs the grf_rs extension ({exc})") from exc
    return StaticMap(prior_spec(grf_rs.Robot.load(args.robot)), weights.STAGE1_FEATURES)


def floored(values: np.ndarray, floor: float | None) -> np.ndarray:
    """Estimates as the exported model gives them: floored at ``floor`` (NaN kept)."""
    return values if floor is None else np.where(values < floor, floor, values)


def _write_outputs(out: Path, model: MLP, metrics: dict, prior: StaticMap | None,
                   floor: float | None) -> Path:
    net = to_format(model)
    net.prior = prior
    net.output_min = floor
    path = weights.save_model(out / "stage1.safetensors", stage1=net,
                              stage1_features=weights.STAGE1_FEATURES,
                              info={"kind": "stage1", **{k: metrics[k] for k in
                                    ("data", "split", "config", "val") if k in metrics}},
                              force=True)
    metrics["model"] = str(path)
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2, default=str) + "\n")
    return path


def run(args: argparse.Namespace) -> int:
    """Train, report, write the outputs."""
    if args.layers < 1 or args.nodes < 1:
        raise ValueError("--layers and --nodes must be positive")
    if args.max_rows < 0:
        raise ValueError(f"--max-rows {args.max_rows}: zero (all rows) or positive")
    t_start = time.perf_counter()
    resolve_profile(args)
    cfg = config_from_args(args).check()  # before the data is read, not after
    if not 0.0 <= args.others_weight <= 1.0:
        raise ValueError(f"--others-weight {args.others_weight}: expected 0..1")
    torch.set_num_threads(max(1, args.threads))
    prior = make_prior(args)
    base_of = prior.numpy if prior is not None else (lambda v: np.zeros(len(v)))
    watch = Watch(args.watch, base_of, args.output_min, args.watch_target)
    x, y, runs, sources, masks = gather(args)
    settled, flight = masks["settled"], masks["flight"]
    i_tr, i_va, how = split(runs, args.val_fraction, args.seed, masks["train_only"])
    if len(i_tr) == 0 or len(i_va) == 0:
        raise ValueError(f"split gives {len(i_tr)} training and {len(i_va)} validation rows")
    max_rows = args.max_rows or (QUICK_TRAIN_ROWS if args.quick else 0)
    if max_rows and len(i_tr) > max_rows:
        rng = np.random.default_rng(args.seed)
        i_tr = np.sort(rng.choice(i_tr, size=max_rows, replace=False))
    if args.quick and len(i_va) > QUICK_VAL_ROWS:
        i_va = i_va[:: max(1, len(i_va) // QUICK_VAL_ROWS)]
    i_va_all = i_va
    w_tr = None
    if args.train_on != "all":
        keep = settled if args.train_on == "stance" else settled | flight
        i_va = i_va[keep[i_va]]
        if args.others_weight > 0:
            w_tr = torch.tensor(np.where(keep[i_tr], 1.0, args.others_weight), dtype=torch.float32)
        else:
            i_tr = i_tr[keep[i_tr]]
        if not keep[i_tr].any() or len(i_va) == 0:
            raise ValueError(f"--train-on {args.train_on}: no rows left (needs a contact column)")
    xt = torch.tensor(x, dtype=torch.float32)
    # With a prior the network learns the residual y - prior(x); predictions add it back.
    base = prior.numpy(x) if prior is not None else np.zeros(len(y))
    i_col = i_va_all[masks["collector"][i_va_all]]
    if len(i_col):
        watch.add(HELDOUT_WATCH, x[i_col], base[i_col], y[i_col])
    yt = torch.tensor(y - base, dtype=torch.float32)
    torch.manual_seed(args.seed)
    model = MLP(14, [args.nodes] * (args.layers - 1), args.activation)
    model.set_normalisation(xt[i_tr], yt[i_tr])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    resume = None
    if args.resume:
        if not ckpt_path.exists():
            raise ValueError(f"{ckpt_path}: no checkpoint to resume from")
        try:
            resume = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises pickle, zip and safetensors errors alike
            raise ValueError(f"{ckpt_path}: not a training checkpoint "
                             f"({type(exc).__name__}: {weights.first_line(exc)})") from exc
        if not isinstance(resume, dict):
            raise ValueError(f"{ckpt_path}: not a training checkpoint")
    metrics: dict = {"data": sources, "split": how, "train_rows": int(len(i_tr)),
                     "val_rows": int(len(i_va)), "config": cfg.to_dict(),
                     "architecture": describe(model), "target": args.target,
                     "data_seconds": time.perf_counter() - t_start}
    try:
        hist = fit(model, xt[i_tr], yt[i_tr], xt[i_va], yt[i_va], cfg, ckpt_path,
                   progress=not args.json or sys.stderr.isatty(), desc="stage 1",
                   resume=resume, features=weights.STAGE1_FEATURES,
                   prior=prior.spec if prior is not None else None, w_train=w_tr,
                   output_min=args.output_min, on_epoch=watch)
    except KeyboardInterrupt:
        if ckpt_path.exists():
            ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
            last = model_from_checkpoint(ckpt)
            pv = floored(predict(last, xt[i_va]) + base[i_va], args.output_min)
            metrics.update({"interrupted": True, "epochs_done": ckpt["epoch"] + 1,
                            "val": scores(pv, y[i_va])})
            path = _write_outputs(out, last, metrics, prior, args.output_min)
            print(f"interrupted: wrote {path} from the last complete epoch "
                  f"({ckpt['epoch'] + 1})", file=sys.stderr)
        raise
    i_va = i_va_all
    pv = floored(predict(model, xt[i_va]) + base[i_va], args.output_min)
    s_va = scores(pv, y[i_va])
    sv, cv = settled[i_va], masks["collector"][i_va]
    metrics.update({"val": s_va, "val_settled_stance": scores(pv[sv], y[i_va][sv]),
                    "val_flight_landing": scores(pv[~sv], y[i_va][~sv]) if (~sv).any() else None,
                    "val_collector_rows": scores(pv[cv], y[i_va][cv]) if cv.any() else None,
                    "train_on": args.train_on, "others_weight": args.others_weight,
                    "output_min": args.output_min,
                    "prior": prior.spec if prior else None,
                    "val_runs": held_out_runs(pv, y[i_va], i_va, runs, masks, sources),
                    "history": hist.to_dict(),
                    "train_seconds": hist.seconds,
                    "seconds": time.perf_counter() - t_start,
                    "epochs_done": len(hist.epochs)})
    if watch.logs:
        metrics["watch"] = watch.summary(hist.epochs)
    path = _write_outputs(out, model, metrics, prior, args.output_min)
    n_plot = min(len(i_va), 10_000)
    plot = estimate_vs_measured(out / "stage1.png", np.arange(n_plot) / 1000.0,
                                y[i_va][:n_plot], {"stage 1": pv[:n_plot]},
                                f"stage 1 on held-out rows ({how}): RMSE {s_va['rmse']:.4g} N")
    curves = training_curves(out / "training.png", {"stage 1": hist.epochs}, "stage-1 training")
    metrics["plots"] = [plot, curves]
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2, default=str) + "\n")
    if args.json:
        print(json.dumps({k: v for k, v in metrics.items() if k != "history"}, default=str))
    else:
        print(f"stage 1 ({describe(model)}), {how}: validation {fmt(s_va)}")
        print(f"{len(hist.epochs)} epochs in {hist.seconds:.1f} s ({hist.stopped}); "
              f"wrote {path}, {out / 'metrics.json'}, {ckpt_path}, {plot}")
        worst = metrics["val_runs"][0] if len(metrics["val_runs"]) > 1 else None
        if worst is not None:
            print(f"worst held-out run: {worst['source']} run {worst['source_run']}, RMSE "
                  f"{worst['rmse']:.4g} N, {100 * worst['share']:.1f} % of the squared error "
                  f"({100 * worst['stop_share']:.1f} % of its own at joint stops, "
                  f"{100 * worst['flight_share']:.1f} % in flight, "
                  f"{100 * worst['cone_share']:.1f} % on the friction cone)")
        for name, w in (metrics.get("watch") or {}).get("logs", {}).items():
            when = (f"below {args.watch_target:g} N after epoch {w['first_epoch_below']} "
                    f"({w['seconds_to_target']:.1f} s)" if w["seconds_to_target"] is not None
                    else f"not below {args.watch_target:g} N")
            print(f"watch {name}: RMSE {w['last_rmse']:.4g} N at the end, {when}")
    return 0 if math.isfinite(s_va["rmse"]) else 1
