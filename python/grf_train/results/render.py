"""The markdown of ``docs/results.md``: tables, sentences and sections from the steps'
metrics."""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
from pathlib import Path

from grf_train import paper
from grf_train.chatter import landing_share
from grf_train.commands.train_bridge import PAPER_MSE
from grf_train.commands.train_stage1 import HELDOUT_WATCH


def _copy_fig(src: str | Path, figs: Path) -> str:
    src = Path(src)
    figs.mkdir(parents=True, exist_ok=True)
    dst = figs / src.name
    if src.resolve() != dst.resolve():
        shutil.copyfile(src, dst)
    return f"results/{dst.name}"


def _at_epoch(epoch: int | None, seconds: float | None) -> str:
    return "not reached" if epoch is None else f"epoch {epoch}, {seconds:.0f} s"


def worst_run_sentence(s1: dict, what: str = "runs") -> str:
    """Markdown (with a leading space): how much of the held-out squared error one of the
    ``what`` holds, what share of that run's is at joint stops and in flight, and the other
    runs' whole-run RMSE; empty without per-run scores (``val_runs``) or with a single
    held-out run."""
    runs = s1.get("val_runs") or []
    if len(runs) < 2:
        return ""
    w, rest = runs[0], runs[1:]
    n = sum(r["rows"] for r in rest)
    rmse = math.sqrt(sum(r["rmse"] ** 2 * r["rows"] for r in rest) / n)
    below = sum(r["rmse"] < 0.01 for r in rest)
    pct = 100 * w["share"]
    held = f"{pct:.2f} % of it" if pct < 99.995 else f"all but {100 - pct:.1g} % of it"
    cone = (f", and {100 * w['cone_share']:.1f} % with the foot force on the friction cone's "
            f"edge ({w['cone_rows']} rows: the foot slides, or rests where it stopped)"
            if w.get("cone_rows") else "")
    return (f" One of the {len(runs)} {what} holds {held}: run "
            f"{w['source_run']} of `{Path(w['source']).name}`, RMSE {w['rmse']:.4g} N over "
            f"{w['rows']} rows, {100 * w['stop_share']:.1f} % of its own squared error at a "
            f"joint stop ({w['stop_rows']} rows) and {100 * w['flight_share']:.1f} % in flight "
            f"({w['flight_rows']} rows; a stop's reaction torque is not in the motor torques)"
            f"{cone}. "
            f"The other {len(rest)} runs, whole: {rmse:.4g} N over {n} rows ({below} of them "
            f"below 0.01 N; the worst {rest[0]['rmse']:.4g} N).")


def watch_sentence(s1: dict, name: str, label: str) -> str:
    """Markdown sentence: when a stage-1 run's watched set ``name`` (``metrics["watch"]``) first
    went below the target, and from which epoch it stayed there."""
    w = s1["watch"]["logs"][name]
    return (f"Time to reach RMSE < {s1['watch']['target_rmse']:g} N on {label} (scored after "
            f"every epoch, {w['rows']} rows): first below at "
            f"{_at_epoch(w['first_epoch_below'], w['seconds_to_target'])} of training, below for "
            f"good from {_at_epoch(w['stays_below_from_epoch'], w['seconds_to_stay_below'])}; "
            f"{w['last_rmse']:.4g} N at the end.")


