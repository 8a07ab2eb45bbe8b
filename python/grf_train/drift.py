"""Slow drift of the measured force against the stage-1 estimate: a first-order thermal state.

What it is for: over a session the load cell's force against the stage-1 estimate falls
(``grf_train.bridge.rest_drift``), and no window of stage-1 outputs a few hundred ms long can
see it. The motors' windings warm up with the copper losses ``I^2 R``; a warm motor gives less
torque per amp than the torque reading assumes (and its winding resistance rises by copper's
0.0039/K), so the estimate built on that reading says more force than the foot exerts.

The model is the standard first-order copper model driven by what the robot knows at run time
without a load cell, the stage-1 estimate ``x`` (N), whose square stands in for ``I^2``
(stance force is carried by the joint torques, torque by current):

    u(t) = (max(x(t), 0) / ref)^2                      (dimensionless heating, ~1 in stance)
    theta(t) = theta(t - dt) + alpha (u(t) - theta(t - dt)),   alpha = 1 - exp(-dt / tau)
    theta = 0 before the first sample (a cold motor at power-up)

and the correction it carries, added to the bridge's output where the bridge answers (its
stance gate open):

    delta(t) = theta(t) (gain (x(t) - centre) + offset)     (N)

``gain`` (per unit state) is the relative change of the force's swing against stage 1 with the
state (a torque constant falling by ``-gain / a`` of itself, ``a`` the bridge's line gain),
``offset`` (N per unit state) the shift at ``x = centre``. The correction is linear in the
state, so it keeps going where the state goes after the data it was fitted on; the state itself
settles at the mean heating with time constant ``tau``.

The same recursion runs in ``grf-infer`` (``grf_infer::drift``) in f64 from the f32 stage-1
values it pushes; :meth:`ThermalDrift.state` rounds to f32 first for parity. The file stores it
as ``bridge.drift`` (docs/weights-format.md).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.signal import lfilter

#: The ``kind`` of the one drift model the weights format knows.
KIND = "thermal"
#: What drives the state: the squared stage-1 estimate (the only run-time signal a two-column
#: estimate log holds; the squared joint torques are the close-the-loop alternative).
DRIVER = "stage1_squared"


@dataclass(frozen=True)
class ThermalDrift:
    """A first-order thermal state and the bridge correction it carries (module doc)."""

    tau_s: float  # time constant of the state, s
    ref_n: float  # stage-1 force that heats at the rate 1, N (the training median)
    gain: float  # change of the force's slope against stage 1, per unit state
    offset_n: float  # change of the force at x = centre, N per unit state
    centre_n: float  # stage-1 force the offset is taken at, N

    def check(self) -> ThermalDrift:
        """Raise ValueError naming the first value out of range; return self."""
        for name in ("tau_s", "ref_n", "gain", "offset_n", "centre_n"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"bridge.drift: {name} {v!r} is not a finite number")
        if self.tau_s <= 0:
            raise ValueError(f"bridge.drift: tau_s {self.tau_s} must be positive (s)")
        if self.ref_n <= 0:
            raise ValueError(f"bridge.drift: ref_n {self.ref_n} must be positive (N)")
        return self

    def to_json(self) -> dict[str, Any]:
        """The ``bridge.drift`` metadata object."""
        return {"kind": KIND, "driver": DRIVER, **asdict(self)}

    @classmethod
    def from_json(cls, spec: Mapping[str, Any] | str) -> ThermalDrift:
        """Parse a ``bridge.drift`` object (or its JSON text); ValueError names what is wrong."""
        d = dict(json.loads(spec) if isinstance(spec, str) else spec)
        if d.pop("kind", None) != KIND:
            raise ValueError(f"bridge.drift: kind must be {KIND!r}")
        if d.pop("driver", DRIVER) != DRIVER:
            raise ValueError(f"bridge.drift: driver must be {DRIVER!r}")
        names = {"tau_s", "ref_n", "gain", "offset_n", "centre_n"}
        if set(d) != names:
            raise ValueError(f"bridge.drift: keys {sorted(d)}, expected {sorted(names)}")
        return cls(**{k: float(v) for k, v in d.items()}).check()

    def alpha(self, period_s: float = 1e-3) -> float:
        """The per-tick update fraction ``1 - exp(-period / tau)``."""
        return -math.expm1(-period_s / self.tau_s)

    def state(self, x: np.ndarray, period_s: float = 1e-3) -> np.ndarray:
        """``theta`` after each sample of the stage-1 series ``x`` (N), from a cold start.

        A non-finite sample leaves the state as it was (grf-infer holds it the same way).
        """
        return thermal_state(x, self.tau_s, self.ref_n, period_s)

    def correction(self, theta: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``delta = theta (gain (x - centre) + offset)``, N."""
        x = np.asarray(x, dtype=np.float32).astype(np.float64)
        return np.asarray(theta) * (self.gain * (x - self.centre_n) + self.offset_n)

    def physical(self, line_gain: float) -> dict[str, float]:
        """What the fitted gain would mean for a motor (see the module doc): the relative fall
        of the torque per amp per unit state, and the winding temperature rise per unit state
        that copper's coefficient would give for it (K)."""
        rel = -self.gain / line_gain if line_gain else float("nan")
        return {"torque_constant_change_per_state": -rel,
                "winding_rise_k_per_state": rel / COPPER_PER_K}


#: Copper's temperature coefficient of resistance, 1/K (at 20 C).
COPPER_PER_K = 0.0039


def heating(x: np.ndarray, ref_n: float) -> np.ndarray:
    """``u = (max(x, 0) / ref)^2`` on the f32 values grf-infer sees (NaN stays NaN)."""
    xf = np.asarray(x, dtype=np.float32).astype(np.float64)
    return (np.maximum(xf, 0.0) / ref_n) ** 2


def thermal_state(x: np.ndarray, tau_s: float, ref_n: float, period_s: float = 1e-3
                  ) -> np.ndarray:
    """First-order low-pass of :func:`heating` from 0 (module doc); non-finite samples hold."""
    u = heating(x, ref_n)
    a = -math.expm1(-period_s / tau_s)
    ok = np.isfinite(u)
    if ok.all():
        return lfilter([a], [1.0, -(1.0 - a)], u)
    out = np.empty(len(u))
    th = 0.0
    for i, v in enumerate(u):
        if ok[i]:
            th += a * (v - th)
        out[i] = th
    return out


def design(theta: np.ndarray, xt: np.ndarray, centre_n: float) -> np.ndarray:
    """``[n, 2]`` regressors of the correction's two coefficients: ``theta (x - centre)``,
    ``theta`` (for least squares alongside the bridge's line)."""
    xt = np.asarray(xt, dtype=np.float32).astype(np.float64)
    return np.c_[theta * (xt - centre_n), theta]


def fit(theta: np.ndarray, xt: np.ndarray, target: np.ndarray, tau_s: float, ref_n: float
        ) -> tuple[ThermalDrift, tuple[float, float]]:
    """Least squares of ``target ~ a x + b + theta (gain (x - centre) + offset)`` on matched
    rows (state ``theta``, newest stage-1 value ``xt``, measured force ``target``).

    Returns the drift and the line ``(a, b)`` fitted with it.
    """
    centre = float(np.mean(xt))
    a_mat = np.c_[xt, np.ones(len(xt)), design(theta, xt, centre)]
    coef, *_ = np.linalg.lstsq(a_mat, target, rcond=None)
    d = ThermalDrift(tau_s=float(tau_s), ref_n=float(ref_n), gain=float(coef[2]),
                     offset_n=float(coef[3]), centre_n=centre).check()
    return d, (float(coef[0]), float(coef[1]))
