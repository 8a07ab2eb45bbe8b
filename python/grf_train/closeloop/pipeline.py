"""Close-the-loop on a joint-state log: views, attribution, update, before/after report."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grf_train.closeloop import plots
from grf_train.closeloop.attribution import (
    EXTRA_EFFECTS,
    NONLINEAR,
    UNITS,
    Attributor,
    Decision,
    Fit,
    decide,
    predictions,
)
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
            v: float(1.0 - f.heldout_mse_view[v] / base.heldout_mse_view[v]) if base.heldout_mse_view[v] > 0 else 0.0
            for v in f.heldout_mse_view
        },
        "physical": f.physical,
    }


def _driven_by(gains: dict[str, float]) -> str:
    j, m = gains.get("joint", 0.0), gains.get("momentum", 0.0)
    if j > 0.05 and m > 0.05:
        return "both"
    if j >= m:
        return "joint"
    return "momentum"


def _stacked_scores(att: Attributor, f: Fit, mask: np.ndarray) -> tuple[float, float]:
    pj, pm, grf = predictions(att, f)
    y = np.concatenate([grf[mask], grf[mask]])
    yh = np.concatenate([pj[mask], pm[mask]])
    return rmse(y - yh), r2(y, yh)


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


def _resim(att: Attributor, cols: dict, dt: float, p: object, p_new: object) -> dict:
    """Re-simulate each continuous segment of the held-out part (between segment breaks) with
    the current and the updated model; score on stance samples after a 0.5 s start-up."""
    from grf_train.closeloop.views import segment_breaks

    n = len(cols["grf"])
    cuts = [att.split_index] + [int(i) for i in segment_breaks(cols) if i > att.split_index] + [n]
    meas, before, after = [], [], []
    skip = int(round(0.5 / dt))
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        if b - a < 2 * skip:
            continue
        seg = {k: v[a:b] for k, v in cols.items()}
        sb = resimulate(p, seg, dt, 0)
        sa = resimulate(p_new, seg, dt, 0)
        m = att.stance[a:b].copy()
        m[:skip] = False
        meas.append(seg["grf"][m])
        before.append(sb["grf"][m])
        after.append(sa["grf"][m])
    if not meas:
        return {"samples": 0}
    y, yb, ya = np.concatenate(meas), np.concatenate(before), np.concatenate(after)
    return {"samples": int(len(y)), "segments": len(meas), "rmse_before": rmse(y - yb), "rmse_after": rmse(y - ya),
            "r2_before": r2(y, yb), "r2_after": r2(y, ya)}


def run_joint(cols: dict[str, np.ndarray], dt: float, out: Path, opts: Options) -> dict:
    """Run close-the-loop on a joint-state log; write plots and the updated robot into ``out``."""
    t0 = time.perf_counter()
    p = load_params(opts.robot)
    att = Attributor(p, cols, dt, fit_fraction=opts.fit_fraction, bootstrap=opts.bootstrap)
    dec: Decision = decide(att, progress=opts.progress)
    held = att.stance & att.held_blocks[att.block]
    fitm = att.stance & att.fit_blocks[att.block]
    base, final = dec.baseline, dec.final
    # A delay or lag of at most ALIGN_SAMPLES samples is at the log's timing resolution: it is
    # what logging conventions leave (which tick's torque goes with which tick's force), not a
    # property of the robot. It stays in the after model but is reported as an alignment.
    alignment = {
        name: final.params[name]
        for name in (f.effects[-1] for f in dec.selected)
        if name in NONLINEAR and final.params[name] <= ALIGN_SAMPLES * dt + 1e-12
    }

    # --- views before / after ------------------------------------------------------------------
    v0 = att.views(0)
    bj, bm, grf = predictions(att, base)
    fj, fm, grf_f = predictions(att, final)
    vf = att.views(final.setting[0])
    views = {}
    for name, pb, pa in (("joint", bj, fj), ("momentum", bm, fm)):
        views[name] = {
            "before": residual_stats(grf - pb, grf, pb, v0.feats, held, dt),
            "after": residual_stats(grf_f - pa, grf_f, pa, vf.feats, held, dt),
        }
    rmse_b, r2_b = _stacked_scores(att, base, held)
    rmse_a, r2_a = _stacked_scores(att, final, held)

    # --- effects ----------------------------------------------------------------------------------
    struct_b = np.mean([views[v]["before"]["structured_rmse"] ** 2 for v in views])
    struct_a = np.mean([views[v]["after"]["structured_rmse"] ** 2 for v in views])
    explained = 1.0 - struct_a / struct_b if struct_b > 0 else 1.0
    singles = {f.effects[0]: f for f in dec.singles}
    effects = []
    prev = base
    for step_fit in dec.selected:
        name = step_fit.effects[-1]
        if name in alignment:
            prev = step_fit
            continue
        d = _fit_dict(att, step_fit, prev)
        gains = d["view_gain_rel"]
        equivalent = []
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
                equivalent.append({"name": alt, "params": {alt: fs.params[alt]}, "uncertainty": {alt: fs.sigma[alt]},
                                   "heldout_gain": float(np.sqrt(base.heldout_mse) - np.sqrt(fa.heldout_mse))})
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
                "role": "identified",
            }
        )
        # The log cannot tell an equivalent alternative from the identified effect: list it too,
        # marked, so that neither reading is hidden (the robot file gets the identified one).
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

    # --- unexplained -------------------------------------------------------------------------------
    material = any(
        _material(views[v]["before"], views[v]["after"]) for v in views
    )
    if material:
        lead = "Remains after the identified effects: " if effects else "Remains (no effect of the vocabulary explains it): "
        unexplained = lead + " | ".join(
            describe(views[v]["after"], v) for v in views
        )
    else:
        unexplained = (
            "nothing material: the residual left is "
            + " | ".join(describe(views[v]["after"], v) for v in views)
        )
    if not effects:
        decision = "none significant"
    else:
        decision = ", ".join(
            f"{e['name']} = {e['params'][e['name']]:.4g} +- {e['uncertainty'][e['name']]:.2g} {e['unit']}"
            + (
                " (or equivalently "
                + ", ".join(f"{q['name']} = {q['params'][q['name']]:.4g}" for q in e["equivalent"])
                + ": indistinguishable on this log)"
                if e["equivalent"]
                else ""
            )
            for e in effects
            if e["role"] == "identified"
        )
    analysis_s = time.perf_counter() - t0

    # --- update ------------------------------------------------------------------------------------
    identified = {e["name"]: e["params"][e["name"]] for e in effects if e["role"] == "identified"}
    new_effects = robot_effects(p.effects, identified, dt)
    robot_path = out / "robot.toml"
    p_new = write_robot(p, new_effects, robot_path)
    estimators = {
        "model_joint": {"rmse_before": views["joint"]["before"]["rmse"], "rmse_after": views["joint"]["after"]["rmse"],
                        "r2_before": views["joint"]["before"]["r2"], "r2_after": views["joint"]["after"]["r2"]},
        "model_momentum": {"rmse_before": views["momentum"]["before"]["rmse"], "rmse_after": views["momentum"]["after"]["rmse"],
                           "r2_before": views["momentum"]["before"]["r2"], "r2_after": views["momentum"]["after"]["r2"]},
    }
    resim = None
    t1 = time.perf_counter()
    if opts.resim:
        resim = _resim(att, cols, dt, p, p_new)
        resim["seconds"] = time.perf_counter() - t1
        if resim.get("samples"):
            estimators["model_resimulated"] = {k: resim[k] for k in ("rmse_before", "rmse_after", "r2_before", "r2_after")}
    stage1 = {}
    retrain_info = None
    if opts.retrain is not None:
        opts.stage1, opts.stage1_after, retrain_info = opts.retrain(robot_path)
    if opts.stage1:
        graw = cols["grf"]
        sb = _stage1_block(cols, opts.stage1, opts.log_path, held, fitm, graw)
        stage1["before"] = sb["scores"]
        estimators["stage1"] = {"rmse_before": sb["scores"]["stage1"]["rmse"], "r2_before": sb["scores"]["stage1"]["r2"]}
        estimators["two_stage"] = {"rmse_before": sb["scores"]["two_stage"]["rmse"], "r2_before": sb["scores"]["two_stage"]["r2"]}
        views["stage1"] = {"before": residual_stats(graw - sb["stage1"], graw, sb["stage1"], v0.feats, held, dt)}
        if opts.stage1_after:
            sa = _stage1_block(cols, opts.stage1_after, opts.log_path, held, fitm, graw)
            stage1["after"] = sa["scores"]
            estimators["stage1"].update(rmse_after=sa["scores"]["stage1"]["rmse"], r2_after=sa["scores"]["stage1"]["r2"])
            estimators["two_stage"].update(rmse_after=sa["scores"]["two_stage"]["rmse"], r2_after=sa["scores"]["two_stage"]["r2"])
            views["stage1"]["after"] = residual_stats(graw - sa["stage1"], graw, sa["stage1"], v0.feats, held, dt)

    # --- plots -----------------------------------------------------------------------------------
    figs = plots.joint_plots(out, dt, held, grf, bj, bm, fj, fm, dec)
    from grf_train.closeloop import drift as slow_drift  # time-varying effects (issue 23)

    drift_report = slow_drift.section(cols, fj, grf_f, dt, fitm, held, out, opts.bootstrap)
    figs.append(drift_report["plot"])

    n = len(cols["grf"])
    return {
        "kind": "joint",
        "robot": opts.robot,
        "robot_out": str(robot_path),
        "samples": n,
        "duration_s": n * dt,
        "sample_period_s": dt,
        "split": {"fit_s": [0.0, att.split_index * dt], "heldout_s": [att.split_index * dt, n * dt]},
        "decision": decision,
        "effects": effects,
        "rmse_before": rmse_b,
        "rmse_after": rmse_a,
        "r2_before": r2_b,
        "r2_after": r2_a,
        "unexplained": unexplained,
        "timing_alignment": alignment,
        "explained_structured_share": float(explained),
        "views": views,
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
