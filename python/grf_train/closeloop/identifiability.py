"""Identifiability of the fitted effects, from the fit's own design matrix.

For a set of linear effects fitted together, the weighted Gram matrix of their signatures over
the fit part (all views of all logs, as the fit sees them) says what the data can determine:

- its column-normalised form (the signatures' uncentred correlation matrix) has singular values
  ``s``; a direction with ``s`` below ``NEAR_SINGULAR`` is a combination of parameters the data
  hardly constrains (for two effects, ``s^2 = 1 - |corr|``);
- the bootstrap of the joint fit gives the correlation of the parameter estimates (close to
  -1 or +1 for effects the data trades against each other);
- for a confounded pair, the data determines the combination along the selected effect's
  signature: with ``s_b ~ k s_a`` (``k = <s_b, s_a> / <s_a, s_a>``) the fit determines
  ``theta_a + k theta_b``, reported normalised so that the larger coefficient is 1 (e.g.
  ``0.52 hip_coulomb + knee_coulomb = 0.30 N m`` in stance, where hip and knee friction enter
  the vertical GRF in a fixed ratio).
"""

from __future__ import annotations

import math

import numpy as np

from grf_train.closeloop.attribution import UNITS, Attributor, Fit

NEAR_SINGULAR = 0.15  # normalised singular value below which a direction is poorly determined


def gram(att: Attributor, effects: list[str], setting: tuple[int, float]) -> np.ndarray:
    """Weighted Gram matrix (k, k) of the linear ``effects``' signatures on the fit part."""
    st = att.setting(*setting)
    g = st.grams[att.fit_blocks].sum(axis=(0, 1))
    idx = [att.lin.index(e) for e in effects]
    return g[np.ix_(idx, idx)]


def design_svd(att: Attributor, effects: list[str], setting: tuple[int, float]) -> dict:
    """Singular values of the column-normalised design of ``effects`` and its near-singular
    directions (coefficients in parameter units, the largest 1)."""
    lin = [e for e in effects if e in att.lin]
    if not lin:
        return {"effects": [], "singular_values": [], "condition": 1.0, "near_singular": []}
    g = gram(att, lin, setting)
    d = np.sqrt(np.maximum(np.diag(g), 1e-300))
    c = g / np.outer(d, d)
    w, v = np.linalg.eigh(c)
    sv = np.sqrt(np.maximum(w, 0.0))
    near = []
    for i in np.argsort(sv):
        if sv[i] >= NEAR_SINGULAR:
            continue
        coef = v[:, i] / d  # back to parameter units
        coef = coef / coef[np.argmax(np.abs(coef))]
        near.append({"singular_value": float(sv[i]), "direction": {e: float(x) for e, x in zip(lin, coef, strict=True)}})
    return {
        "effects": lin,
        "singular_values": [float(x) for x in sorted(sv, reverse=True)],
        "condition": float(sv.max() / max(sv.min(), 1e-12)),
        "near_singular": near,
    }


def bootstrap_corr(fit: Fit) -> dict[str, float]:
    """Correlation of the bootstrap estimates of every pair of a fit's linear parameters."""
    lin = [e for e in fit.effects if e not in ("state_delay", "sensor_lag")]
    th = fit.boot_theta
    out: dict[str, float] = {}
    if th.ndim != 2 or th.shape[0] < 3 or th.shape[1] != len(lin):
        return out
    for i in range(len(lin)):
        for j in range(i + 1, len(lin)):
            a, b = th[:, i], th[:, j]
            if np.std(a) > 0 and np.std(b) > 0:
                out[f"{lin[i]}+{lin[j]}"] = float(np.corrcoef(a, b)[0, 1])
    return out


def combination(att: Attributor, selected: str, value: float, others: list[str], setting: tuple[int, float]) -> dict:
    """The combination of ``selected`` and ``others`` the data determines, given the selected
    effect's fitted increment ``value`` alone (see module docstring)."""
    effects = [selected] + [o for o in others if o in att.lin]
    g = gram(att, effects, setting)
    coef = {selected: 1.0}
    for i, o in enumerate(effects[1:], start=1):
        coef[o] = float(g[0, i] / g[0, 0]) if g[0, 0] > 0 else 0.0
    top = max(abs(c) for c in coef.values())
    norm = {e: c / top for e, c in coef.items()}
    det = value / top
    unit = UNITS.get(selected, "")
    terms = " + ".join(
        (e if math.isclose(abs(c), 1.0, rel_tol=1e-9) else f"{abs(c):.3g} {e}") if i == 0 or c >= 0
        else f"- {abs(c):.3g} {e}"
        for i, (e, c) in enumerate(sorted(norm.items(), key=lambda kv: abs(kv[1])))
    ).replace("+ -", "-")
    return {"coefficients": norm, "value": float(det), "unit": unit, "text": f"{terms} = {det:.3g} {unit}".strip()}
