"""The residual's joint-torque views: rows off the ground, one view per joint.

With the foot off the ground (the leg lifted on its carriage, or in flight) there is no contact
force, and each joint's logged torque must equal what the rigid-body model needs for the
motion, ``tau = M(q) q'' + c(q, q') + g(q)`` (joint rows; ``grf_rs.torque_view``, the Rust
leg-model dynamics): the standard identification equation. The residual ``tau_logged - tau_model``
of each joint shows that joint's own friction, viscous damping and torque scale, and a state
delay, separately: where in stance hip and knee friction enter the vertical GRF only in a fixed
combination, here they appear on different rows.

Rows off the ground are the ``contact`` column's zeros when present, else the load cell within
``OFF_GROUND_FRACTION`` of the robot's weight of zero. Off-ground stretches longer than
``HELD_MIN_S`` are taken as the carriage held on a stop (base acceleration zero); shorter ones as
flight (the base free on the guide). Signals get the same treatment as the GRF views (zero-phase
low-pass at ``PRE_BANDWIDTH_HZ``, exact differences, then ``BANDWIDTH_HZ``), so the two kinds of
view share one bandwidth and one set of effect parameters.

Signatures (N m per unit parameter, on the joint's own row, sign as in the residual
``tau_logged - tau_model``): Coulomb friction the smoothed velocity sign, viscous the velocity,
torque scale minus the logged torque (the motor delivers ``scale * tau``). Effects of the base,
the guide and the load cell have no signature here.
"""

from __future__ import annotations

from dataclasses import dataclass

import grf_rs
import numpy as np

from grf_train.closeloop.robot import RobotParams
from grf_train.closeloop.signals import erode, lowpass, shift
from grf_train.closeloop.views import (
    BANDWIDTH_HZ,
    PRE_BANDWIDTH_HZ,
    SIGN_SMOOTH_JOINT,
    segment_breaks,
    usable_mask,
)

TORQUE_VIEWS = ("hip_torque", "knee_torque")
# Load cell reading (share of the robot's weight) below which the foot is off the ground.
OFF_GROUND_FRACTION = 0.05
# Off-ground stretches at least this long (s) are the carriage held on a stop, not flight.
HELD_MIN_S = 1.0
# Joint speed (rad/s) below which a joint is at rest (static friction holds an unknown torque),
# and the margin (s) left out around such rests.
JOINT_REST_SPEED = 0.05
JOINT_REST_MARGIN_S = 0.03


@dataclass
class TorqueViews:
    """Per joint (rows: hip, knee): the logged torque (N m), the model's torque, the mask of
    usable off-ground rows, and the linear effects' signatures (N m per unit parameter)."""

    measured: np.ndarray  # (2, n)
    model: np.ndarray  # (2, n)
    mask: np.ndarray  # (2, n) bool
    off_ground: np.ndarray  # (n,) bool
    held: np.ndarray  # (n,) bool: carriage held (else flight)
    sig: dict[str, np.ndarray]  # name -> (2, n)


def off_ground_mask(cols: dict[str, np.ndarray], total_mass: float, g: float) -> np.ndarray:
    """Rows with the foot off the ground: ``contact == 0`` when logged, else ``|grf|`` below
    ``OFF_GROUND_FRACTION`` of the weight."""
    if "contact" in cols:
        return cols["contact"] <= 0.5
    return np.abs(cols["grf"]) < OFF_GROUND_FRACTION * total_mass * g


def _long_runs(mask: np.ndarray, min_len: int) -> np.ndarray:
    """The True runs of ``mask`` at least ``min_len`` samples long."""
    out = np.zeros_like(mask)
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    for s, e in zip(starts, ends, strict=True):
        if e - s >= min_len:
            out[s:e] = True
    return out


def compute_torque_views(
    p: RobotParams,
    cols: dict[str, np.ndarray],
    dt: float,
    delay: int = 0,
    window_s: float = 0.031,
    mask: np.ndarray | None = None,
    linear: tuple[str, ...] = (),
) -> TorqueViews:
    """Evaluate the joint-torque views and the signatures of the effects in ``linear`` (others
    are zero) on a log, the joint states advanced by ``delay`` samples. Without ``mask`` the
    usable rows are built here (off the ground, away from segment breaks, joint stops, torque
    saturation and each joint's rests, eroded by the filter margin); pass it back for other
    delays."""
    n = len(cols["grf"])
    pre = lambda x: lowpass(x, PRE_BANDWIDTH_HZ, dt)  # noqa: E731
    lp = lambda x: lowpass(x, BANDWIDTH_HZ, dt)  # noqa: E731
    d1 = lambda x: np.gradient(x, dt)  # noqa: E731
    q1, q2 = pre(shift(cols["q1"], delay)), pre(shift(cols["q2"], delay))
    dq1, dq2 = d1(q1), d1(q2)
    ddq1, ddq2 = d1(dq1), d1(dq2)
    tau1, tau2 = pre(cols["tau1"]), pre(cols["tau2"])
    off = off_ground_mask(cols, p.total_mass, p.gravity)
    held = _long_runs(off, int(round(HELD_MIN_S / dt)))
    rs = p.rs()
    th = {k: np.asarray(v, float) for k, v in grf_rs.torque_view(rs, q1, q2, dq1, dq2, ddq1, ddq2, True).items()}
    if (off & ~held).any():
        tf = {k: np.asarray(v, float) for k, v in grf_rs.torque_view(rs, q1, q2, dq1, dq2, ddq1, ddq2, False).items()}
        th = {k: np.where(held, th[k], tf[k]) for k in th}
    if mask is None:
        margin = int(round(window_s / dt)) + int(round(0.08 / dt))
        base = erode(off, margin) & erode(usable_mask(cols, p), margin)
        base[:margin] = False
        base[n - margin :] = False
        for i in segment_breaks(cols):
            base[max(0, i - 2 * margin) : i + 3 * margin] = False
        rest_m = int(round(JOINT_REST_MARGIN_S / dt))
        mask = np.stack([base & erode(np.abs(dq) >= JOINT_REST_SPEED, rest_m) for dq in (dq1, dq2)])
    zero = np.zeros(n)
    s1 = np.tanh(dq1 / SIGN_SMOOTH_JOINT)
    s2 = np.tanh(dq2 / SIGN_SMOOTH_JOINT)
    rows = {
        "hip_coulomb": (s1, zero),
        "knee_coulomb": (zero, s2),
        "hip_viscous": (dq1, zero),
        "knee_viscous": (zero, dq2),
        "torque_scale": (-tau1, -tau2),
    }
    sig = {}
    for name in linear:
        a, b = rows.get(name, (zero, zero))
        sig[name] = np.stack([lp(a) if a is not zero else zero, lp(b) if b is not zero else zero])
    measured = np.stack([lp(tau1), lp(tau2)])
    model = np.stack([lp(th["tau1"]), lp(th["tau2"])])
    model = np.nan_to_num(model)
    return TorqueViews(measured=measured, model=model, mask=mask, off_ground=off, held=held, sig=sig)
