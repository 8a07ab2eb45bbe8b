"""Table 4's chosen model (swish, 9 x 32) alone on the paper's protocol, trained far longer than
the sweep's cells: its learning curve, where its validation error lives, and the floor of the
simulated label itself (what no network can fit).

The run is one ``sweep table4`` cell (``argv``), so it is recorded, resumed and timed as the
sweep's are; the paper's figure and schedule come from :mod:`grf_train.paper`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from grf_train import paper

#: The cell: (activation, linear layers, nodes).
CELL = ("swish", 9, 32)
#: The long run's recipe: Algorithm 1 (batch 16, checkpoint 0.1 N^2, x 0.75 and batch x 2 each
#: time the training loss falls below it) with Adam at ``lr``; the batch stops doubling at
#: ``max_batch`` (uncapped, the rule reaches the whole training set within a few dozen epochs,
#: a handful of steps per epoch); the rate decays on a cosine over whichever of ``epochs`` and
#: the time budget runs out first.
RECIPE = {"lr": 1e-3, "batch": paper.ALGORITHM1.batch, "max_batch": 2048, "schedule": "cosine",
          "epochs": 3000}
#: Default time budget of the long run, s.
SECONDS = 3300.0


def argv(sim: Path, seconds: float, rows: int) -> list[str]:
    """The ``grf-train sweep`` command of the long run on the simulated log ``sim``: at most
    ``rows`` training rows (all of them when the log has fewer), ``seconds`` of training."""
    act, layers, nodes = CELL
    return ["sweep", "table4", "--data", str(sim), "--protocol", "paper",
            "--activations", act, "--layers", str(layers), "--nodes", str(nodes),
            "--epochs", str(RECIPE["epochs"]), "--max-seconds", f"{seconds:g}",
            "--max-rows", str(rows), "--lr", f"{RECIPE['lr']:g}", "--batch",
            str(RECIPE["batch"]), "--max-batch", str(RECIPE["max_batch"]),
            "--schedule", str(RECIPE["schedule"])]


def read_curve(row: dict) -> list[dict]:
    """The per-epoch records of a trial (its ``curve`` file: the final JSON, else the live
    JSON lines); empty when neither is there."""
    if not row.get("curve"):
        return []
    path = Path(str(row["curve"]))
    if path.is_file():
        return list(json.loads(path.read_text())["history"]["epochs"])
    live = path.with_suffix(".jsonl")
    if live.is_file():
        return [json.loads(line) for line in live.read_text().splitlines() if line.strip()]
    return []


def curve_points(epochs: list[dict], fractions: tuple[float, ...] = (
        1 / 64, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)) -> list[dict]:
    """The learning curve at fractions of the training time: the epoch reached, its batch and
    rate, training RMSE (N, over the epoch), and the best validation RMSE so far (N)."""
    if not epochs:
        return []
    total = float(epochs[-1]["seconds"])
    out, best = [], math.inf
    k = 0
    for f in fractions:
        while k < len(epochs) and float(epochs[k]["seconds"]) <= f * total + 1e-9:
            best = min(best, float(epochs[k].get("val_mse", math.inf)))
            k += 1
        if k == 0:
            continue
        e = epochs[k - 1]
        out.append({"fraction": f, "epoch": int(e["epoch"]) + 1, "seconds": float(e["seconds"]),
                    "batch": int(e["batch"]), "lr": float(e["lr"]),
                    "train_rmse": math.sqrt(max(float(e["train_mse"]), 0.0)),
                    "val_rmse": math.sqrt(best)})
    return out


def _row_masks(sim: Path, robot: str) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """For the paper split of ``sim``: the validation feature rows, their labels, and masks
    over them: on the friction cone's edge, near a joint stop, the rest."""
    from grf_train.commands.sweep import paper_split
    from grf_train.data import read_log, stage1_features
    from grf_train.rows import away_from_stops, collector_rows, on_friction_cone

    cols = read_log(sim)
    x, y, rows = stage1_features(cols, sim)
    _, i_va = paper_split(collector_rows(cols)[0][rows])
    src = rows[i_va]
    cone = on_friction_cone(cols, robot)[src]
    stops = ~away_from_stops(cols, robot)[src]
    return {"cone": cone, "stops": stops & ~cone, "rest": ~cone & ~stops}, x[i_va], y[i_va]


