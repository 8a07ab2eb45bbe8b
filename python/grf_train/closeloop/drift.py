"""Time-varying effects in close-the-loop: does the measured force drift against the estimate
over the log, and if so, is it the motors warming (a thermal torque-constant drift), the load
cell's zero moving, or no more than a line in time?

Each candidate is fitted on the early part of the log and scored on the later part, in time
(the only honest test of a drift: it must carry forward to data it has not seen). Against the
estimate ``e`` (N; the stage-1 estimate of a two-column log, or the model's estimate of a joint
log) and the measured force ``g``:

- ``none``: ``g ~ a e + b`` (the static gain and offset);
- ``linear_time`` (the null model): ``+ s (k (e - c) + o)`` with ``s = t / T`` the time over the
  fit part's length: gain and offset drifting linearly with time;
- ``load_cell_zero``: ``+ o z(t)`` with ``z = 1 - exp(-t / tau_z)``: a slow offset of the
  measurement, the same at every load, that progresses with time whatever the robot does;
- ``thermal``: ``+ theta (k (e - c) + o)``, ``theta`` the first-order copper state
  ``tau theta' = u - theta`` from a cold start, driven by the heating ``u`` the robot knows at
  run time: the squared joint torques (``I^2 R``, torque being current times the torque
  constant) of a joint log, or the squared stage-1 estimate of a two-column log, each over its
  fit-part median. A warm motor gives less torque per amp than the torque reading assumes, so
  the force's swing against the estimate falls: the gain ``k`` carries the physics.

The time constants are profiled (least squares over a log grid, then refined). Uncertainties:
the linear coefficients by a block bootstrap of the fit part (1 s blocks), the time constant by
a profile-likelihood half-width, the held-out improvement over ``none`` by a block bootstrap of
the held-out part (a 95 % interval).

Telling the thermal drift from a load-cell zero drift: (1) load dependence: the thermal
correction scales with the force (its gain term ``k`` must be significant, at least
:data:`MIN_T` bootstrap sigmas from 0); a zero drift is the same at every load; (2) what drives
it: ``theta`` follows the heating (it cools while the leg is unloaded) where ``z`` follows the
clock. A candidate is named only if it lowers the held-out MSE by at least :data:`MIN_GAIN` with
a 95 % interval above 0; thermal is named only with a significant gain term and when it beats
the zero drift, otherwise an offset-only drift is the load cell's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import lfilter

from grf_train.drift import COPPER_PER_K

CANDIDATES = ("none", "linear_time", "load_cell_zero", "thermal")
#: The mechanical candidates of the bridge check (:func:`mechanical`).
MECHANICAL = ("belt_relaxation", "grease_warming")
#: Time-constant grid of the profile (s), refined by a bounded scalar search around its best.
TAUS_S = (2.0, 5.0, 10.0, 20.0, 30.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 3000.0)
MIN_GAIN = 0.02  # relative held-out MSE reduction a drift must give to be named
MIN_T = 3.0  # bootstrap sigmas the thermal gain term must be from 0
BLOCK_S = 1.0  # bootstrap block length, s


@dataclass
class DriftFit:
    """One candidate fitted on the fit part."""

    name: str
    params: dict[str, float]
    sigma: dict[str, float]
    fit_mse: float
    heldout_mse: float
    pred: np.ndarray = field(repr=False)


def first_order(u: np.ndarray, tau_s: float, dt: float) -> np.ndarray:
    """``theta`` with ``tau theta' = u - theta``, ``theta = 0`` before the first sample (the
    per-sample recursion grf-infer runs, ``alpha = 1 - exp(-dt / tau)``)."""
    a = -math.expm1(-dt / tau_s)
    return lfilter([a], [1.0, -(1.0 - a)], u)


def heating(cols: dict[str, np.ndarray], est: np.ndarray, fit: np.ndarray) -> tuple[np.ndarray, str]:
    """The run-time heating signal (dimensionless, ~1 at the fit part's median) and its name:
    the squared joint torques when the log has them, else the squared stage-1 estimate (the
    log's ``estimate`` / ``stage1`` column, else ``est``)."""
    if "tau1" in cols and "tau2" in cols:
        u, name = cols["tau1"] ** 2 + cols["tau2"] ** 2, "joint_torques_squared"
    else:
        raw = cols.get("estimate", cols.get("stage1", est))
        u, name = np.maximum(np.asarray(raw, float), 0.0) ** 2, "stage1_squared"
    u = np.where(np.isfinite(u), u, 0.0)
    ref = float(np.median(u[fit])) if fit.any() else 0.0
    return u / ref if ref > 0 else u, name


#: Rows whose estimate is below this share of the fit part's median are unloaded (flight, the
#: leg lifted) and neither fitted nor scored; the thermal state still runs through them.
LOADED_FRACTION = 0.1


def loaded(est: np.ndarray, fit: np.ndarray) -> np.ndarray:
    """Rows with a finite estimate of at least :data:`LOADED_FRACTION` of the fit part's
    median (the stance rows a GRF drift can be seen on)."""
    ok = np.isfinite(est)
    med = float(np.median(est[fit & ok])) if (fit & ok).any() else 0.0
    return ok & (est >= LOADED_FRACTION * med)


class JointThermal:
    """The thermal candidate of a joint log, per joint as the plant carries it
    (``leg_sim::thermal``): each motor's state ``theta_j`` the first-order state of its own
    squared logged torque (N^2 m^2), the torque it lost ``kappa theta_j tau_j``, and the force
    that loss takes off the estimate through the static stance map ``f = -J^-T tau``
    (``grf_rs.torque_to_grf``): the design column is that map of ``(theta_1 tau_1, theta_2
    tau_2)``, its coefficient ``-kappa`` (1/(N m)^2) times the line's gain."""

    def __init__(self, robot: object, cols: dict[str, np.ndarray], dt: float, fit: np.ndarray) -> None:
        self.robot, self.dt = robot, dt
        self.q1, self.q2 = (np.asarray(cols[k], float) for k in ("q1", "q2"))
        self.tau = [np.nan_to_num(np.asarray(cols[k], float)) for k in ("tau1", "tau2")]
        u = self.tau[0] ** 2 + self.tau[1] ** 2
        self.ref = float(np.median(u[fit])) if fit.any() else 1.0
        self.ref = self.ref if self.ref > 0 else 1.0

    def columns(self, tau_s: float) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """``(lost_force, state, per_joint_states)``: the force column (N per 1/(N m)^2), the
        summed state over its fit-part median and each joint's state (N^2 m^2)."""
        import grf_rs

        th = [first_order(t * t, tau_s, self.dt) for t in self.tau]
        f = grf_rs.torque_to_grf(self.robot, self.q1, self.q2, th[0] * self.tau[0], th[1] * self.tau[1])
        return np.asarray(f["fz"], float), (th[0] + th[1]) / self.ref, th


class DriftFitter:
    """Fits the time-varying candidates (module doc) on rows ``fit``, scores on ``held``; with
    ``joint`` (a :class:`JointThermal`) the thermal candidate is the per-joint one."""

    def __init__(self, est: np.ndarray, g: np.ndarray, u: np.ndarray, dt: float, fit: np.ndarray,
                 held: np.ndarray, bootstrap: int = 200, seed: int = 0,
                 joint: JointThermal | None = None) -> None:
        self.joint = joint
        self.e, self.g, self.u, self.dt = est, g, u, dt
        self.fitm, self.held = fit, held
        n = len(g)
        self.t = np.arange(n) * dt
        fit_rows = np.flatnonzero(fit)
        self.t_fit = max(float(self.t[fit_rows[-1]]) if len(fit_rows) else 1.0, dt)
        self.centre = float(np.mean(est[fit])) if fit.any() else 0.0
        bl = max(1, int(round(BLOCK_S / dt)))
        self.block = np.arange(n) // bl
        self.bootstrap = bootstrap
        self.rng = np.random.default_rng(seed)

    # --- designs ---------------------------------------------------------------------------------
    def _design(self, name: str, tau: float | None) -> tuple[np.ndarray, list[str]]:
        e = self.e
        cols, names = [e, np.ones_like(e)], ["gain", "offset"]
        if name == "linear_time":
            s = self.t / self.t_fit
            cols += [s * (e - self.centre), s]
            names += ["gain_per_fit_span", "offset_per_fit_span"]
        elif name == "load_cell_zero":
            cols.append(-np.expm1(-self.t / tau))
            names.append("zero_offset")
        elif name == "thermal" and self.joint is not None:
            # a torque loss and nothing else: no offset term (it would trade against the loss
            # wherever the load is steady)
            cols.append(self.joint.columns(tau)[0])
            names.append("thermal_gain")
        elif name == "thermal":
            th = first_order(self.u, tau, self.dt)
            cols += [th * (e - self.centre), th]
            names += ["thermal_gain", "thermal_offset"]
        return np.stack(cols, axis=1), names

    def _solve(self, x: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        m = self.fitm
        xm, gm = x[m], self.g[m]
        if w is not None:
            sw = np.sqrt(w[m])
            xm, gm = xm * sw[:, None], gm * sw
        coef, *_ = np.linalg.lstsq(xm, gm, rcond=None)
        r = self.g[m] - x[m] @ coef
        return coef, float(np.mean(r * r))

    def _profile(self, name: str) -> tuple[float, float, list[tuple[float, float]]]:
        """Best time constant, its 1-sigma half-width (profile likelihood) and the grid."""
        grid = [(tau, self._solve(self._design(name, tau)[0])[1]) for tau in TAUS_S]
        k = int(np.argmin([s for _, s in grid]))
        lo = math.log(TAUS_S[max(k - 1, 0)])
        hi = math.log(TAUS_S[min(k + 1, len(TAUS_S) - 1)])
        res = minimize_scalar(lambda lt: self._solve(self._design(name, math.exp(lt))[0])[1],
                              bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
        best = math.exp(float(res.x))
        sse = float(res.fun)
        grid.append((best, sse))
        # 1 sigma where the fit MSE rises by MSE / n_eff (rows are strongly correlated: one
        # effective sample per bootstrap block), from a parabola in log tau through best / h,
        # best, best * h
        n_eff = max(10.0, float(len(np.unique(self.block[self.fitm]))))
        h = 0.05
        lo_s, hi_s = (self._solve(self._design(name, best * f)[0])[1] for f in (math.exp(-h), math.exp(h)))
        curv = (lo_s + hi_s - 2.0 * sse) / (h * h)
        half = best * math.sqrt(2.0 * sse / n_eff / curv) if curv > 0 else float("inf")
        return best, half, grid

    def fit(self, name: str) -> DriftFit:
        """Fit one candidate on the fit part; its held-out MSE and uncertainties."""
        tau, tau_sigma = None, None
        if name in ("load_cell_zero", "thermal"):
            tau, tau_sigma, _ = self._profile(name)
        x, names = self._design(name, tau)
        coef, fit_mse = self._solve(x)
        pred = x @ coef
        r = (self.g - pred)[self.held]
        params = dict(zip(names, map(float, coef), strict=True))
        sigma = self._coef_sigma(x, names)
        if tau is not None:
            key = "tau_s" if name == "thermal" else "zero_tau_s"
            params[key], sigma[key] = float(tau), float(tau_sigma)
        return DriftFit(name, params, sigma, fit_mse, float(np.mean(r * r)), pred)

    def _coef_sigma(self, x: np.ndarray, names: list[str]) -> dict[str, float]:
        """Bootstrap spread of the coefficients: the fit part's blocks drawn with replacement
        (per-block normal equations, summed with the draw's counts)."""
        m = self.fitm
        blocks, inv = np.unique(self.block[m], return_inverse=True)
        if self.bootstrap < 2 or len(blocks) < 2:
            return {k: float("nan") for k in names}
        z = np.concatenate([x[m], self.g[m][:, None]], axis=1)
        grams = np.zeros((len(blocks), z.shape[1], z.shape[1]))
        np.add.at(grams, inv, np.einsum("ni,nj->nij", z, z))
        counts = np.stack([np.bincount(self.rng.integers(0, len(blocks), len(blocks)),
                                       minlength=len(blocks)) for _ in range(self.bootstrap)])
        gb = np.einsum("bk,kij->bij", counts.astype(float), grams)
        k = len(names)
        scale = np.maximum(np.abs(np.diagonal(gb[:, :k, :k], axis1=1, axis2=2)).max(), 1.0)
        th = np.linalg.solve(gb[:, :k, :k] + 1e-12 * scale * np.eye(k), gb[:, :k, k:])[:, :, 0]
        return dict(zip(names, map(float, np.std(th, axis=0)), strict=True))

    def improvement(self, base: DriftFit, cand: DriftFit) -> dict[str, float]:
        """Held-out MSE reduction of ``cand`` over ``base`` (N^2) with a 95 % block-bootstrap
        interval over the held-out part's blocks."""
        d = (self.g - base.pred) ** 2 - (self.g - cand.pred) ** 2
        blocks = self.block[self.held]
        ub, inv = np.unique(blocks, return_inverse=True)
        sums = np.bincount(inv, weights=d[self.held], minlength=len(ub))
        counts = np.bincount(inv, minlength=len(ub)).astype(float)
        boot = []
        for _ in range(max(self.bootstrap, 2)):
            k = self.rng.integers(0, len(ub), len(ub))
            boot.append(sums[k].sum() / counts[k].sum())
        lo, hi = np.percentile(boot, [2.5, 97.5])
        return {"mse_reduction": float(d[self.held].mean()), "ci95": [float(lo), float(hi)],
                "rel": float(d[self.held].mean() / base.heldout_mse) if base.heldout_mse > 0 else 0.0}


def physical(params: dict[str, float], tau_s: float) -> dict[str, float | str]:
    """What a thermal fit would mean for a motor: the relative fall of torque per amp at the
    state the fit part ends near (1 in stance, settled), and the winding temperature rise that
    copper's coefficient of resistance (:data:`grf_train.drift.COPPER_PER_K`) gives for it when
    the torque reading assumes the cold winding's resistance."""
    a = params.get("gain", 0.0)
    k = params.get("thermal_gain", 0.0)
    rel = -k / a if a else float("nan")
    return {"torque_per_amp_fall_per_state": rel,
            "winding_rise_k_per_state": rel / COPPER_PER_K if math.isfinite(rel) else float("nan"),
            "time_constant_s": tau_s,
            "meaning": ("a warm winding: the torque per amp the reading assumes is "
                        f"{100 * rel:.1f} % high per unit of heating state, a winding "
                        f"{rel / COPPER_PER_K:.0f} K above its cold value by copper's "
                        f"{COPPER_PER_K}/K, settling with a {tau_s:.0f} s time constant")
            if math.isfinite(rel) else "the fit has no gain"}


def joint_physical(params: dict[str, float], tau_s: float, scale: float, joint: JointThermal) -> dict:
    """What a per-joint thermal fit (:class:`JointThermal`) means: the torque-per-amp fall per
    N^2 m^2 of state ``kappa = -thermal_gain / (gain * scale)`` (``scale`` the static torque
    scale the estimate already carries; the effect ``thermal_gain`` of the robot file), the
    robot's true static torque scale ``gain * scale``, and each motor's settled fall and
    winding temperature rise at the end of the fit part's heating."""
    a, k = params.get("gain", 0.0), params.get("thermal_gain", 0.0)
    kappa = -k / (a * scale) if a and scale else float("nan")
    _, _, th = joint.columns(tau_s)
    falls = [float(kappa * np.median(t[-max(1, int(round(10.0 / joint.dt))):])) for t in th]
    rises = [fall / COPPER_PER_K for fall in falls]
    return {"thermal_gain_per_nm2": kappa, "time_constant_s": tau_s, "torque_scale": a * scale,
            "torque_fall_at_end": {"hip": falls[0], "knee": falls[1]},
            "winding_rise_k_at_end": {"hip": rises[0], "knee": rises[1]},
            "robot_effects": {"thermal_tau": tau_s, "thermal_gain": max(kappa, 0.0),
                              "torque_scale": a * scale},
            "meaning": (f"warm windings: {kappa:.3g} of the torque per amp lost per N^2 m^2 of each motor's "
                        f"squared-torque state, settling with a {tau_s:.1f} s time constant; at the log's end the "
                        f"hip gives {100 * falls[0]:.1f} % and the knee {100 * falls[1]:.1f} % less torque than "
                        f"the reading assumes ({rises[0]:.0f} K and {rises[1]:.0f} K by copper's "
                        f"{COPPER_PER_K}/K)") if math.isfinite(kappa) else "the fit has no gain"}


def analyse(cols: dict[str, np.ndarray], est: np.ndarray, g: np.ndarray, dt: float,
            fit: np.ndarray, held: np.ndarray, bootstrap: int = 200, robot: object | None = None,
            scale: float = 1.0) -> dict:
    """Fit every candidate, choose (module doc), and report; ``fit`` / ``held`` are row masks
    (held-out rows later in time than the fit rows). With ``robot`` (a ``grf_rs.Robot``) and
    joint columns, the thermal candidate is per joint (:class:`JointThermal`; ``scale`` the
    static torque scale already in ``est``) and reported in the robot file's units. Returns a
    JSON-ready dict with the predictions ``before`` and ``after`` (arrays, for the plot;
    dropped by the caller)."""
    fit, held = loaded(est, fit) & fit, loaded(est, fit) & held
    u, driver = heating(cols, est, fit)
    joint = (JointThermal(robot, cols, dt, fit)
             if robot is not None and all(k in cols for k in ("q1", "q2", "tau1", "tau2")) else None)
    if joint is not None:
        driver = "each_joint_torque_squared"
    f = DriftFitter(est, g, u, dt, fit, held, bootstrap, joint=joint)
    fits = {name: f.fit(name) for name in CANDIDATES}
    base = fits["none"]
    out_c = {}
    for name, fi in fits.items():
        out_c[name] = {"params": fi.params, "uncertainty": fi.sigma, "fit_rmse": math.sqrt(fi.fit_mse),
                       "heldout_rmse": math.sqrt(fi.heldout_mse)}
        if name != "none":
            out_c[name]["vs_none"] = f.improvement(base, fi)

    def named(name: str) -> bool:
        imp = out_c[name]["vs_none"]
        return imp["rel"] >= MIN_GAIN and imp["ci95"][0] > 0

    th = fits["thermal"]
    k, ks = th.params["thermal_gain"], th.sigma.get("thermal_gain", float("nan"))
    load_dependent = bool(math.isfinite(ks) and ks > 0 and abs(k) >= MIN_T * ks)
    if joint is not None:
        # a warm winding gives less torque, never more: a gain of the other sign is no thermal drift
        load_dependent = load_dependent and k < 0
    thermal_ok = named("thermal") and load_dependent and th.heldout_mse <= fits["load_cell_zero"].heldout_mse
    zero_ok = named("load_cell_zero")
    if thermal_ok:
        effect = "thermal"
    elif zero_ok:
        effect = "load_cell_zero"
    elif named("thermal") and not load_dependent:
        effect = "load_cell_zero" if fits["load_cell_zero"].heldout_mse < base.heldout_mse else "none"
    else:
        effect = "none"
    chosen = fits[effect]
    null = fits["linear_time"]
    result: dict = {
        "effect": effect,
        "driver": driver if effect == "thermal" else ("time" if effect == "load_cell_zero" else None),
        "params": chosen.params,
        "uncertainty": chosen.sigma,
        "heldout_rmse_before": math.sqrt(base.heldout_mse),
        "heldout_rmse_after": math.sqrt(chosen.heldout_mse),
        "heldout_rmse_null": math.sqrt(null.heldout_mse),
        "vs_none": out_c[effect].get("vs_none"),
        "vs_null": f.improvement(null, chosen) if effect != "none" else None,
        "thermal_gain_t": float(abs(k) / ks) if math.isfinite(ks) and ks > 0 else None,
        "candidates": out_c,
        "fit_s": [float(f.t[fit][0]), float(f.t[fit][-1])] if fit.any() else None,
        "heldout_s": [float(f.t[held][0]), float(f.t[held][-1])] if held.any() else None,
    }
    if effect == "load_cell_zero" and joint is not None:
        # the robot file's sensing effect (leg_sim::sensors): the zero reached, its time constant
        result["robot_effects"] = {"loadcell_drift": chosen.params["zero_offset"],
                                   "loadcell_drift_tau": chosen.params["zero_tau_s"]}
    if effect == "thermal" and joint is not None:
        result["physical"] = joint_physical(chosen.params, chosen.params["tau_s"], scale, joint)
        result["robot_effects"] = result["physical"]["robot_effects"]
    elif effect == "thermal":
        result["physical"] = physical(chosen.params, chosen.params["tau_s"])
    result["verdict"] = verdict(result, load_dependent)
    result["before"], result["after"] = base.pred, chosen.pred
    return result


def verdict(r: dict, load_dependent: bool) -> str:
    """One paragraph: the effect, its parameters, against the null model, what remains."""
    c = r["candidates"]
    b, a, nl = r["heldout_rmse_before"], r["heldout_rmse_after"], r["heldout_rmse_null"]
    if r["effect"] == "none":
        th = c["thermal"]["vs_none"]
        return (f"no drift named: held-out RMSE {b:.3f} N without one; the thermal candidate gives "
                f"{th['rel'] * 100:+.1f} % MSE (95 % interval {th['ci95'][0]:.3g} to "
                f"{th['ci95'][1]:.3g} N^2), the linear-in-time null {nl:.3f} N"
                + ("" if load_dependent else "; no load-dependent (gain) term"))
    p, s = r["params"], r["uncertainty"]
    if r["effect"] == "thermal" and "thermal_gain_per_nm2" in r["physical"]:
        ph = r["physical"]
        head = (f"thermal torque-constant drift driven by {r['driver']}: tau {p['tau_s']:.1f} "
                f"+- {s['tau_s']:.2g} s, thermal_gain {ph['thermal_gain_per_nm2']:.4g} per N^2 m^2 "
                f"(+- {s['thermal_gain'] / max(abs(p['gain']), 1e-12):.2g}); {ph['meaning']}")
    elif r["effect"] == "thermal":
        ph = r["physical"]
        head = (f"thermal torque-constant drift driven by {r['driver']}: tau {p['tau_s']:.1f} "
                f"+- {s['tau_s']:.2g} s, gain {p['thermal_gain']:.4g} +- {s['thermal_gain']:.2g} "
                f"per unit state, offset {p['thermal_offset']:.3g} +- {s['thermal_offset']:.2g} N; "
                f"{ph['meaning']}")
    else:
        head = (f"load-cell zero drift (an offset the same at every load, following time): "
                f"{p['zero_offset']:.3g} +- {s['zero_offset']:.2g} N settling with tau "
                f"{p['zero_tau_s']:.1f} s")
    imp = r["vs_none"]
    return (f"{head}. Held-out RMSE {b:.3f} -> {a:.3f} N (MSE -{imp['mse_reduction']:.3g} N^2, "
            f"95 % interval {imp['ci95'][0]:.3g} to {imp['ci95'][1]:.3g}); the linear-in-time null "
            f"model {nl:.3f} N. Remains: {a:.3f} N RMSE that no slow drift explains (the fast "
            "dynamics the static gain cannot follow).")


#: Time constants the bridge check chooses among (s), by an inner split of the fit part.
BRIDGE_TAUS_S = (10.0, 30.0, 100.0, 300.0)
#: The inner split: the last this share of the fit rows (in time) validates the time constant.
INNER_SHARE = 0.25


def _line_drift(x: np.ndarray, g: np.ndarray, drv: np.ndarray | None, fit: np.ndarray,
                gain_term: bool = True) -> tuple[np.ndarray, dict[str, float]]:
    """The drift part of ``g ~ a x + b + drv (k (x - c) + o)`` fitted on ``fit`` (the
    deployed recipe fits it with the bridge's skip line), for every row (N), and the
    coefficients (``gain``, ``offset``, ``drift_gain``, ``drift_offset``)."""
    if drv is None:
        return np.zeros(len(x)), {}
    c = float(np.mean(x[fit]))
    cols = [x, np.ones(len(x))] + ([drv * (x - c)] if gain_term else []) + [drv]
    a = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(a[fit], g[fit], rcond=None)
    names = ["gain", "offset"] + (["drift_gain"] if gain_term else []) + ["drift_offset"]
    return a[:, 2:] @ coef[2:], dict(zip(names, map(float, coef), strict=True))


def _line_cols(x: np.ndarray, g: np.ndarray, extra: list[np.ndarray], names: list[str], fit: np.ndarray,
               dt: float, draws: int = 100, seed: int = 0,
               static: int = 0) -> tuple[np.ndarray, dict[str, float], dict[str, float]]:
    """The drift part of ``g ~ a x + b + sum_i c_i extra_i`` fitted on ``fit``, for every row
    (N; the terms after the first ``static`` extra ones, which are fitted but left to the
    bridge), the coefficients (``gain``, ``offset``, then ``names``) and their block-bootstrap
    sigmas (the fit part's :data:`BLOCK_S` blocks drawn with replacement)."""
    a = np.stack([x, np.ones(len(x)), *extra], axis=1)
    coef, *_ = np.linalg.lstsq(a[fit], g[fit], rcond=None)
    allnames = ["gain", "offset", *names]
    blocks = (np.arange(len(x)) // max(1, int(round(BLOCK_S / dt))))[fit]
    ub, inv = np.unique(blocks, return_inverse=True)
    z = np.concatenate([a[fit], g[fit][:, None]], axis=1)
    grams = np.zeros((len(ub), z.shape[1], z.shape[1]))
    np.add.at(grams, inv, np.einsum("ni,nj->nij", z, z))
    rng = np.random.default_rng(seed)
    k = a.shape[1]
    th = []
    for _ in range(draws if len(ub) > 1 else 0):
        gb = np.tensordot(np.bincount(rng.integers(0, len(ub), len(ub)), minlength=len(ub)).astype(float), grams, 1)
        th.append(np.linalg.lstsq(gb[:k, :k], gb[:k, k], rcond=None)[0])
    sig = np.std(th, axis=0) if th else np.full(k, np.nan)
    k0 = 2 + static
    return (a[:, k0:] @ coef[k0:], dict(zip(allnames, map(float, coef), strict=True)),
            dict(zip(allnames, map(float, sig), strict=True)))


def block_improvement(g: np.ndarray, before: np.ndarray, after: np.ndarray, held: np.ndarray,
                      dt: float, draws: int = 200, seed: int = 0) -> dict[str, float]:
    """Held-out MSE reduction from ``before`` to ``after`` (N^2) with a 95 % interval from a
    bootstrap of the held-out part's :data:`BLOCK_S` blocks, and its share of the before MSE."""
    d = ((g - before) ** 2 - (g - after) ** 2)[held]
    blocks = (np.arange(len(g)) // max(1, int(round(BLOCK_S / dt))))[held]
    ub, inv = np.unique(blocks, return_inverse=True)
    sums = np.bincount(inv, weights=d, minlength=len(ub))
    counts = np.bincount(inv, minlength=len(ub)).astype(float)
    rng = np.random.default_rng(seed)
    boot = []
    for _ in range(max(draws, 2)):
        k = rng.integers(0, len(ub), len(ub))
        boot.append(sums[k].sum() / counts[k].sum())
    lo, hi = np.percentile(boot, [2.5, 97.5])
    base = float(np.mean((g - before)[held] ** 2))
    return {"mse_reduction": float(d.mean()), "ci95": [float(lo), float(hi)],
            "rel": float(d.mean() / base) if base > 0 else 0.0}


def through_bridge(cols: dict[str, np.ndarray], g: np.ndarray, dt: float, fit: np.ndarray,
                   held: np.ndarray, steps: int = 400) -> dict:
    """The candidates carried as the deployed estimator carries them: the drift part fitted with
    the static line on the raw stage-1 estimate, a bridge (``closeloop.bridge``) trained on the
    fit part on what the drift leaves, the two added; scored on the held-out part.

    The slow drift only shows once the bridge has removed the fast mismatch (against the raw
    estimate the static gain's residual, a few N, hides it), so for two-column logs this is the
    check that decides. The thermal time constant is chosen among :data:`BRIDGE_TAUS_S` on an
    inner split of the fit part (its last :data:`INNER_SHARE` in time), never on the held-out
    part."""
    from grf_train.closeloop.bridge import fit_bridge

    x = np.asarray(cols.get("estimate", cols.get("stage1")), float)
    u, driver = heating(cols, x, fit)
    t = np.arange(len(x)) * dt
    fit_rows = np.flatnonzero(fit)
    span = max(float(t[fit_rows[-1]]) if len(fit_rows) else 1.0, dt)
    cut = fit_rows[int((1.0 - INNER_SHARE) * len(fit_rows))] if len(fit_rows) else 0
    inner_fit, inner_val = fit & (np.arange(len(x)) < cut), fit & (np.arange(len(x)) >= cut)

    coefs: dict[str, dict[str, float]] = {}

    def carried(drv: np.ndarray | None, fm: np.ndarray, gain_term: bool = True,
                name: str = "") -> np.ndarray:
        dp, coef = _line_drift(x, g, drv, fm, gain_term)
        coefs[name] = coef
        return fit_bridge(x, g - dp, fm, steps=steps) + dp

    def mse(p: np.ndarray, m: np.ndarray) -> float:
        return float(np.mean((g - p)[m] ** 2))

    inner = {tau: mse(carried(first_order(u, tau, dt), inner_fit), inner_val) for tau in BRIDGE_TAUS_S}
    tau = min(inner, key=inner.__getitem__)
    preds = {"none": carried(None, fit, name="none"),
             "linear_time": carried(t / span, fit, name="linear_time"),
             "load_cell_zero": carried(t / span, fit, gain_term=False, name="load_cell_zero"),
             "thermal": carried(first_order(u, tau, dt), fit, name="thermal")}
    out = {name: {"heldout_rmse": math.sqrt(mse(p, held)), "params": coefs[name],
                  **({"vs_none": block_improvement(g, preds["none"], p, held, dt)}
                     if name != "none" else {})}
           for name, p in preds.items()}
    out["thermal"]["params"]["tau_s"] = tau
    inner_all = {"thermal": {f"{k:g}": v for k, v in inner.items()}}
    # --- the mechanical candidates (module doc of :func:`mechanical`) ---
    for name, (terms, p, tau_name, inner_m) in mechanical(x, g, dt, fit, inner_fit, inner_val, steps).items():
        preds[name] = p
        out[name] = {"heldout_rmse": math.sqrt(mse(p, held)), "params": terms["params"] | {tau_name: terms["tau"]},
                     "uncertainty": terms["sigma"], "physical": terms["physical"],
                     "vs_none": block_improvement(g, preds["none"], p, held, dt)}
        inner_all[name] = inner_m
    return {"driver": driver, "tau_s": tau,
            "inner_validation_mse": inner_all["thermal"], "inner_validation_mse_all": inner_all,
            "candidates": out, "steps": steps, "preds": preds}


#: Time constants (s) the mechanical candidates choose among on the inner split.
MECH_TAUS_S = (10.0, 30.0, 100.0, 300.0)


def mechanical(x: np.ndarray, g: np.ndarray, dt: float, fit: np.ndarray, inner_fit: np.ndarray,
               inner_val: np.ndarray, steps: int) -> dict[str, tuple[dict, np.ndarray, str, dict]]:
    """The next candidates after the thermal one, each a physical model of the knee's belt
    drive fitted with the bridge as :func:`through_bridge` fits the others:

    - ``belt_relaxation``: the belt's tension relaxing under load (stress relaxation of the
      tensioned belt, a creep that follows time under tension): ``r(t) = 1 - exp(-t / tau_b)``;
      the tension sets both the friction the belt puts on the knee (a force offset of the sign
      of the last motion, ``d(t)``, the direction state held through rests) and its stretch
      under load (a gain on the force): drift ``r (k (x - c) + h d)``; ``h`` (N) the change of
      the friction offset, ``k`` the change of the gain, when fully relaxed.
    - ``grease_warming``: the friction falling as the grease warms: a grease temperature state
      ``w``, first-order (``tau_g``) in the frictional heating, which is the motion (``|x'|``,
      the estimate's rate over its fit-part median; nothing while at rest); drift ``w (h d +
      o)``; ``h`` (N per unit state) the friction offset's change, ``o`` a level change.

    Each time constant is chosen among :data:`MECH_TAUS_S` on the inner split; the linear terms
    come with block-bootstrap sigmas of the line fit. Returns per candidate ``(terms,
    prediction, tau key, inner validation MSE per tau)``."""
    from grf_train.closeloop.bridge import fit_bridge
    from grf_train.closeloop.signal_level import direction_state
    from grf_train.closeloop.signals import savgol

    t = np.arange(len(x)) * dt
    d = direction_state(x, dt, 0.1, 10.0)
    c = float(np.mean(x[fit]))
    rate = np.abs(savgol(x, dt, 1, 0.1, 2))
    ref = float(np.median(rate[fit])) or 1.0

    # the static friction offset ``f d`` sits in the line of both (so that the drift is its
    # change), and is left to the bridge, which sees it in its window as it does for the others
    def design(name: str, tau: float) -> tuple[list[np.ndarray], list[str]]:
        if name == "belt_relaxation":
            r = -np.expm1(-t / tau)
            return [d, r * (x - c), r * d], ["friction", "gain_change", "friction_change"]
        w = first_order(rate / ref, tau, dt)
        return [d, w * d, w], ["friction", "friction_change", "level_change"]

    def carried(name: str, tau: float, fm: np.ndarray) -> tuple[np.ndarray, dict, dict]:
        cols, names = design(name, tau)
        dp, coef, sig = _line_cols(x, g, cols, names, fm, dt, static=1)
        return fit_bridge(x, g - dp, fm, steps=steps) + dp, coef, sig

    out = {}
    for name, tau_name in (("belt_relaxation", "tau_b_s"), ("grease_warming", "tau_g_s")):
        inner = {}
        for tau in MECH_TAUS_S:
            p, _, _ = carried(name, tau, inner_fit)
            inner[f"{tau:g}"] = float(np.mean((g - p)[inner_val] ** 2))
        tau = float(min(inner, key=inner.__getitem__))
        p, coef, sig = carried(name, tau, fit)
        cols, _ = design(name, tau)
        end = float(np.mean(cols[-1][fit][-max(1, int(round(10.0 / dt))):])) if fit.any() else float("nan")
        f0, df = coef["friction"], coef["friction_change"]
        if name == "belt_relaxation":
            state_end = float(-np.expm1(-t[fit][-1] / tau)) if fit.any() else float("nan")
            phys = (f"belt tension relaxing with tau {tau:g} s: the friction offset of the last motion's sign, "
                    f"{f0:+.3g} N on a fresh belt, changes by {df:+.3g} N when fully relaxed and the force's gain by "
                    f"{coef['gain_change']:+.4g} ({100 * state_end:.0f} % relaxed at the fit part's end)")
        else:
            state_end = end
            phys = (f"grease warming with tau {tau:g} s: the friction offset of the last motion's sign, {f0:+.3g} N "
                    f"cold, changes by {df:+.3g} N per unit of the motion-heating state ({state_end:.2f} at the fit "
                    f"part's end), the level by {coef['level_change']:+.3g} N")
        out[name] = ({"params": coef, "sigma": sig, "tau": tau, "physical": phys, "state_at_fit_end": state_end},
                     p, tau_name, inner)
    return out


def plot(out: Path, dt: float, g: np.ndarray, before: np.ndarray, after: np.ndarray,
         fit: np.ndarray, held: np.ndarray, effect: str,
         base: str = "gain and offset") -> str:
    """Residual against time, 1 s means, before (static gain and offset) and after the drift;
    the fit / held-out split marked. Returns the file name."""
    from grf_train.closeloop.plots import _save, plt

    n = len(g)
    bl = max(1, int(round(BLOCK_S / dt)))
    nb = n // bl
    rows = (fit | held)[: nb * bl].reshape(nb, bl)
    t = (np.arange(nb) + 0.5) * bl * dt
    fig, ax = plt.subplots(figsize=(10, 4))
    for lab, p in ((f"before ({base})", before), (f"after ({base} + {effect})", after)):
        r = (g - p)[: nb * bl].reshape(nb, bl)
        m = np.where(rows.sum(1) > 0, (r * rows).sum(1) / np.maximum(rows.sum(1), 1), np.nan)
        ax.plot(t, m, marker=".", lw=0.8, label=lab)
    split = np.flatnonzero(held)
    if len(split):
        ax.axvline(split[0] * dt, color="k", ls="--", lw=0.8, label="fit | held-out")
    ax.axhline(0, color="grey", lw=0.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("residual, 1 s mean (N)")
    ax.set_title("measured minus estimate over time")
    ax.legend(fontsize=8)
    return _save(fig, out / "drift_residual_time.png")


def section(cols: dict[str, np.ndarray], est: np.ndarray, g: np.ndarray, dt: float, fit: np.ndarray,
            held: np.ndarray, out: Path, bootstrap: int = 200, bridge: bool = False,
            robot: object | None = None, scale: float = 1.0) -> dict:
    """:func:`analyse` plus its plot, as the report's ``drift`` section (no arrays). With
    ``bridge`` (two-column logs), also :func:`through_bridge`, which then decides: the effect
    is the best-scoring drift that lowers the bridge's held-out MSE by at least
    :data:`MIN_GAIN` with a 95 % interval above 0 (thermal over the offset-only zero drift
    only when its load-dependent term scores better)."""
    r = analyse(cols, est, g, dt, fit, held, bootstrap, robot=robot, scale=scale)
    before, after = r.pop("before"), r.pop("after")
    if bridge:
        b = through_bridge(cols, g, dt, fit, held)
        preds = b.pop("preds")
        r["linear_stage"] = {k: r[k] for k in ("effect", "params", "uncertainty", "verdict",
                                               "heldout_rmse_before", "heldout_rmse_after")}
        r["through_bridge"] = b
        c = b["candidates"]
        physical_names = ("thermal", "load_cell_zero", *MECHANICAL)
        ok = [k for k in (*physical_names, "linear_time")
              if c[k]["vs_none"]["rel"] >= MIN_GAIN and c[k]["vs_none"]["ci95"][0] > 0]
        effect = min(ok, key=lambda k: c[k]["heldout_rmse"]) if ok else "none"
        if effect == "linear_time":  # the null model: name the physical one it does not beat
            phys = [k for k in physical_names if k in ok]
            effect = min(phys, key=lambda k: c[k]["heldout_rmse"]) if phys else "linear_time"
        before, after = preds["none"], preds[effect]
        r["effect"] = effect
        r["driver"] = b["driver"] if effect == "thermal" else ("time" if effect != "none" else None)
        r["params"] = c[effect].get("params", {})
        r["uncertainty"] = ({"tau_s": "chosen on an inner split"} if effect == "thermal"
                            else c[effect].get("uncertainty", {}))
        r["ranking"] = sorted(((k, v["heldout_rmse"]) for k, v in c.items()), key=lambda kv: kv[1])
        r["heldout_rmse_before"] = c["none"]["heldout_rmse"]
        r["heldout_rmse_after"] = c[effect]["heldout_rmse"]
        r["heldout_rmse_null"] = c["linear_time"]["heldout_rmse"]
        r["vs_none"] = c[effect].get("vs_none")
        r["vs_null"] = (block_improvement(g, preds["linear_time"], preds[effect], held, dt)
                        if effect not in ("none", "linear_time") else None)
        if effect == "thermal":
            p = r["params"]
            r["physical"] = physical({"gain": p["gain"], "thermal_gain": p["drift_gain"]}, p["tau_s"])
        r["verdict"] = bridge_verdict(r)
    r["plot"] = plot(out, dt, g, before, after, fit, held, r["effect"],
                     "bridge" if bridge else "gain and offset")
    return r


def bridge_verdict(r: dict) -> str:
    """The verdict of the bridge check (:func:`section` with ``bridge``)."""
    c = r["through_bridge"]["candidates"]
    b, a, nl = r["heldout_rmse_before"], r["heldout_rmse_after"], r["heldout_rmse_null"]
    th = c["thermal"]
    if r["effect"] == "none":
        return (f"no drift named: the bridge's held-out RMSE {b:.3f} N; thermal "
                f"{th['heldout_rmse']:.3f} N ({100 * th['vs_none']['rel']:+.1f} % MSE, 95 % "
                f"interval {th['vs_none']['ci95'][0]:.3g} to {th['vs_none']['ci95'][1]:.3g} N^2), "
                f"the linear-in-time null {nl:.3f} N")
    p = r["params"]
    imp = r["vs_none"]
    if r["effect"] == "thermal":
        head = (f"thermal torque-constant drift driven by {r['driver']} (carried through the bridge): "
                f"tau {p['tau_s']:.0f} s (chosen on an inner split of the fit part), gain "
                f"{p['drift_gain']:.4g} per unit state against the line's {p['gain']:.3f}, offset "
                f"{p['drift_offset']:.3g} N per unit state; {r['physical']['meaning']}")
    elif r["effect"] == "load_cell_zero":
        head = f"load-cell zero drift: {p['drift_offset']:.3g} N over the fit part's length, the same at every load"
    elif r["effect"] in MECHANICAL:
        sg = r.get("uncertainty", {})
        terms = ", ".join(f"{k} {v:+.4g} +- {sg.get(k, float('nan')):.2g}" for k, v in p.items()
                          if k not in ("gain", "offset", "friction") and not k.endswith("_s"))
        head = f"{c[r['effect']]['physical']} ({terms}; carried through the bridge)"
    else:
        head = "a drift linear in time (the null model; no physical candidate beats it)"
    vn = r.get("vs_null")
    null = (f"; against the linear-in-time null ({nl:.3f} N) {vn['mse_reduction']:+.3g} N^2 "
            f"(95 % interval {vn['ci95'][0]:.3g} to {vn['ci95'][1]:.3g})") if vn else ""
    separable = ""
    if vn:
        separable = (" It is separable from the null model on this log (the interval is above 0)."
                     if vn["ci95"][0] > 0 else
                     " It is not separable from the null model on this log (the interval includes 0): the data "
                     "supports a slow drift, not which physical cause it has.")
    ranking = "; ".join(f"{k} {v:.3f}" for k, v in r.get("ranking", []))
    return (f"{head}. The bridge's held-out RMSE {b:.3f} -> {a:.3f} N (MSE {100 * imp['rel']:.1f} % "
            f"lower, 95 % interval {imp['ci95'][0]:.3g} to {imp['ci95'][1]:.3g} N^2){null}.{separable} "
            f"Held-out RMSE by candidate (N): {ranking}. "
            f"Remains: {a:.3f} N RMSE; the drift explains a share of the bridge's error, not most of it.")


def decision_note(d: dict) -> str:
    """A clause for the report's one-line decision naming the drift (empty for none)."""
    if d.get("effect", "none") == "none":
        return ""
    ps = ", ".join(f"{k}={v:.4g}" for k, v in d["params"].items() if isinstance(v, float))
    return f"; drift over time: {d['effect']} ({ps})"


def markdown(d: dict) -> list[str]:
    """The report.md lines of a ``drift`` section."""
    lines = ["## Drift over time (fit early, scored later)", "", f"**{d['effect']}**: {d['verdict']}", "",
             "| candidate | held-out RMSE (N) | MSE reduction vs none (N^2, 95 % interval) | parameters |",
             "| --- | --- | --- | --- |"]
    for name, c in d["candidates"].items():
        imp = c.get("vs_none")
        iv = "-" if not imp else f"{imp['mse_reduction']:.3g} ({imp['ci95'][0]:.3g} to {imp['ci95'][1]:.3g})"
        ps = ", ".join(f"{k}={v:.4g}+-{(c['uncertainty'].get(k) or float('nan')):.2g}"
                       for k, v in c["params"].items())
        lines.append(f"| {name} | {c['heldout_rmse']:.3f} | {iv} | {ps} |")
    if d.get("through_bridge"):
        tb = d["through_bridge"]
        lines += ["", "Carried through a bridge (drift fitted with the static line, a bridge on "
                  f"the rest; thermal tau {tb['tau_s']:g} s chosen on an inner split):", "",
                  "| candidate | bridge held-out RMSE (N) | MSE reduction vs none (N^2, 95 % interval) | parameters |",
                  "| --- | --- | --- | --- |"]
        for name, c in tb["candidates"].items():
            imp = c.get("vs_none")
            iv = "-" if not imp else f"{imp['mse_reduction']:.3g} ({imp['ci95'][0]:.3g} to {imp['ci95'][1]:.3g})"
            sg = c.get("uncertainty") or {}
            ps = ", ".join(f"{k}={v:.4g}" + (f"+-{sg[k]:.2g}" if k in sg else "") for k, v in c["params"].items())
            lines.append(f"| {name} | {c['heldout_rmse']:.3f} | {iv} | {ps} |")
    lines += ["", f"![drift residual]({d['plot']})", ""]
    return lines
