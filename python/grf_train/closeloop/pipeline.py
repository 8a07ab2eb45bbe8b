"""Close-the-loop on a joint-state log: views, attribution, update, before/after report."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grf_train.closeloop import identifiability as ident
from grf_train.closeloop import plots
from grf_train.closeloop.attribution import (
    EXTRA_EFFECTS,
    MIN_GAIN,
    NONLINEAR,
    UNITS,
    VIEWS,
    Attributor,
    Decision,
    Fit,
    decide,
    predictions,
    view_predictions,
)
from grf_train.closeloop.experiments import propose
from grf_train.closeloop.residual import describe, residual_stats
from grf_train.closeloop.residual import material as _material
from grf_train.closeloop.robot import load_params
from grf_train.closeloop.signals import r2, rmse
from grf_train.closeloop.update import resimulate, robot_effects, write_robot

# A confounded alternative is "equivalent" when, alone, it removes at least this share of the
# held-out MSE the selected effect removes alone.
EQUIVALENT_GAIN = 0.9
# Delays and lags up to this many samples are reported as timing alignment, not as effects.
ALIGN_SAMPLES = 2.0
CONFIDENT_SHARE = 0.7  # share of the baseline's structured MSE the final model must explain


@dataclass
class Options:
    """Options of a joint-log run."""

    robot: str = "default"
    fit_fraction: float = 2.0 / 3.0
    bootstrap: int = 200
    resim: bool = True
    stage1: str | None = None
    stage1_after: str | None = None
    log_path: str = ""
    # Names of the logs (their paths), in the order given.
    log_names: list[str] | None = None
    progress: bool = False
    # Called with the updated robot file; returns (stage-1 before, stage-1 after, info).
    retrain: Callable[[Path], tuple[str, str, dict]] | None = None


def _fit_dict(att: Attributor, f: Fit, base: Fit) -> dict:
    return {
        "name": "+".join(f.effects) if f.effects else "none",
        "effects": list(f.effects),
        "params": f.params,
        "uncertainty": f.sigma,
        "heldout_rmse": float(np.sqrt(f.heldout_mse)),
        "heldout_gain": float(np.sqrt(base.heldout_mse) - np.sqrt(f.heldout_mse)),
        "heldout_gain_rel": float(1.0 - f.heldout_mse / base.heldout_mse) if base.heldout_mse > 0 else 0.0,
        "view_gain_rel": {
            v: float(1.0 - f.heldout_mse_view[v] / base.heldout_mse_view[v]) if base.heldout_mse_view.get(v, 0.0) > 0 else 0.0
            for v in f.heldout_mse_view
        },
        "physical": f.physical,
    }


def _driven_by(gains: dict[str, float]) -> str:
    """Which views an effect's held-out gain comes from: ``joint``, ``momentum``, ``both`` (the
    GRF views), ``torque`` (the off-ground joint-torque views only) or ``...+torque``."""
    j, m = gains.get("joint", 0.0), gains.get("momentum", 0.0)
    t = max(gains.get("hip_torque", 0.0), gains.get("knee_torque", 0.0))
    if t > 0.05 and j <= 0.05 and m <= 0.05:
        return "torque"
    label = "both" if j > 0.05 and m > 0.05 else "joint" if j >= m else "momentum"
    return label + "+torque" if t > 0.05 else label


def _stacked_scores(att: Attributor, f: Fit) -> tuple[float, float, str]:
    """Held-out RMSE and R^2 of a fit over every view of every log, and the unit. The GRF views
    count in N; the torque views in newton equivalents (N m times the view's weight's square
    root: the GRF views' noise over their own), as the fit weighs them. On stance logs alone
    this is the GRF error of both views stacked (N)."""
    ys, yhs = [], []
    for k, pt in enumerate(att.parts):
        pv = view_predictions(att, f, k)
        held = held_rows(att, k)
        for vi, vn in enumerate(VIEWS):
            m = pt.mask[:, vi] & held
            w = math.sqrt(att.weights[vi])
            ys.append(w * pv[vn][0][m])
            yhs.append(w * pv[vn][1][m])
    y, yh = np.concatenate(ys), np.concatenate(yhs)
    torque = bool(att.mask[:, 2:].any())
    return rmse(y - yh), r2(y, yh), "N (torque views as N equivalents)" if torque else "N"


def held_rows(att: Attributor, k: int) -> np.ndarray:
    """Rows of log ``k`` in its held-out part."""
    pt = att.parts[k]
    return att.held_blocks[pt.block]


def fit_rows(att: Attributor, k: int) -> np.ndarray:
    """Rows of log ``k`` in its fit part."""
    pt = att.parts[k]
    return att.fit_blocks[pt.block]


def _stage1_block(cols: dict, model: str, log_path: str, held: np.ndarray, fitm: np.ndarray, grf: np.ndarray) -> dict:
    """Stage-1 estimate of a weights file over the log, and a bridge trained on the fit part."""
    from grf_train import engine
    from grf_train.closeloop.bridge import fit_bridge

    out, _ = engine.estimate_log(model, log_path, cols)
    s1 = np.asarray(out["stage1"], float)
    valid = np.isfinite(s1) & np.asarray(out["valid"], bool)
    s1 = np.where(valid, s1, np.nanmean(s1))
    bridged = fit_bridge(s1, grf, fitm & valid)
    return {
        "stage1": s1,
        "scores": {
            "stage1": {"rmse": rmse((grf - s1)[held]), "r2": r2(grf[held], s1[held])},
            "two_stage": {"rmse": rmse((grf - bridged)[held]), "r2": r2(grf[held], bridged[held])},
        },
    }


def _resim(att: Attributor, k: int, dt: float, p: object, p_new: object) -> dict:
    """Re-simulate each continuous segment of log ``k``'s held-out part (between segment
    breaks) with the current and the updated model; score on stance samples after a 0.5 s
    start-up."""
    from grf_train.closeloop.views import segment_breaks

    pt = att.parts[k]
    cols = pt.cols
    n = len(cols["grf"])
    cuts = [pt.split_index] + [int(i) for i in segment_breaks(cols) if i > pt.split_index] + [n]
    meas, before, after = [], [], []
    skip = int(round(0.5 / dt))
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        if b - a < 2 * skip:
            continue
        seg = {c: v[a:b] for c, v in cols.items()}
        sb = resimulate(p, seg, dt, 0)
        sa = resimulate(p_new, seg, dt, 0)
        m = pt.stance[a:b].copy()
        m[:skip] = False
        meas.append(seg["grf"][m])
        before.append(sb["grf"][m])
        after.append(sa["grf"][m])
    if not meas:
        return {"samples": 0}
    y, yb, ya = np.concatenate(meas), np.concatenate(before), np.concatenate(after)
    return {"samples": int(len(y)), "segments": len(meas), "rmse_before": rmse(y - yb), "rmse_after": rmse(y - ya),
            "r2_before": r2(y, yb), "r2_after": r2(y, ya)}


def _resim_lifted(att: Attributor, k: int, dt: float, p: object, p_new: object) -> dict:
    """Re-simulate the held-out part of lifted log ``k`` (rows off the ground) with the current
    and the updated model on the lifted leg; score each joint's torque (the torque views) after
    a 0.5 s start-up."""
    from grf_train.closeloop.update import resimulate_lifted

    pt = att.parts[k]
    a, skip = pt.split_index, int(round(0.5 / dt))
    seg = {c: v[a:] for c, v in pt.cols.items()}
    if len(seg["tau1"]) < 2 * skip:
        return {"samples": 0}
    sims = {"before": resimulate_lifted(p, seg, dt), "after": resimulate_lifted(p_new, seg, dt)}
    views = {}
    for j, vn in enumerate(("hip_torque", "knee_torque")):
        m = pt.tmask[j][a:].copy()
        m[:skip] = False
        y = seg[f"tau{j + 1}"][m]
        if len(y) < 10:
            continue
        yb, ya = sims["before"][f"tau{j + 1}"][m], sims["after"][f"tau{j + 1}"][m]
        views[vn] = {"samples": int(len(y)), "rmse_before": rmse(y - yb), "rmse_after": rmse(y - ya),
                     "r2_before": r2(y, yb), "r2_after": r2(y, ya), "unit": "N m"}
    return {"samples": max((v["samples"] for v in views.values()), default=0), "views": views}


def _view_table(att: Attributor, base: Fit, final: Fit, dt: float) -> list[dict]:
    """Per log: its split and, per view with rows, the residual statistics before and after."""
    out = []
    for k, pt in enumerate(att.parts):
        held = held_rows(att, k)
        pb = view_predictions(att, base, k)
        pa = view_predictions(att, final, k)
        f0 = att.views(0, k).feats
        ff = att.views(final.setting[0], k).feats
        views = {}
        for vi, vn in enumerate(VIEWS):
            m = pt.mask[:, vi] & held
            if m.sum() < 10:
                continue
            yb, hb = pb[vn]
            ya, ha = pa[vn]
            views[vn] = {"before": residual_stats(yb - hb, yb, hb, f0, m, dt),
                         "after": residual_stats(ya - ha, ya, ha, ff, m, dt),
                         "unit": "N" if vi < 2 else "N m", "rows": int(m.sum())}
        out.append({"name": pt.name, "samples": pt.n, "duration_s": pt.n * dt,
                    "split": {"fit_s": [0.0, pt.split_index * dt], "heldout_s": [pt.split_index * dt, pt.n * dt]},
                    "stance_rows": int(pt.stance.sum()), "off_ground_rows": int(pt.tmask.any(axis=0).sum()),
                    "views": views})
    return out


def _equivalents(att: Attributor, dec: Decision, name: str, singles: dict[str, Fit], final: Fit) -> list[dict]:
    """Alternatives the logs cannot tell from a selected effect (see ``EQUIVALENT_GAIN``)."""
    base = dec.baseline
    out = []
    for alt in dec.confounded.get(name, []):
        fa, fe = singles.get(alt), singles.get(name)
        if fa is None or fe is None:
            continue
        gain_alt = base.heldout_mse - fa.heldout_mse
        gain_sel = base.heldout_mse - fe.heldout_mse
        if gain_sel > 0 and gain_alt >= EQUIVALENT_GAIN * gain_sel and fa.physical:
            # Its parameter in the final model's company (the other selected effects refitted).
            swapped = tuple(alt if e == name else e for e in final.effects)
            fs = att.fit(swapped) if alt not in final.effects else fa
            out.append({"name": alt, "params": {alt: fs.params[alt]}, "uncertainty": {alt: fs.sigma[alt]},
                        "heldout_gain": float(np.sqrt(base.heldout_mse) - np.sqrt(fa.heldout_mse))})
    return out


def run_joint(cols: dict[str, np.ndarray] | list[dict[str, np.ndarray]], dt: float, out: Path, opts: Options) -> dict:
    """Run close-the-loop on one or several joint-state logs of one robot; write plots, the
    separating experiments' trajectories and the updated robot into ``out``."""
    t0 = time.perf_counter()
    logs = [cols] if isinstance(cols, dict) else list(cols)
    names = list(opts.log_names) if opts.log_names else ([opts.log_path] if opts.log_path and len(logs) == 1 else
                                                         [f"log{i + 1}" for i in range(len(logs))])
    p = load_params(opts.robot)
    att = Attributor(p, logs, dt, fit_fraction=opts.fit_fraction, bootstrap=opts.bootstrap, names=names)
    dec: Decision = decide(att, progress=opts.progress)
    k0 = next((k for k, pt in enumerate(att.parts) if pt.stance.any()), 0)  # the first stance log
    held = att.parts[k0].stance & held_rows(att, k0)
    fitm = att.parts[k0].stance & fit_rows(att, k0)
    base, final = dec.baseline, dec.final
    # A delay or lag of at most ALIGN_SAMPLES samples is at the log's timing resolution: it is
    # what logging conventions leave (which tick's torque goes with which tick's force), not a
    # property of the robot. It stays in the after model but is reported as an alignment.
    alignment = {
        name: final.params[name]
        for name in (f.effects[-1] for f in dec.selected)
        if name in NONLINEAR and final.params[name] <= ALIGN_SAMPLES * dt + 1e-12
    }

    # --- views before / after, per log ------------------------------------------------------------
    per_log = _view_table(att, base, final, dt)
    # Top-level views: each view from the log holding the most rows of it.
    views: dict[str, dict] = {}
    for vn in VIEWS:
        best = max((lg for lg in per_log if vn in lg["views"]), key=lambda lg: lg["views"][vn]["rows"], default=None)
        if best is not None:
            views[vn] = {"before": best["views"][vn]["before"], "after": best["views"][vn]["after"]}
    bj, bm, grf = predictions(att, base, k0)
    fj, fm, _ = predictions(att, final, k0)
    rmse_b, r2_b, unit = _stacked_scores(att, base)
    rmse_a, r2_a, _ = _stacked_scores(att, final)

    # --- effects ----------------------------------------------------------------------------------
    pairs = [(att.weights[VIEWS.index(vn)], lg["views"][vn]) for lg in per_log for vn in lg["views"]]
    struct_b = sum(w * v["before"]["structured_rmse"] ** 2 for w, v in pairs)
    struct_a = sum(w * v["after"]["structured_rmse"] ** 2 for w, v in pairs)
    explained = 1.0 - struct_a / struct_b if struct_b > 0 else 1.0
    singles = {f.effects[0]: f for f in dec.singles}
    effects = []
    confounded_sets = []
    prev = base
    for step_fit in dec.selected:
        name = step_fit.effects[-1]
        if name in alignment:
            prev = step_fit
            continue
        d = _fit_dict(att, step_fit, prev)
        gains = d["view_gain_rel"]
        equivalent = _equivalents(att, dec, name, singles, final)
        # The logs cannot tell an equivalent alternative from the selected effect: neither is
        # identified. The report names the confounded set and the combination the data does
        # determine; the robot file gets the selected one (it carries that combination).
        role = "confounded" if equivalent else "identified"
        effects.append(
            {
                "name": name,
                "params": {name: final.params[name]},
                "uncertainty": {name: final.sigma[name]},
                "unit": UNITS.get(name, ""),
                "heldout_gain": d["heldout_gain"],
                "heldout_gain_rel": d["heldout_gain_rel"],
                "view_gain_rel": gains,
                "driven_by": _driven_by(gains),
                "in_robot_file": name not in EXTRA_EFFECTS,
                "confidence": "high" if explained >= CONFIDENT_SHARE and not equivalent else "low",
                "equivalent": equivalent,
                "role": role,
            }
        )
        if equivalent:
            alts = [q["name"] for q in equivalent]
            theta = final.params[name] - (1.0 if name == "torque_scale" else 0.0)
            comb = ident.combination(att, name, theta, alts, final.setting)
            joint = att.fit(tuple(dict.fromkeys((name, *alts))))
            confounded_sets.append({
                "effects": [name, *alts],
                "combination": comb,
                "bootstrap_corr": ident.bootstrap_corr(joint),
                "design": ident.design_svd(att, [name, *alts], final.setting),
                "in_robot_file_as": name,
            })
            effects[-1]["confounded_with"] = alts
            effects[-1]["combination"] = comb
        # Each alternative is listed too, marked, so that neither reading is hidden.
        for q in equivalent:
            alt = q["name"]
            effects.append(
                {
                    "name": alt,
                    "params": q["params"],
                    "uncertainty": q["uncertainty"],
                    "unit": UNITS.get(alt, ""),
                    "heldout_gain": q["heldout_gain"],
                    "in_robot_file": False,
                    "confidence": "low",
                    "equivalent": [{"name": name, "params": {name: final.params[name]}}],
                    "role": "alternative",
                    "alternative_to": name,
                }
            )
        prev = step_fit

    # --- identifiability of the final model ----------------------------------------------------
    lin_final = [e for e in final.effects if e in att.lin]
    identifiability = {
        "design": ident.design_svd(att, lin_final, final.setting),
        "bootstrap_corr": ident.bootstrap_corr(final),
        "confounded": confounded_sets,
        "view_weights": {vn: float(att.weights[i]) for i, vn in enumerate(VIEWS)},
        "view_noise": {vn: float(att.noise[i]) for i, vn in enumerate(VIEWS)},
    }
    rejected = next((st for st in dec.steps if st.get("added") is None), None)
    timing_hint = None
    if rejected and rejected.get("best_rejected") in NONLINEAR and rejected.get("gain_rel", 0.0) >= MIN_GAIN:
        timing_hint = rejected["best_rejected"]
    experiments = propose(out, p, opts.robot, confounded_sets, timing_hint, names)
    identifiability["experiments"] = experiments

    # --- unexplained -------------------------------------------------------------------------------
    labelled = [(f"{lg['name']}:{vn}" if len(per_log) > 1 else vn, v) for lg in per_log for vn, v in lg["views"].items()]
    material = any(_material(v["before"], v["after"]) for _, v in labelled)
    if material:
        lead = "Remains after the identified effects: " if effects else "Remains (no effect of the vocabulary explains it): "
        unexplained = lead + " | ".join(describe(v["after"], lab) for lab, v in labelled)
    else:
        unexplained = "nothing material: the residual left is " + " | ".join(describe(v["after"], lab) for lab, v in labelled)
    if not effects:
        decision = "none significant"
    else:
        parts = []
        for e in effects:
            if e["role"] == "identified":
                parts.append(f"{e['name']} = {e['params'][e['name']]:.4g} +- {e['uncertainty'][e['name']]:.2g} {e['unit']}")
            elif e["role"] == "confounded":
                c = next(cs for cs in confounded_sets if cs["effects"][0] == e["name"])
                parts.append(
                    f"confounded: {' or '.join(c['effects'])} (the data determines {c['combination']['text']}; "
                    f"{e['name']} = {e['params'][e['name']]:.4g} or equivalently "
                    + ", ".join(f"{q['name']} = {q['params'][q['name']]:.4g}" for q in e["equivalent"])
                    + ": indistinguishable on these logs)"
                )
        decision = ", ".join(parts)
    if timing_hint and experiments:
        decision += ("; " if effects else " (") + f"best rejected: {timing_hint}, see the proposed experiment" + ("" if effects else ")")
    analysis_s = time.perf_counter() - t0

    # --- update ------------------------------------------------------------------------------------
    identified = {e["name"]: e["params"][e["name"]] for e in effects if e["role"] in ("identified", "confounded")}
    new_effects = robot_effects(p.effects, identified, dt)
    from grf_train.closeloop import drift as slow_drift  # time-varying effects over a log

    drift_report = (slow_drift.section(logs[k0], fj, grf, dt, fitm, held, out, opts.bootstrap, robot=p.rs(),
                                       scale=new_effects.get("torque_scale", 1.0))
                    if held.any() else None)
    if drift_report is not None and drift_report.get("robot_effects"):
        # a thermal or load-cell zero drift joins the robot file (for the thermal one, the static
        # torque scale the drift's mean had pulled down is replaced by the one its fit leaves)
        new_effects.update(drift_report["robot_effects"])
    robot_path = out / "robot.toml"
    p_new = write_robot(p, new_effects, robot_path)
    estimators = {}
    for key, vn in (("model_joint", "joint"), ("model_momentum", "momentum"), ("model_hip_torque", "hip_torque"),
                    ("model_knee_torque", "knee_torque")):
        if vn in views:
            estimators[key] = {"rmse_before": views[vn]["before"]["rmse"], "rmse_after": views[vn]["after"]["rmse"],
                               "r2_before": views[vn]["before"]["r2"], "r2_after": views[vn]["after"]["r2"]}
    resim = None
    t1 = time.perf_counter()
    if opts.resim:
        # per log and per view: stance logs by their GRF, lifted logs by each joint's torque
        per_log_resim: dict[int, dict] = {}
        for k, pt in enumerate(att.parts):
            if pt.stance.any():
                r = _resim(att, k, dt, p, p_new)
                if r.get("samples"):
                    keys = ("samples", "rmse_before", "rmse_after", "r2_before", "r2_after")
                    r["views"] = {"grf": {key: r[key] for key in keys} | {"unit": "N"}}
            elif pt.tmask.any():
                r = _resim_lifted(att, k, dt, p, p_new)
            else:
                continue
            per_log_resim[k] = {"name": pt.name, **r}
        # the top level: the first stance log's GRF, as for one log
        resim = {key: v for key, v in per_log_resim.get(k0, {"samples": 0}).items() if key not in ("name", "views")}
        if not att.parts[k0].stance.any():
            resim = {"samples": 0}
        resim["logs"] = list(per_log_resim.values())
        resim["seconds"] = time.perf_counter() - t1
        if resim.get("samples"):
            estimators["model_resimulated"] = {k: resim[k] for k in ("rmse_before", "rmse_after", "r2_before", "r2_after")}
    stage1 = {}
    retrain_info = None
    if opts.retrain is not None:
        opts.stage1, opts.stage1_after, retrain_info = opts.retrain(robot_path)
    if opts.stage1:
        cols0 = att.parts[k0].cols
        v0 = att.views(0, k0)
        graw = cols0["grf"]
        log_path = att.parts[k0].name if opts.log_names else opts.log_path
        sb = _stage1_block(cols0, opts.stage1, log_path, held, fitm, graw)
        stage1["before"] = sb["scores"]
        estimators["stage1"] = {"rmse_before": sb["scores"]["stage1"]["rmse"], "r2_before": sb["scores"]["stage1"]["r2"]}
        estimators["two_stage"] = {"rmse_before": sb["scores"]["two_stage"]["rmse"], "r2_before": sb["scores"]["two_stage"]["r2"]}
        views["stage1"] = {"before": residual_stats(graw - sb["stage1"], graw, sb["stage1"], v0.feats, held, dt)}
        if opts.stage1_after:
            sa = _stage1_block(cols0, opts.stage1_after, log_path, held, fitm, graw)
            stage1["after"] = sa["scores"]
            estimators["stage1"].update(rmse_after=sa["scores"]["stage1"]["rmse"], r2_after=sa["scores"]["stage1"]["r2"])
            estimators["two_stage"].update(rmse_after=sa["scores"]["two_stage"]["rmse"], r2_after=sa["scores"]["two_stage"]["r2"])
            views["stage1"]["after"] = residual_stats(graw - sa["stage1"], graw, sa["stage1"], v0.feats, held, dt)

    # --- plots -----------------------------------------------------------------------------------
    figs = plots.joint_plots(out, dt, held, grf, bj, bm, fj, fm, dec) if held.any() else []
    if drift_report is not None and drift_report.get("plot"):
        figs.append(drift_report["plot"])

    n = sum(pt.n for pt in att.parts)
    pt0 = att.parts[k0]
    return {
        "kind": "joint",
        "robot": opts.robot,
        "robot_out": str(robot_path),
        "samples": n,
        "duration_s": n * dt,
        "sample_period_s": dt,
        "split": {"fit_s": [0.0, pt0.split_index * dt], "heldout_s": [pt0.split_index * dt, pt0.n * dt]},
        "decision": decision,
        "effects": effects,
        "rmse_before": rmse_b,
        "rmse_after": rmse_a,
        "rmse_unit": unit,
        "r2_before": r2_b,
        "r2_after": r2_a,
        "unexplained": unexplained,
        "timing_alignment": alignment,
        "explained_structured_share": float(explained),
        "views": views,
        "logs": per_log,
        "identifiability": identifiability,
        "experiments": experiments,
        "estimators": estimators,
        "candidates": [_fit_dict(att, f, base) for f in dec.singles + dec.pairs],
        "steps": dec.steps,
        "confounded": dec.confounded,
        "n_eff": dec.n_eff,
        "resim": resim,
        "plots": figs,
        "drift": drift_report,
        "timing": {"analysis_s": analysis_s, "retrain_s": (retrain_info or {}).get("seconds"),
                   "total_s": time.perf_counter() - t0},
        "retrain": retrain_info,
        "stage1": stage1 or None,
        "updated_effects": new_effects,
    }