def breakdown(model: Path, sim: Path, robot: str) -> dict:
    """Where the long run's validation error lives (RMSE N, rows, share of the squared error
    per row class), and the same network in float64 (torch) against the scored float32
    engine, N RMS."""
    import torch

    from grf_train import engine, weights

    masks, x, y = _row_masks(sim, robot)
    est, eng = engine.stage1_rows(model, x)
    err = est - y
    total = float(np.sum(err ** 2))
    parts = {}
    for name, m in masks.items():
        parts[name] = {"rows": int(m.sum()),
                       "rmse": float(np.sqrt(np.mean(err[m] ** 2))) if m.any() else float("nan"),
                       "share": float(np.sum(err[m] ** 2)) / total if total > 0 else 0.0}
    net = weights.load_model(model)["stage1"].double().eval()
    with torch.no_grad():
        f64 = net(torch.tensor(x, dtype=torch.float64)).numpy().reshape(-1)
    return {"rmse": float(np.sqrt(np.mean(err ** 2))), "rows": len(err), "parts": parts,
            "engine": eng, "f64_vs_engine": float(np.sqrt(np.mean((f64 - est) ** 2))),
            "rmse_f64": float(np.sqrt(np.mean((f64 - y) ** 2)))}


def label_floor(sim: Path, robot: str) -> dict:
    """The simulated label's own floor on the collector's rows (N): its tick-to-tick noise (the
    third difference along time, within runs and collector rows, as a white noise's standard
    deviation: median |d3| / 0.6745 / sqrt(20)), leg-model's rigid-body stance GRF against it
    away from the cone and the stops (median and 99th percentile of |difference|; the
    accelerations by central differences), and the float32 spacing at the label's median."""
    from grf_train.data import read_log, run_ids
    from grf_train.results.checks import rigid_stance_error
    from grf_train.rows import away_from_stops, collector_rows, on_friction_cone

    cols = read_log(sim)
    keep, _ = collector_rows(cols)
    run, g = run_ids(cols), cols["grf"]
    ok = keep.copy()
    ok[:3] = False
    for lag in (1, 2, 3):  # the three rows before are of the same run and kept too
        ok[lag:] &= keep[:-lag] & (run[lag:] == run[:-lag])
    d3 = np.zeros_like(g)
    d3[3:] = g[3:] - 3 * g[2:-1] + 3 * g[1:-2] - g[:-3]
    noise = float(np.median(np.abs(d3[ok]))) / 0.6745 / math.sqrt(20.0)
    out = {"noise": noise, "rows": int(keep.sum()),
           "f32_spacing": float(np.spacing(np.float32(np.median(g[keep]))))}
    r = rigid_stance_error(cols, robot)
    if r is not None:
        smooth = keep & away_from_stops(cols, robot) & ~on_friction_cone(cols, robot) \
            & np.isfinite(r)
        out["rigid_median"] = float(np.median(np.abs(r[smooth])))
        out["rigid_p99"] = float(np.percentile(np.abs(r[smooth]), 99))
    return out


def authors_network(peer: Path) -> dict[str, float]:
    """The authors' own trained stage-1 network (``peer/author-stage1-model1.pt``, their 9 x 32
    swish) on their RaiSim validation sets (``raisim-valid1/2.csv`` in ``peer``): RMSE (N) by
    set name, float64; the sets that are missing are left out."""
    import torch

    from grf_train.data import read_raisim
    from grf_train.weights import convert_torchscript

    pt = peer / "author-stage1-model1.pt"
    if not pt.is_file():
        return {}
    net = convert_torchscript(pt).double().eval()
    out = {}
    for name in ("valid1", "valid2"):
        csv = peer / f"raisim-{name}.csv"
        if csv.is_file():
            x, y = read_raisim(csv)
            with torch.no_grad():
                est = net(torch.tensor(x, dtype=torch.float64)).numpy().reshape(-1)
            out[name] = float(np.sqrt(np.mean((est - y) ** 2)))
    return out


