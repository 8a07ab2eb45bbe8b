"""``grf-train compare``: the paper's Table 6 on our data.

RMSE and R^2 of the naive stage-1 network, the two-stage network (stage 1 + Sim2Real bridge,
where a bridge is given), the sliding-mode observer and the generalized-momentum observer
(``grf_rs.Observer``, Rust, on the robot's analytic dynamics) against the measured GRF of one
log, plus a plot of all of them. All estimators are scored on the same rows: rows where every
estimator is valid, after ``--skip`` seconds of each run (observer convergence, network
histories).

Without ``--model`` the stage-1 network comes from ``train-stage1 --quick`` on a log simulated
for the same robot (``--robot``; a different seed than any evaluation log), written to
``--work`` so that the next run can reuse it with ``--model`` (without ``--work``: a temporary
folder that keeps the model and its metrics, not the simulated log).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from grf_train import paper
from grf_train.data import LOG_COLUMNS, DataError, read_log, run_ids, run_segments
from grf_train.metrics import scores

NAME = "compare"
HELP = "Table 6: learned estimators against the SMO and the momentum observer on one log"

#: The paper's Table 6 (An & Lee 2023, ``grf_train.paper``), for reference in the printed table.
PAPER = dict(paper.TABLE6)
LABELS = {"stage1": "naive stage 1", "two_stage": "two-stage (stage 1 + bridge)",
          "smo": "sliding-mode observer", "momentum": "momentum observer"}
QUICK_SAMPLES = 120_000
STAGE1_HISTORY = 40  # rows (1 kHz) before the stage-1 features are complete
SETTLE = 0.2  # s after a flight phase before rows count as settled stance


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line options."""
    parser.add_argument("--data", required=True, help="measured log (.csv/.npz, leg-log format)")
    parser.add_argument("--model", default=None,
                        help="stage-1 weights (.safetensors; may hold a bridge too). "
                        "Default: a --quick stage-1 training on --robot")
    parser.add_argument("--bridge", default=None,
                        help="bridge weights (.safetensors) applied to the stage-1 series")
    parser.add_argument("--robot", default="default",
                        help="robot the observers model and the quick training simulates: "
                        "default | seed | authors | FILE.toml (default: default)")
    parser.add_argument("--target", default="grf", choices=["grf", "grf_true"],
                        help="column scored against (default: grf, the measured GRF)")
    parser.add_argument("--skip", type=float, default=0.5,
                        help="seconds left out at the start of each run (default 0.5)")
    parser.add_argument("--momentum-bandwidth", type=float, default=None,
                        help="momentum observer bandwidth K, 1/s (default: the observer's)")
    parser.add_argument("--smo-rate", type=float, default=None,
                        help="SMO bound on the external-torque rate, N m/s (sets k1, k2)")
    parser.add_argument("--smo-boundary", type=float, default=None,
                        help="SMO boundary layer, N m s (default: the observer's 1e-3; about "
                        "1e-2 suits logs with quantized joint rates such as driver logs)")
    parser.add_argument("--work", default=None,
                        help="directory for the quick stage-1 training (default: a temp dir)")
    parser.add_argument("--quick-samples", type=int, default=QUICK_SAMPLES,
                        help=f"samples simulated for the quick training (default {QUICK_SAMPLES})")
    parser.add_argument("--seed", type=int, default=12345, help="seed of the quick training data")
    parser.add_argument("--plot", default=None, help="write the comparison plot (PNG) here")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object: {estimator: {rmse, r2, ...}}")


def _grf_rs():  # noqa: ANN202 - the extension module
    try:
        import grf_rs  # type: ignore[import-not-found]
    except ImportError as exc:
        raise ValueError(f"compare needs the grf_rs extension ({exc})") from exc
    return grf_rs


