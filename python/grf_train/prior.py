"""The stage-1 physics prior: the static stance map added to the network's output.

``fz = [-J_q^-T tau]_z`` is the vertical ground force that the joint torques balance through the
leg's contact Jacobian when the leg stands still (``grf_rs.torque_to_grf``; the Rust twin is
``grf_infer::prior``). In settled stance it carries almost all of the GRF, so a network trained
on ``grf - fz`` has a target about 40 times smaller than the GRF itself (authors' robot: 0.16 N
against 6 N standard deviation) and its relative error buys that much more accuracy. Stored in a
weights file as the ``stage1.prior`` metadata (docs/weights-format.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

KIND = "static_map"
#: Smallest ``|det J_q|`` divided by, m^2 (the calf vertical makes ``J_q`` singular); as in Rust.
MIN_DET = 1e-4


def spec_for(robot: Any) -> dict[str, Any]:
    """The prior's metadata for a ``grf_rs.Robot`` (its link lengths and foot radius, m)."""
    return {"kind": KIND, "l1": float(robot.l1), "l2": float(robot.l2),
            "foot_radius": float(robot.foot_radius)}


def columns(features: Mapping[str, Any]) -> tuple[int, int, int, int]:
    """Input columns of ``q1(t), q2(t), tau1(t), tau2(t)`` in a stage-1 feature layout."""
    signals, lags = list(features["signals"]), [int(v) for v in features["lags_ms"]]
    torques = list(features.get("torques", []))
    if 0 not in lags:
        raise ValueError("stage1.prior needs the features at lag 0")
    need = [s for s in ("q1", "q2") if s not in signals] + \
        [t for t in ("tau1", "tau2") if t not in torques]
    if need:
        raise ValueError(f"stage1.prior needs {', '.join(need)} at lag 0 in the features")
    n_lag, at0 = len(lags), lags.index(0)
    base = len(signals) * n_lag
    return (signals.index("q1") * n_lag + at0, signals.index("q2") * n_lag + at0,
            base + torques.index("tau1"), base + torques.index("tau2"))


def check_spec(spec: Mapping[str, Any]) -> dict[str, Any]:
    """Validate a ``stage1.prior`` spec; returns it as a plain dict."""
    if spec.get("kind") != KIND:
        raise ValueError(f"stage1.prior: unknown kind {spec.get('kind')!r} (expected {KIND!r})")
    out = {"kind": KIND, "l1": float(spec["l1"]), "l2": float(spec["l2"]),
           "foot_radius": float(spec.get("foot_radius", 0.0))}
    if not (out["l1"] > 0 and out["l2"] > 0 and out["foot_radius"] >= 0):
        raise ValueError(f"stage1.prior: lengths must be positive (m), got {out}")
    return out


def static_map_fz(q1: torch.Tensor, q2: torch.Tensor, tau1: torch.Tensor, tau2: torch.Tensor,
                  spec: Mapping[str, Any]) -> torch.Tensor:
    """Vertical GRF (N) balanced by joint torques (N m) at joint angles (rad), in float64."""
    q1, q2, tau1, tau2 = (t.double() for t in (q1, q2, tau1, tau2))
    l1, l2, r = spec["l1"], spec["l2"], spec["foot_radius"]
    s1, c1 = torch.sin(q1), torch.cos(q1)
    s12, c12 = torch.sin(q1 + q2), torch.cos(q1 + q2)
    a = l1 * c1 + l2 * c12 + r
    b = l2 * c12 + r
    c = l1 * s1 + l2 * s12
    d = l2 * s12
    det = a * d - b * c
    det = torch.where(det.abs() < MIN_DET, torch.where(det < 0, -MIN_DET, MIN_DET), det)
    return (b * tau1 - a * tau2) / det


class StaticMap(nn.Module):
    """The prior as a module: stage-1 input rows ``[batch, n_in]`` -> ``[batch]`` N (float64).

    Holds no parameters or buffers, so a network's state dict is the same with or without it.
    """

    def __init__(self, spec: Mapping[str, Any], features: Mapping[str, Any]) -> None:
        super().__init__()
        self.spec = check_spec(spec)
        self.cols = columns(features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The prior for each row."""
        i1, i2, i3, i4 = self.cols
        return static_map_fz(x[:, i1], x[:, i2], x[:, i3], x[:, i4], self.spec)

    def numpy(self, x: np.ndarray) -> np.ndarray:
        """The prior on float32-rounded rows (what the networks see), as float64 numpy."""
        t = torch.as_tensor(np.asarray(x, dtype=np.float32))
        return self(t).numpy()