def quick_section(quick: tuple[dict, dict]) -> list[str]:
    """Markdown: the ``--quick`` profile (the acceptance form) on the same data."""
    q, evals = quick
    coverage = [d["source"] for d in q.get("data", [])
                if str(d.get("source", "")).startswith("coverage set")]
    drawn = f"; drawn from the sine grid and the {coverage[0]}" if coverage else ""
    out = ["### The `--quick` profile", "",
           f"`grf-train {' '.join(q.get('argv', []))}` on the same sine grid: "
           f"{q['train_rows']} training rows ({q.get('train_on', 'all')}, the rest at loss "
           f"weight {q.get('others_weight', 0):g}{drawn}), {q['epochs_done']} epochs, "
           f"{q['train_seconds']:.0f} s of training, {q['seconds']:.0f} s for the whole "
           "command (its held-out runs: its own 90/10 run split of the sine grid, "
           "every few rows).", "",
           "| evaluation | rows | RMSE (N) | max error (N) | n |", "|---|---|---|---|---|"]
    for name, e in [("held-out runs", {"settled_stance": q.get("val_settled_stance"),
                                       **q["val"]}), *evals.items()]:
        for key, part in ((None, "all"), ("settled_stance", "settled stance")):
            st = e if key is None else e.get(key)
            if st and (key is None or st["n"] != e["n"]):
                out.append(f"| {name} | {part} | {st['rmse']:.4g} | {st['max_error']:.4g} | "
                           f"{st['n']} |")
    if (q.get("watch") or {}).get("logs", {}).get(HELDOUT_WATCH):
        out += ["", watch_sentence(q, HELDOUT_WATCH, "its held-out runs' collector rows")]
    if q.get("val_flight_landing") is None:
        out += ["", "None of its held-out runs leaves the ground, so their rows are all settled "
                "stance; held-out runs with flight and landings score as in the main table's "
                "flight/landing rows."]
    # the targets, N
    targets = {"held-out runs": 0.01, "cubic": 0.01, "raisim-valid1": 0.05, "raisim-valid2": 0.05}
    scored = {"held-out runs": q["val"], **evals}
    met = [m for m, bound in targets.items() if m in scored and scored[m]["rmse"] < bound]
    if met:
        out += ["", f"Targets this profile reaches in {q['seconds']:.0f} s: "
                + ", ".join(f"{m} ({scored[m]['rmse']:.2g} N, target < {targets[m]:g} N)"
                            for m in met) + "."]
    return out + [""]


def ablation(s1: dict, evals: dict, plain: dict, plain_evals: dict) -> list[str]:
    """Markdown: the static-map prior against the same recipe without it (settled-stance RMSE
    where a set has flight rows, else all rows)."""
    spec = s1.get("prior")
    out = ["### Static-map prior", "",
           "The network above learns the GRF minus the static stance map "
           "`fz = [-J^-T tau]_z` of the robot's geometry "
           f"(`{json.dumps(spec)}`), and the exported file adds the map back "
           "(`stage1.prior`, docs/weights-format.md; computed in grf-infer next to the MLP). "
           "In settled stance the map carries almost all of the GRF, so the network's "
           "target is far smaller than the GRF itself. Same data, recipe and budget without "
           "the prior (`--prior none`, the paper's plain network):", "",
           "| evaluation | rows | RMSE with prior (N) | RMSE plain (N) | ratio |",
           "|---|---|---|---|---|"]

    def pick(e: dict) -> tuple[str, dict]:
        st = e.get("settled_stance") or e.get("val_settled_stance")
        return ("settled stance", st) if st else ("all", e)

    pairs = [("held-out runs", {"settled_stance": s1.get("val_settled_stance"), **s1["val"]},
              {"settled_stance": plain.get("val_settled_stance"), **plain["val"]})]
    pairs += [(k, evals[k], plain_evals[k]) for k in evals if k in plain_evals]
    for name, a, b in pairs:
        part, ea = pick(a)
        _, eb = pick(b)
        ratio = eb["rmse"] / ea["rmse"] if ea["rmse"] > 0 else float("nan")
        out.append(f"| {name} | {part} | {ea['rmse']:.4g} | {eb['rmse']:.4g} | {ratio:.1f}x |")
    out += ["", f"Plain network: {plain['epochs_done']} epochs in {plain['train_seconds']:.0f} s.",
            ""]
    return out



def init_table(default_csv: Path, variance_csv: Path) -> str:
    """Markdown rows comparing the Table 4 cells of ``variance_csv`` (``--init variance``) with
    the same cells of ``default_csv`` (nn.Linear's default init)."""
    def rows(path: Path) -> dict[tuple[str, int, int], dict[str, str]]:
        with path.open(newline="") as f:
            return {(r["activation"], int(r["layers"]), int(r["nodes"])): r
                    for r in csv.DictReader(f)}
    base, var = rows(default_csv), rows(variance_csv)
    out = ["| activation | linear layers | nodes | RMSE, default init (N) | "
           "RMSE, variance init (N) | epochs | train (s) |", "|---|---|---|---|---|---|---|"]
    for (act, layers, nodes), v in sorted(var.items()):
        b = base.get((act, layers, nodes))
        before = f"{float(b['rmse_n']):.4g}" if b else "-"
        out.append(f"| {act} | {layers} | {nodes} | {before} | {float(v['rmse_n']):.4g} | "
                   f"{v['epochs']} | {float(v['train_s']):.0f} |")
    return "\n".join(out) + "\n"