def quick_stage1(args: argparse.Namespace) -> Path:
    """Simulate a training log for ``--robot`` and run ``train-stage1 --quick`` on it."""
    grf_rs = _grf_rs()
    if not hasattr(grf_rs, "simulate"):
        raise ValueError("without --model, compare needs grf_rs.simulate for the quick training")
    from grf_train.commands import train_stage1

    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="grf-compare-"))
    work.mkdir(parents=True, exist_ok=True)
    robot = grf_rs.Robot.load(args.robot) if hasattr(grf_rs, "Robot") else args.robot
    print(f"compare: simulating {args.quick_samples} samples on robot {args.robot!r} for a "
          f"quick stage-1 training in {work}", file=sys.stderr)
    cols = grf_rs.simulate(robot, "sine-grid", args.quick_samples, args.seed)
    data = work / "train.npz"
    np.savez(data, **{k: np.asarray(v, dtype=np.float64) for k, v in cols.items()})
    parser = argparse.ArgumentParser()
    train_stage1.add_arguments(parser)
    # The data's robot sets the prior's geometry and the joint stops; no coverage runs: the
    # comparison is on this robot's own motions.
    targs = parser.parse_args(["--data", str(data), "--out", str(work / "stage1"), "--quick",
                               "--seed", str(args.seed), "--robot", args.robot,
                               "--coverage-runs", "0"])
    with contextlib.redirect_stdout(sys.stderr):
        code = train_stage1.run(targs)
    if code != 0:
        raise ValueError(f"quick stage-1 training failed (exit {code}); see {work}")
    if not args.work:
        data.unlink()  # the simulated log is most of the temporary folder's size (14 MB)
    model = work / "stage1" / "stage1.safetensors"
    print(f"compare: quick stage-1 model {model} (reuse with --model)", file=sys.stderr)
    return model


def learned(args: argparse.Namespace, model: Path, cols: dict[str, np.ndarray]
            ) -> dict[str, np.ndarray]:
    """Stage-1 and two-stage series (NaN where invalid), computed per run."""
    from grf_train import engine, weights

    n = len(cols["t"])
    out = {"stage1": np.full(n, np.nan)}
    has_bridge = args.bridge is not None or weights.load_model(model)["bridge"] is not None
    if has_bridge:
        out["two_stage"] = np.full(n, np.nan)
    for a, b in run_segments(run_ids(cols)):
        seg = {k: cols[k][a:b] for k in LOG_COLUMNS}
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "run.npz"
            np.savez(path, **seg)
            res, _ = engine.estimate_log(model, path, seg)
        s1 = np.asarray(res["stage1"], dtype=np.float64).copy()
        s1[:STAGE1_HISTORY] = np.nan  # stage-1 lags reach 40 ms back
        out["stage1"][a:b] = s1
        if args.bridge is not None:
            if b - a > STAGE1_HISTORY:
                br, valid, _ = engine.bridge_series(args.bridge, s1[STAGE1_HISTORY:])
                out["two_stage"][a + STAGE1_HISTORY:b] = np.where(valid, br, np.nan)
        elif has_bridge:
            out["two_stage"][a:b] = np.where(res["valid"], res["bridged"], np.nan)
    return out


