"""Close-the-loop on estimate logs (stage-1 estimate and load-cell GRF only): a signal-level
vocabulary.

Without joint states the physical vocabulary cannot be fitted; the corrected estimate is

    g_hat(t) = a * lag_T(y(t + shift)) + b + c * d(t)

with ``y`` the stage-1 estimate and the effects

- ``gain_offset``: gain ``a`` and offset ``b`` (N) (nominal a = 1, b = 0);
- ``time_shift``: ``shift`` (s; positive = the estimate is late), whole samples;
- ``first_order_lag``: time constant ``T`` (s) of a lag applied to the estimate;
- ``direction_offset``: ``c`` (N) times the direction state ``d in {-1, +1}``: the sign of the
  estimate's (smoothed, non-causal) rate while it moves, held through rests, so that rest
  plateaus depend on the direction of the preceding motion (what static friction leaves).
  Its detector's smoothing window and rate threshold are searched too.

Selection and uncertainties as for joint logs (forward selection on the held-out part, block
bootstrap). The comparison with the bridge network trains the paper-style bridge (20 samples at
20 ms) on the fit part on the raw estimate, and on the corrected estimate with the direction
state as an extra input ("the bridge fed the identified features").
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from grf_train.closeloop import plots
from grf_train.closeloop.attribution import MIN_GAIN, MIN_T, criterion
from grf_train.closeloop.residual import describe, residual_stats
from grf_train.closeloop.residual import material as _material
from grf_train.closeloop.signals import lag_filter, r2, rmse, savgol, shift

EFFECTS = ("gain_offset", "time_shift", "first_order_lag", "direction_offset")
SHIFTS_S = tuple(k * 0.002 for k in range(-40, 41))
LAGS_S = (0.0, 0.002, 0.005, 0.01, 0.015, 0.02, 0.03, 0.05, 0.08, 0.12)
DIR_WINDOWS_S = (0.05, 0.1, 0.2)
DIR_THRESHOLDS = (5.0, 10.0, 20.0, 40.0)  # N/s


def direction_state(y: np.ndarray, dt: float, window_s: float, threshold: float) -> np.ndarray:
    """+1 / -1: sign of the smoothed rate of ``y`` where ``|rate| > threshold``, held elsewhere."""
    rate = savgol(y, dt, 1, window_s, 2)
    s = np.where(rate > threshold, 1.0, np.where(rate < -threshold, -1.0, 0.0))
    idx = np.where(s != 0, np.arange(len(s)), 0)
    np.maximum.accumulate(idx, out=idx)
    held = s[idx]
    first = np.flatnonzero(s)
    if len(first):
        held[: first[0]] = s[first[0]]
    return held


class SignalFitter:
    """Fits the signal-level vocabulary (see module docstring)."""

    def __init__(self, y: np.ndarray, g: np.ndarray, dt: float, fit_fraction: float, bootstrap: int = 200, seed: int = 0) -> None:
        self.y, self.g, self.dt = y, g, dt
        n = len(y)
        self.split = _rest_cut(g, int(fit_fraction * n), dt)
        self.fit = np.arange(n) < self.split
        self.held = ~self.fit
        bl = int(round(1.0 / dt))
        self.block = np.arange(n) // bl
        self.nb = int(self.block[-1]) + 1
        self.fit_blocks = np.arange(self.nb) < self.block[self.split]
        rng = np.random.default_rng(seed)
        ids = np.flatnonzero(self.fit_blocks)
        draws = rng.choice(ids, size=(bootstrap, len(ids)))
        self.boot = np.stack([np.bincount(d, minlength=self.nb) for d in draws]).astype(float)
        self._dir: dict[tuple[float, float], np.ndarray] = {}

    def direction(self, w: float, thr: float) -> np.ndarray:
        """Direction state for a detector setting (cached)."""
        key = (w, thr)
        if key not in self._dir:
            self._dir[key] = direction_state(self.y, self.dt, w, thr)
        return self._dir[key]

    def design(self, effects: tuple[str, ...], setting: dict) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Design matrix, target (g - fixed part) and linear parameter names."""
        k = int(round(setting.get("time_shift", 0.0) / self.dt))
        ys = shift(self.y, -k) if k else self.y
        if setting.get("first_order_lag", 0.0) > 0:
            ys = lag_filter(ys, setting["first_order_lag"], self.dt)
        cols, names = [], []
        target = self.g.copy()
        if "gain_offset" in effects:
            cols += [ys, np.ones_like(ys)]
            names += ["gain", "offset"]
        else:
            target = target - ys
        if "direction_offset" in effects:
            cols.append(self.direction(setting["window"], setting["threshold"]))
            names.append("direction_offset")
        x = np.stack(cols, axis=1) if cols else np.zeros((len(ys), 0))
        return x, target, names

    def _solve(self, x: np.ndarray, t: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, float]:
        if x.shape[1] == 0:
            return np.zeros(0), float(np.sum(t[mask] ** 2))
        th, *_ = np.linalg.lstsq(x[mask], t[mask], rcond=None)
        return th, float(np.sum((t[mask] - x[mask] @ th) ** 2))

    def _grid(self, effects: tuple[str, ...]) -> list[dict]:
        shifts = SHIFTS_S if "time_shift" in effects else (0.0,)
        lags = LAGS_S if "first_order_lag" in effects else (0.0,)
        dirs = [(w, t) for w in DIR_WINDOWS_S for t in DIR_THRESHOLDS] if "direction_offset" in effects else [(0.1, 10.0)]
        return [{"time_shift": s, "first_order_lag": lag, "window": w, "threshold": thr}
                for s in shifts for lag in lags for (w, thr) in dirs]

    def fit_set(self, effects: tuple[str, ...]) -> dict:
        """Fit one candidate set; score it on the held-out part."""
        best = None
        grid = self._grid(effects)
        if len(grid) > 200:  # coordinate descent over the nonlinear dimensions
            setting = {"time_shift": 0.0, "first_order_lag": 0.0, "window": 0.1, "threshold": 10.0}
            for _ in range(2):
                for dim, vals in (("time_shift", SHIFTS_S if "time_shift" in effects else None),
                                  ("first_order_lag", LAGS_S if "first_order_lag" in effects else None)):
                    if vals is None:
                        continue
                    setting[dim] = min(vals, key=lambda v: self._solve(*self.design(effects, {**setting, dim: v})[:2], self.fit)[1])
                if "direction_offset" in effects:
                    w, thr = min(((w, t) for w in DIR_WINDOWS_S for t in DIR_THRESHOLDS),
                                 key=lambda wt: self._solve(*self.design(effects, {**setting, "window": wt[0], "threshold": wt[1]})[:2], self.fit)[1])
                    setting.update(window=w, threshold=thr)
            grid = [setting]
        scored = []
        for s in grid:
            x, t, names = self.design(effects, s)
            th, sse = self._solve(x, t, self.fit)
            scored.append((sse, s, th, names, x, t))
            if best is None or sse < best[0]:
                best = scored[-1]
        sse, s, th, names, x, t = best
        pred_res = t - (x @ th if x.shape[1] else 0.0)
        held_mse = float(np.mean(pred_res[self.held] ** 2))
        params = dict(zip(names, map(float, th), strict=True))
        for dim in ("time_shift", "first_order_lag"):
            if dim in effects:
                params[dim] = s[dim]
        if "direction_offset" in effects:
            params["direction_window"] = s["window"]
            params["direction_threshold"] = s["threshold"]
        sigma = self._bootstrap(x, t, names, effects, scored)
        corrected = self.g - pred_res
        return {"effects": effects, "params": params, "uncertainty": sigma, "heldout_mse": held_mse,
                "fit_mse": sse / max(int(self.fit.sum()), 1), "corrected": corrected, "setting": s}

    def _bootstrap(self, x: np.ndarray, t: np.ndarray, names: list[str], effects: tuple[str, ...], scored: list) -> dict:
        z = np.concatenate([x, t[:, None]], axis=1)
        grams = np.zeros((self.nb, z.shape[1], z.shape[1]))
        np.add.at(grams, self.block[self.fit], np.einsum("ni,nj->nij", z[self.fit], z[self.fit]))
        gb = np.einsum("bk,kij->bij", self.boot, grams)
        out = {}
        if names:
            k = len(names)
            a = gb[:, :k, :k] + 1e-9 * np.eye(k)
            c = gb[:, :k, -1]
            th = np.linalg.solve(a, c[:, :, None])[:, :, 0]
            out = {n: float(np.std(th[:, i])) for i, n in enumerate(names)}
        # nonlinear dims: a profile-likelihood half-width (1 sigma: delta SSE = SSE / n_eff)
        if len(scored) > 1:
            sses = np.array([s[0] for s in scored])
            n_eff = max(10.0, self.fit.sum() / 200.0)
            ok = sses <= sses.min() * (1 + 1.0 / n_eff)
            for dim in ("time_shift", "first_order_lag"):
                if dim in effects:
                    vals = np.array([s[1][dim] for s in scored])[ok]
                    out[dim] = float((vals.max() - vals.min()) / 2) if len(vals) else float("nan")
        return out