def render(args: argparse.Namespace, s1: dict, evals: dict, br: dict, sweeps: dict[str, str],
           figs: Path, plain: tuple[dict, dict] | None = None,
           quick: tuple[dict, dict] | None = None) -> str:
    """The markdown text of the results section."""
    v = s1["val"]
    hist = s1.get("history", {})
    t_target = hist.get("seconds_to_target")
    cmd = " ".join(s1.get("argv", []))
    lines = ["# Results", "",
             "Regenerated by `.venv/bin/python -m grf_train.results"
             + (" --sweep-profile full" if args.sweep_profile == "full" else "")
             + "` (figures measured on a "
             "shared 2-core machine under load; wall times are indicative).", "",
             "## Stage 1 in simulation", "",
             f"Robot `{args.robot}`, training data: "
             + "; ".join(f"{d['source']} ({d['feature_rows']} rows)" for d in s1["data"])
             + f". Architecture {s1['architecture']}, {s1['split']}, trained on "
             f"{s1.get('train_on', 'all')} rows (the rest at loss weight "
             f"{s1.get('others_weight', 0):g}; {s1['train_rows']} rows), "
             f"{s1['epochs_done']} epochs in {s1['train_seconds']:.0f} s "
             f"(stopped: {hist.get('stopped', '?')}).", "",
             f"Command: `grf-train {cmd}`.", "",
             "This recipe is not the paper's schedule (Algorithm 1, batch 16 from a 0.1 N^2 "
             "checkpoint, still the `train-stage1` default): a fixed batch of 1024 with a cosine "
             "learning-rate decay reaches a lower error in minutes here, where batch 16 takes "
             "minutes per epoch. The slow runs (`grf_train.slowset`: holds, 2-50 mm sines "
             "at 0.05-1 Hz, 0.5-3 s cubic moves over 0.08-0.40 m) cover the near-static, "
             "low-height poses of the RaiSim sets that the sine grid (down to 0.09 m, up to "
             "20 rad/s, about 5 % flight) leaves thin. Settled stance sets the fit; the other rows "
             "(flight, the 100 ms after a touch-down, joint stops) are trained on at a loss "
             "weight of 1e-5: at full weight their impact spikes (about 2 kN at most with the "
             "1000 Hz contact), which 20 ms feature lags cannot resolve, dominate the loss; left "
             "out entirely, the network says nothing useful in flight (CHANGELOG.md has the "
             "figures that chose the weight). The exported estimate is also floored at 0 N "
             "(`stage1.output_min`, a point foot only pushes).", "",
             "Rows: *settled stance* = in contact with no flight in the previous 100 ms and "
             "no joint at its stop (within 0.02 rad of a limit of the robot file, from 5 ms "
             "before to 40 ms after; a stop's reaction torque is not in the motor torques, so "
             "no torque-based estimator sees it: on this robot a crouch onto the knee stop "
             "makes 100-300 N spikes); *flight/landing* = the rest (flight phases, the 100 ms "
             "after each touch-down, joint stops); *collector rows* = the rows the authors' RaiSim "
             "data collector would have kept (each run up to its first flight, GRF above 80 N "
             "or knee-torque step above 1 N m; below the table); *friction cone* = the settled-"
             "stance rows whose foot force is on the friction cone's edge (|grf_x| at least 0.99 "
             "times the robot file's `foot_friction` times the GRF; `evaluate --robot`'s "
             "`friction_cone`): the foot slides, or rests where it stopped sliding, as in deep "
             "crouches where the joint PD presses it sideways. The total is over all rows.", "",
             "| evaluation | rows | RMSE (N) | R^2 | max error (N) | bias (N) | n | paper |",
             "|---|---|---|---|---|---|---|---|"]

    def row(name: str, part: str, e: dict, paper: str = "") -> str:
        return (f"| {name} | {part} | {e['rmse']:.4g} | {e['r2']:.6f} | {e['max_error']:.4g} | "
                f"{e.get('bias', float('nan')):+.4f} | {e['n']} | {paper} |")

    lines.append(row("held-out runs (validation split)", "all", v,
                     f"{paper.printed(paper.table4_cell('swish', 9, 32).rmse)} "
                     "(its validation rows)"))
    for key, part in (("val_settled_stance", "settled stance"),
                      ("val_flight_landing", "flight/landing"),
                      ("val_collector_rows", "collector rows")):
        if s1.get(key):
            lines.append(row("held-out runs (validation split)", part, s1[key]))
    cited = {"cubic": f"< {paper.CUBIC_RMSE_BOUND:g}", "raisim-valid1": "0.0006 (authors' network)",
             "raisim-valid2": "0.0025 (authors' network)"}
    for name, e in evals.items():
        lines.append(row(name, "all", e, cited.get(name, "-")))
        for key, part in (("settled_stance", "settled stance"),
                          ("flight_landing", "flight/landing"),
                          ("collector_rows", "collector rows"),
                          ("friction_cone", "friction cone (of settled stance)")):
            st = e.get(key)
            if st and st["n"] != e["n"]:
                lines.append(row(name, part, st))
    if t_target:
        lines += ["", f"Time to reach RMSE < 0.01 N on held-out runs: {t_target:.0f} s."]
    else:
        share = landing_share(s1)
        why = (f"; the flight/landing rows hold {100 * share:.0f} % of its squared error"
               if share else "")
        lines += ["", "Held-out runs, all rows: not below 0.01 N "
                  f"({s1['val']['rmse']:.4g} N at the end{why})." + worst_run_sentence(s1)]

    watched = (s1.get("watch") or {}).get("logs", {})
    if watched.get(HELDOUT_WATCH):
        lines += [watch_sentence(s1, HELDOUT_WATCH, "the held-out runs' collector rows")]
    if watched.get("cubic"):
        lines += [watch_sentence(s1, "cubic", "the cubic moves, watched with `--watch`")
                  + " The static-map prior carries most of the GRF from the start."]
    lines += [""]
    for note in (s1.get("error_budget"), s1.get("pd_chatter")):
        if note:
            lines += [note, ""]
    if plain is not None:
        lines += ablation(s1, evals, *plain)
    if s1.get("armature"):
        lines += [s1["armature"]]
    if quick is not None:
        lines += quick_section(quick)
    for name, e in evals.items():
        if e.get("plot"):
            lines.append(f"![{name}]({_copy_fig(e['plot'], figs)})")
    c, r = br["contiguous"], br.get("random", {})
    lines += ["", "## Sim2Real bridge on the real data", "",
              f"Recipe: {json.dumps(br['recipe'])}. Deployed network "
              f"{br['final']['architecture']} (exact average of {br['final']['members']} "
              f"networks {br['final']['member_architecture']}).", "",
              "| split | MSE (N^2) | R^2 | RMSE (N) | n |", "|---|---|---|---|---|",
              f"| contiguous held-out part (rows {br['cuts']['test_start']}..{br['rows']}) | "
              f"{c['test']['mse']:.4g} | {c['test']['r2']:.4f} | {c['test']['rmse']:.4g} | "
              f"{c['test']['n']} |"]
    if r:
        lines.append(f"| random rows (paper-style, leaks neighbours) | {r['test']['mse']:.4g} | "
                     f"{r['test']['r2']:.4f} | {r['test']['rmse']:.4g} | {r['test']['n']} |")
    lines += [f"| naive stage 1, contiguous part | {c['naive_test']['mse']:.4g} | "
              f"{c['naive_test']['r2']:.4f} | {c['naive_test']['rmse']:.4g} | "
              f"{c['naive_test']['n']} |",
              f"| paper, 20 x 20 ms, split not stated: {PAPER_MSE:g} read as an MSE (the issue) | "
              f"{PAPER_MSE:g} | | {math.sqrt(PAPER_MSE):.4f} | |",
              f"| the same figure read as an RMSE in N (the paper's abstract: \"The root mean "
              f"squared error (RMSE) is {PAPER_MSE:g} N\") | {PAPER_MSE ** 2:.4f} | | "
              f"{PAPER_MSE:g} | |", "",
              f"Training wall time (all three fits): {br['seconds']:.0f} s.", ""]
    g = br.get("gate")
    if g and g["stance_min"] is not None:
        lines += [f"Stance gate (`bridge.stance_min`, `train-bridge --stance-min`): "
                  f"{g['stance_min']:g} N (`auto`: a tenth of the training part's median "
                  "stage-1 value). The bridge answers, and is trained, only where every "
                  "stage-1 value in its window is at least that; elsewhere (flight, and the "
                  "window after a touch-down) the two-stage estimate is stage 1's. The head's "
                  f"lowest stage-1 value is {g['data_min']:.1f} N, so the gate changes nothing "
                  "above; on a robot that leaves the ground it does: without it this network "
                  f"answers {g['ungated_flight']:.1f} N for a window of flight zeros.", ""]
    sp = br.get("seed_spread")
    if sp:
        import numpy as np

        lines += [f"Seed spread (`grf_train.bridge.seed_spread`, {sp['seconds']:.0f} s): "
                  f"{sp['members']} single networks of this recipe with other seeds, same "
                  f"contiguous split: MSE {np.mean(sp['single']):.3f} +- "
                  f"{np.std(sp['single']):.3f} N^2 each; averaged {sp['group']} at a time "
                  "(the deployed ensemble's size): "
                  + ", ".join(f"{g:.3f}" for g in sp["groups"])
                  + f"; all {sp['members']} averaged: {sp['all']:.3f}. The seed-0 ensemble "
                  "above is one draw from that spread, so recipe differences smaller than the "
                  "spread are not resolved by one run.", ""]
    dr = br.get("rest_drift")
    if dr:
        lines += [f"Drift (`grf_train.bridge.rest_drift`): at the {len(dr['times_s'])} rests "
                  "of the head, the load cell's force against the stage-1 rest level leaves "
                  f"residuals of {min(dr['residuals_n']):+.2f} to "
                  f"{max(dr['residuals_n']):+.2f} N around one line, and they fall with time: "
                  f"{dr['slope_n_per_s'] * 100:+.2f} N per 100 s (Spearman "
                  f"{dr['spearman']:+.2f}, p = {dr['p_value']:.1g}). The robot's force for a "
                  "given stage-1 estimate drifts over the session (motor heating would do "
                  "this: a warmer motor gives less torque per amp than the torque reading "
                  "assumes; the data has no temperature column to check). A window of "
                  "stage-1 outputs cannot see a drift, which is one reason the contiguous "
                  "test part, the latest rows, scores worse than the validation part and the "
                  "random split; on rows recorded later than the head the bias would grow "
                  "unless the drift settles.", ""]
    lines += [f"![bridge]({_copy_fig(br['plot'], figs)})", ""]
    for table, md in sweeps.items():
        if table == "table4-init":
            continue
        title = "Table 4: stage-1 architectures" if table == "table4" else \
            "Table 5: bridge inputs"
        lines += [f"## {title}", "", md, ""]
        if table == "table4" and args.sweep_profile == "quick":
            lines += ["Quick profile: 30,000 training rows, at most 6 epochs or 40 s per "
                      "model; RMSE on held-out runs of the sine-grid log. The 27-layer plain "
                      "MLPs stay at the constant predictor (RMSE = the GRF's std) within this "
                      "budget. `--sweep-profile full` gives each model 240 s.", ""]
        elif table == "table4":
            lines += ["Full profile: 200,000 training rows, at most 40 epochs or 240 s per "
                      "model, the paper's adaptive batch (from 64) on all rows, plain networks "
                      "(no prior); RMSE on all rows of held-out runs of the sine-grid log. A "
                      "27-layer plain MLP that stays at the constant predictor (RMSE = the "
                      "GRF's standard deviation in those runs) did not start to learn within "
                      "240 s: "
                      "without normalisation layers or residual connections, a stack that "
                      "deep trains slowly from the default initialisation. `sweep table4 --init "
                      "variance` (`grf_train.models.VARIANCE_GAIN`) lets most of them learn "
                      "(below), but it cost the shallow softsign nets when measured "
                      "(CHANGELOG.md), so the table stays on the default.",
                      ""]
            if "table4-init" in sweeps:
                lines += ["The 27-layer cells again with `--init variance`, same data and "
                          "budget (`sweep table4 --init variance --layers 27`):", "",
                          sweeps["table4-init"].rstrip("\n"), ""]
    return "\n".join(lines) + "\n"