def observers(args: argparse.Namespace, cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """SMO and momentum observer series (NaN where invalid), restarted at each run."""
    grf_rs = _grf_rs()
    if not hasattr(grf_rs, "Observer"):
        raise ValueError("this build of grf_rs has no Observer")
    gains = {"smo": {}, "momentum": {}}
    if args.momentum_bandwidth is not None:
        gains["momentum"]["bandwidth"] = args.momentum_bandwidth
    if args.smo_rate is not None:
        gains["smo"]["rate_bound"] = args.smo_rate
    if args.smo_boundary is not None:
        gains["smo"]["boundary"] = args.smo_boundary
    n = len(cols["t"])
    out = {}
    for kind in ("smo", "momentum"):
        obs = grf_rs.Observer(kind, args.robot, **gains[kind])
        series = np.full(n, np.nan)
        for a, b in run_segments(run_ids(cols)):
            seg = {k: cols[k][a:b] for k in ("q1", "q2", "dq1", "dq2", "tau1", "tau2")}
            series[a:b] = obs.estimate_log(seg)
        out[kind] = series
    return out


def common_mask(cols: dict[str, np.ndarray], series: dict[str, np.ndarray], skip: float
                ) -> np.ndarray:
    """Rows scored: every estimator finite, more than ``skip`` s into its run."""
    n = len(cols["t"])
    mask = np.ones(n, dtype=bool)
    for a, b in run_segments(run_ids(cols)):
        t0 = cols["t"][a]
        mask[a:b] &= cols["t"][a:b] - t0 >= skip
    for v in series.values():
        mask &= np.isfinite(v)
    return mask


def settled_stance(cols: dict[str, np.ndarray], after: float = SETTLE) -> np.ndarray | None:
    """Rows in contact and at least ``after`` s after the last flight row of their run (no
    landing transient), or ``None`` when the log has no ``contact`` column."""
    if "contact" not in cols:
        return None
    flight = cols["contact"] < 0.5
    out = np.zeros(len(flight), dtype=bool)
    window = max(1, int(round(after * 1000.0)))
    for a, b in run_segments(run_ids(cols)):
        f = flight[a:b].astype(np.float64)
        recent = np.convolve(f, np.ones(window))[: b - a] > 0
        out[a:b] = ~recent
    return out


def table(results: dict[str, dict], log: str, rows: int) -> str:
    """The Table 6 kind of text table."""
    stance = all("stance" in s for s in results.values())
    head = f"{'estimator':32s} {'RMSE (N)':>10s} {'R^2':>8s} {'bias (N)':>9s} {'max (N)':>9s}"
    if stance:
        head += f" {'stance RMSE':>12s} {'stance R^2':>11s}"
    lines = [f"GRF estimators on {log} ({rows} rows scored)", "", head]
    for key, s in results.items():
        line = (f"{LABELS.get(key, key):32s} {s['rmse']:10.4f} {s['r2']:8.4f} "
                f"{s['bias']:9.3f} {s['max_error']:9.3f}")
        if stance:
            line += f" {s['stance']['rmse']:12.4f} {s['stance']['r2']:11.4f}"
        lines.append(line)
    lines.append("")
    if stance:
        n = next(iter(results.values()))["stance"]["n"]
        lines.append(f"stance: {n} rows in contact at least {SETTLE * 1000:.0f} ms after the "
                     "last flight (no landing transient)")
    (ts_rmse, ts_r2), (smo_rmse, _) = PAPER["two_stage"], PAPER["smo"]
    lines.append(f"paper (An & Lee 2023, Table 6, real robot): two-stage RMSE {ts_rmse:g} N, "
                 f"R^2 {ts_r2:g}; SMO RMSE {smo_rmse:g} N")
    return "\n".join(lines)


def plot(path: str, cols: dict[str, np.ndarray], measured: np.ndarray, mask: np.ndarray,
         stance: np.ndarray | None, series: dict[str, np.ndarray], results: dict[str, dict],
         title: str) -> None:
    """Two panels (PNG): the whole log (vertical axis clipped to the stance range; landing spikes
    run off the top) and a 3 s zoom on the settled-stance window with the largest GRF swing."""
    import matplotlib.pyplot as plt

    from grf_train.plots import save_figure  # sets the Agg backend

    t = cols["t"]
    ok = mask & (stance if stance is not None else True)
    fig, axes = plt.subplots(2, 1, figsize=(11, 7))
    colours = {"stage1": "tab:orange", "two_stage": "tab:purple", "smo": "tab:blue",
               "momentum": "tab:green"}
    lo, hi = np.percentile(measured[ok], [0.5, 99.5]) if ok.any() else (0.0, 1.0)
    pad = 0.2 * (hi - lo) + 1.0
    step = max(1, len(t) // 20000)
    w = 3000
    if ok.sum() > w:
        okc = np.convolve(ok.astype(np.float64), np.ones(w), mode="valid") >= w
        cand = np.flatnonzero(okc)[:: max(1, len(np.flatnonzero(okc)) // 200)]
        start = max(cand, key=lambda i: np.ptp(measured[i:i + w])) if len(cand) else 0
    else:
        start = 0
    zoom = slice(start, min(len(t), start + w))
    for ax, sl, st, name in ((axes[0], slice(None), step, "whole log"),
                             (axes[1], zoom, 1, "3 s of settled stance")):
        ax.plot(t[sl][::st], measured[sl][::st], color="black", lw=1.0, label="measured")
        for key in results:
            ax.plot(t[sl][::st], np.where(mask, series[key], np.nan)[sl][::st], lw=0.8,
                    color=colours[key], alpha=0.85,
                    label=f"{LABELS[key]} (RMSE {results[key]['rmse']:.3g} N)")
        ax.set_ylim(lo - pad, hi + pad)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("vertical GRF (N)")
        ax.set_title(f"{title}: {name}")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def _finite_or_null(obj: object) -> object:
    """NaN and infinities become ``null`` so that the output is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def load(path: str) -> dict[str, np.ndarray]:
    """The log's columns. Optional columns may hold NaN (driver exports write ``nan`` where an
    estimator was absent); the shared reader rejects that, so CSV logs then fall back to a plain
    numeric read that still requires the measured-log columns to be finite."""
    try:
        return read_log(path)
    except DataError as exc:
        if not str(path).endswith(".csv") or not any(f"'{c}'" in str(exc) for c in _optional(path)):
            raise
    table = np.genfromtxt(path, delimiter=",", names=True, dtype=np.float64)
    cols = {name: np.asarray(table[name], dtype=np.float64).reshape(-1)
            for name in table.dtype.names}
    for name in LOG_COLUMNS:
        if name not in cols:
            raise DataError(path, f"missing column {name!r}", column=name)
        bad = ~np.isfinite(cols[name])
        if bad.any():
            raise DataError(path, "non-finite value", row=int(np.flatnonzero(bad)[0]) + 1,
                            column=repr(name))
    return cols


def _optional(path: str) -> list[str]:
    """Header names of a CSV log beyond the eight measured-log columns."""
    with open(path, errors="replace") as f:
        names = [c.strip() for c in f.readline().split(",")]
    return [n for n in names if n not in LOG_COLUMNS]


def run(args: argparse.Namespace) -> int:
    """Score all estimators on one log and report."""
    if not args.skip >= 0:  # also refuses NaN
        raise ValueError(f"--skip {args.skip} s: zero or positive")
    if args.quick_samples < 1:
        raise ValueError(f"--quick-samples {args.quick_samples}: at least 1")
    cols = load(args.data)
    if args.target not in cols:
        raise ValueError(f"{args.data}: no column {args.target!r}")
    measured = cols[args.target]
    model = Path(args.model) if args.model else quick_stage1(args)
    series = learned(args, model, cols)
    series.update(observers(args, cols))
    mask = common_mask(cols, series, args.skip)
    if not mask.any():
        raise ValueError(f"{args.data}: no row where every estimator is valid after "
                         f"--skip {args.skip} s")
    stance = settled_stance(cols)
    results = {}
    for key in ("stage1", "two_stage", "smo", "momentum"):
        if key in series:
            s = scores(series[key][mask], measured[mask])
            results[key] = {"rmse": s["rmse"], "r2": s["r2"], "mse": s["mse"],
                            "bias": s["bias"], "max_error": s["max_error"], "n": s["n"]}
            if stance is not None and (mask & stance).any():
                m = mask & stance
                st = scores(series[key][m], measured[m])
                results[key]["stance"] = {"rmse": st["rmse"], "r2": st["r2"], "n": st["n"]}
    results["stage1"]["model"] = str(model)
    if args.plot:
        plot(args.plot, cols, measured, mask, stance, series, results,
             f"{Path(args.data).name}")
    if args.json:
        print(json.dumps(_finite_or_null(results)))
    else:
        print(table(results, args.data, int(mask.sum())))
        if args.plot:
            print(f"plot: {args.plot}")
    return 0