def section(row: dict | None, curve: list[dict], parts: dict | None, floor: dict | None,
            budget_s: float, authors: dict[str, float] | None = None) -> str:
    """Markdown: the long run beside the paper's figure, its learning curve, where its error
    lives and the label's floor."""
    chosen = next(r for r in paper.TABLE4 if r.model == paper.CHOSEN_MODEL)
    a1 = paper.ALGORITHM1
    head = (f"### Model {chosen.model} alone, trained longer\n\n"
            f"Swish 9 x 32 on the paper's protocol (the same collector rows and random 10 % "
            f"as above, all the training rows), Algorithm 1 (Adam at {RECIPE['lr']:g}, batch "
            f"{a1.batch}, checkpoint {a1.checkpoint:g} N^2, x {a1.checkpoint_factor:g} and batch "
            f"x {a1.batch_factor} each time the loss falls below it) with the batch capped at "
            f"{RECIPE['max_batch']} and the learning rate on a cosine decay over the time "
            f"budget ({budget_s:g} s: `--model15-seconds`).")
    if row is None:
        return head + " Not run.\n"
    rmse = float(row["rmse_n"])
    epochs, rows = int(row["epochs"]), int(row.get("train_rows") or 0)
    passes = epochs * rows
    theirs = a1.epochs * round(paper.SAMPLES * (1 - paper.VALID_FRACTION))
    ratio = rmse / chosen.rmse
    out = [head, "",
           f"Ours: **{rmse:.3g} N** against the paper's {paper.printed(chosen.rmse)} N "
           f"({ratio:,.1f}x; {'within' if ratio <= 10 else 'not within'} 10x, which is "
           f"{paper.printed(10 * chosen.rmse)} N), after {epochs} epochs in "
           f"{float(row['train_s']):.0f} s on {rows:,} training rows: {passes / 1e6:,.0f} M "
           f"row passes against the paper's {a1.epochs} epochs of "
           f"{round(paper.SAMPLES * (1 - paper.VALID_FRACTION)):,} rows, "
           f"{theirs / 1e6:,.0f} M. The best epoch by validation RMSE is kept (as every sweep "
           "cell does).", ""]
    pts = curve_points(curve)
    if pts:
        out += ["| share of the budget | epoch | time (s) | batch | learning rate | training "
                "RMSE (N) | best validation RMSE so far (N) |", "|---|---|---|---|---|---|---|"]
        out += [f"| {p['fraction']:.3g} | {p['epoch']} | {p['seconds']:.0f} | {p['batch']} | "
                f"{p['lr']:.2g} | {p['train_rmse']:.3g} | {p['val_rmse']:.3g} |" for p in pts]
        half = next((p for p in pts if p["fraction"] == 0.5), None)
        if half is not None and half["val_rmse"] > 0:
            gain = half["val_rmse"] / pts[-1]["val_rmse"]
            need = math.log(max(rmse / (10 * chosen.rmse), 1.0)) / math.log(gain) \
                if gain > 1 else math.inf
            out += ["", f"The second half of the budget took the best validation RMSE down "
                        f"{gain:.3g}x"
                    + ("." if rmse <= 10 * chosen.rmse else
                       "; if every doubling of the budget gained as much (an extrapolation, "
                       "not a bound), 10x of the paper's figure would need "
                       + (f"about {need:.1f} more doublings ({2 ** need:,.0f}x this budget)."
                          if math.isfinite(need) else "more than any number of doublings."))]
    if parts:
        names = {"cone": "foot on the friction cone's edge (sliding)",
                 "stops": "near a joint stop", "rest": "the rest"}
        out += ["", "Where its validation error lives: " + "; ".join(
            f"{names[k]}: {v['rmse']:.3g} N over {v['rows']:,} rows, "
            f"{100 * v['share']:.0f} % of the squared error" for k, v in parts["parts"].items()
            if v["rows"]) + f". The same weights in float64 (torch) score {parts['rmse_f64']:.3g} N"
            f" (they differ from the float32 engine by {parts['f64_vs_engine']:.2g} N RMS)."]
    if floor:
        rigid = (f"; leg-model's rigid-body stance GRF on the logged states differs from it by "
                 f"{floor['rigid_median']:.2g} N (median; 99th percentile "
                 f"{floor['rigid_p99']:.2g} N) away from the cone and the stops, a smooth "
                 "offset a network can learn" if "rigid_median" in floor else "")
        out += ["", f"The label's floor: on the collector's rows its tick-to-tick noise is "
                    f"{floor['noise']:.2g} N (third difference in time, as a white noise's "
                    f"standard deviation), {floor['noise'] / chosen.rmse:.2g}x the paper's "
                    f"figure{rigid}; float32 resolves {floor['f32_spacing']:.2g} N at the "
                    "label's median. "
                + ("Neither stops a network at 10x of the paper's figure."
                   if max(floor["noise"], floor["f32_spacing"]) < 10 * chosen.rmse else
                   "That is above 10x of the paper's figure: no network fits below it.")]
    if authors:
        out += ["", "For scale, the authors' own trained network of this shape "
                    "(`../shared/peer/author-stage1-model1.pt`) on their RaiSim validation sets: "
                + ", ".join(f"{k} {v:.2g} N ({v / chosen.rmse:,.0f}x their Table 4 figure)"
                            for k, v in authors.items())
                + " (valid1 nearly static, valid2 moving; whole runs, not rows drawn at random "
                  "among the training rows)."]
    return "\n".join(out) + "\n"