def _rest_cut(g: np.ndarray, near: int, dt: float) -> int:
    """A cut index near ``near`` inside a rest (lowest local variability), within +-10 s."""
    w = int(round(0.3 / dt))
    lo, hi = max(w, near - int(10 / dt)), min(len(g) - w, near + int(10 / dt))
    if hi <= lo:
        return near
    cs = np.concatenate([[0.0], np.cumsum(g)])
    cs2 = np.concatenate([[0.0], np.cumsum(g * g)])
    idx = np.arange(lo, hi, 10)
    m = (cs[idx + w] - cs[idx - w]) / (2 * w)
    v = (cs2[idx + w] - cs2[idx - w]) / (2 * w) - m * m
    score = v + 1e-6 * np.abs(idx - near)
    return int(idx[np.argmin(score)])


def run_estimate(cols: dict, dt: float, out: Path, fit_fraction: float = 2.0 / 3.0, bootstrap: int = 200,
                 bridges: bool = True, progress: bool = False) -> dict:
    """Close-the-loop on an estimate log; returns the report dict (written by the caller)."""
    t0 = time.perf_counter()
    y = np.asarray(cols.get("estimate", cols.get("stage1")), float)
    g = np.asarray(cols["grf"], float)
    sf = SignalFitter(y, g, dt, fit_fraction, bootstrap)
    base_mse = float(np.mean((g - y)[sf.held] ** 2))
    n_eff = max(10.0, sf.held.sum() / 200.0)
    singles = [sf.fit_set((e,)) for e in EFFECTS]
    selected: list[str] = []
    cur_mse, cur = base_mse, None
    steps, effects = [], []
    while True:
        trials = []
        for e in EFFECTS:
            if e in selected:
                continue
            f = sf.fit_set(tuple(selected + [e]))
            gain = 1 - f["heldout_mse"] / cur_mse
            extra = 2 if e == "gain_offset" else 1
            crit = criterion(n_eff, f["heldout_mse"], cur_mse, extra)
            sig = _significant(f, e)
            trials.append((f["heldout_mse"], e, f, gain, crit, gain >= MIN_GAIN and crit < 0 and sig))
        good = [t for t in trials if t[5]]
        if not good:
            break
        _, e, f, gain, crit, _ = min(good, key=lambda t: t[0])
        steps.append({"added": e, "gain_rel": gain, "criterion": crit})
        effects.append({"name": e, "heldout_gain": math.sqrt(cur_mse) - math.sqrt(f["heldout_mse"]), "heldout_gain_rel": gain})
        selected.append(e)
        cur_mse, cur = f["heldout_mse"], f
    final = cur if cur is not None else {"params": {}, "uncertainty": {}, "corrected": y.copy(), "heldout_mse": base_mse, "setting": {}}
    for e in effects:
        keys = _param_keys(e["name"])
        e["params"] = {k: final["params"][k] for k in keys if k in final["params"]}
        e["uncertainty"] = {k: final["uncertainty"].get(k) for k in keys if k in final["params"]}
        e["driven_by"] = "estimate"
        e["role"] = "identified"
    corrected = final["corrected"]
    feats = {"rate": np.gradient(y, dt)}
    held = sf.held
    st_b = residual_stats(g - y, g, y, feats, held, dt)
    st_a = residual_stats(g - corrected, g, corrected, feats, held, dt)
    analysis_s = time.perf_counter() - t0
    estimators = {"stage1_raw": {"rmse_before": rmse((g - y)[held]), "r2_before": r2(g[held], y[held]),
                                 "rmse_after": rmse((g - corrected)[held]), "r2_after": r2(g[held], corrected[held])}}
    bridged = {}
    t1 = time.perf_counter()
    if bridges:
        from grf_train.closeloop.bridge import fit_bridge

        b_raw = fit_bridge(y, g, sf.fit)
        bridged["bridge on raw estimate"] = b_raw
        estimators["bridge"] = {"rmse_before": rmse((g - b_raw)[held]), "r2_before": r2(g[held], b_raw[held])}
        s = final["setting"]
        if "direction_offset" in selected:
            extra = sf.direction(s["window"], s["threshold"])
        else:  # not selected: still offer the static-friction feature to the network
            extra = sf.direction(0.1, 10.0)
        b_feat = fit_bridge(corrected, g, sf.fit, extra=extra)
        bridged["bridge fed the identified features"] = b_feat
        estimators["bridge"].update(rmse_after=rmse((g - b_feat)[held]), r2_after=r2(g[held], b_feat[held]))
        notes_bridge = ("bridge after = the bridge fed the corrected estimate and the direction state"
                        + ("" if "direction_offset" in selected else " (offered although not selected)"))
    else:
        notes_bridge = ""
    bridge_s = time.perf_counter() - t1
    figs = plots.estimate_plots(out, dt, held, g, y, corrected, bridged)
    from grf_train.closeloop import drift as slow_drift  # time-varying effects (issue 23)

    drift_report = slow_drift.section(cols, corrected, g, dt, sf.fit, held, out, bootstrap,
                                      bridge=bridges)
    figs.append(drift_report["plot"])
    decision = "none significant" if not effects else ", ".join(
        f"{e['name']} (" + ", ".join(f"{k}={v:.4g}" for k, v in e["params"].items()) + ")" for e in effects)
    decision += slow_drift.decision_note(drift_report)
    material = _material(st_b, st_a)
    unexplained = ("Remains: " if material else "nothing material: ") + describe(st_a, "estimate")
    notes = [
        "Estimate log: the physical vocabulary cannot be fitted without joint states; the signal-level "
        "vocabulary (gain and offset, time shift, first-order lag, direction-dependent offset) was used.",
    ]
    if "direction_offset" in selected:
        c = final["params"].get("direction_offset", 0.0)
        notes.append(
            f"The direction-dependent offset ({abs(c):.2f} N, held through rests) is what static friction leaves: "
            "the estimate overshoots when its rate is positive and undershoots when negative, and rest plateaus keep "
            "the sign of the preceding motion. On the paper's leg this is consistent with the authors' explanation "
            "(belt tension acting as static friction on the knee): a torque the motor provides but the joint loses, "
            "which a stage-1 network trained without friction maps into GRF.")
    if notes_bridge:
        notes.append(notes_bridge)
    if "gain_offset" in selected:
        a = final["params"].get("gain", 1.0)
        notes.append(f"Gain {a:.3f}: the estimate swings {1 / a:.2f}x more than the load cell around its mean.")
    n = len(g)
    return {
        "kind": "estimate",
        "robot": None,
        "samples": n,
        "duration_s": n * dt,
        "sample_period_s": dt,
        "split": {"fit_s": [0.0, sf.split * dt], "heldout_s": [sf.split * dt, n * dt]},
        "decision": decision,
        "effects": effects,
        "rmse_before": st_b["rmse"],
        "rmse_after": st_a["rmse"],
        "r2_before": st_b["r2"],
        "r2_after": st_a["r2"],
        "unexplained": unexplained,
        "views": {"estimate": {"before": st_b, "after": st_a}},
        "estimators": estimators,
        "candidates": [_cand(f, base_mse) for f in singles],
        "steps": steps,
        "plots": figs,
        "notes": notes,
        "drift": drift_report,
        "timing": {"analysis_s": analysis_s, "bridge_s": bridge_s},
    }


def _param_keys(name: str) -> list[str]:
    return {"gain_offset": ["gain", "offset"], "time_shift": ["time_shift"], "first_order_lag": ["first_order_lag"],
            "direction_offset": ["direction_offset", "direction_window", "direction_threshold"]}[name]


def _significant(f: dict, e: str) -> bool:
    nominal = {"gain": 1.0}
    for k in _param_keys(e)[:2]:
        if k not in f["params"] or k.startswith("direction_w"):
            continue
        s = f["uncertainty"].get(k)
        d = abs(f["params"][k] - nominal.get(k, 0.0))
        if s is not None and np.isfinite(s) and s > 0 and d >= MIN_T * s:
            return True
        if (s is None or not np.isfinite(s) or s == 0) and d > 0:
            return True
    return False


def _cand(f: dict, base_mse: float) -> dict:
    return {"name": "+".join(f["effects"]), "effects": list(f["effects"]), "params": f["params"],
            "uncertainty": f["uncertainty"], "heldout_rmse": math.sqrt(f["heldout_mse"]),
            "heldout_gain": math.sqrt(base_mse) - math.sqrt(f["heldout_mse"]),
            "heldout_gain_rel": 1 - f["heldout_mse"] / base_mse}
