"""Update: write the robot file with the identified effects; re-simulate the logged motion.

The robot file is written with ``grf_rs.Robot.with_effects(...).save(path)``. Re-simulation
replays the logged hip-height reference (the ``h_d`` column when present, else the reference
recovered from the logged hip torque by inverting the PD law) in the rapier simulator with
``grf_rs.simulate_reference``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from grf_train.atomic import atomic_path
from grf_train.closeloop.robot import EFFECT_DEFAULTS, RobotParams, params_from_robot


def robot_effects(current: dict[str, float], identified: dict[str, float], dt: float) -> dict[str, float]:
    """The effects of the updated robot: current ones with the identified ones added.

    Linear effects were identified as increments on the current model (torque_scale as a
    factor); delay and lag replace the current values. Only the robot file's vocabulary is kept.
    """
    out = {k: float(v) for k, v in current.items() if k in EFFECT_DEFAULTS}
    for k, v in identified.items():
        if k not in EFFECT_DEFAULTS:
            continue
        if k == "torque_scale":
            out[k] = out.get(k, 1.0) * v
        elif k == "state_delay":
            out[k] = round(v / dt) * dt
        elif k == "sensor_lag":
            out[k] = v
        else:
            out[k] = max(0.0, out.get(k, 0.0) + v)
    return out


def write_robot(p: RobotParams, effects: dict[str, float], path: Path) -> RobotParams:
    """Write robot ``p`` with ``effects`` set as a robot TOML file at ``path`` (via a temporary
    file, then renamed) and return the updated robot's parameters."""
    path.parent.mkdir(parents=True, exist_ok=True)
    updated = p.rs().with_effects(dict(effects))
    with atomic_path(path, suffix=".toml") as tmp:
        updated.save(str(tmp))
    return params_from_robot(updated)


def hip_reference(p: RobotParams, cols: dict[str, np.ndarray], dt: float = 0.001) -> np.ndarray:
    """The logged motion's hip-height reference: ``h_d`` when logged, else recovered by
    inverting the hip joint's PD law ``tau1 = kp (q1d - q1) + kd (dq1d - dq1)`` for ``q1d`` and
    mapping it through the inverse kinematics ``h = (l1 + l2) cos q1d``."""
    if "h_d" in cols:
        return np.asarray(cols["h_d"], float)
    q1, dq1, tau1 = cols["q1"], cols["dq1"], cols["tau1"]
    # kd dq1d/dt + kp q1d = tau1 + kp q1 + kd dq1: a stable first-order ODE in q1d.
    u = tau1 + p.kp * q1 + p.kd * dq1
    q1d = np.empty_like(u)
    q1d[0] = u[0] / p.kp
    a = dt / p.kd
    for i in range(len(u) - 1):
        q1d[i + 1] = q1d[i] + a * (u[i] - p.kp * q1d[i])
    return (p.thigh.length + p.calf.length) * np.cos(q1d)


def resimulate(p: RobotParams, cols: dict[str, np.ndarray], dt: float, start: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Re-simulate the logged motion from sample ``start`` on with robot ``p`` (its effects on,
    sensing noise off) in the rapier simulator (``grf_rs.simulate_reference``, the same PD, plant
    and sensors as ``grf_rs.simulate``, starting settled at the reference's first height)."""
    import grf_rs

    rs = p.rs()
    lo, hi = rs.height_range
    h = np.clip(hip_reference(p, cols, dt)[start:], lo + 1e-6, hi - 1e-6)
    cols_out = grf_rs.simulate_reference(rs, h, None, seed, effects={"encoder_noise": 0.0, "grf_noise": 0.0})
    return {k: np.asarray(v, float) for k, v in cols_out.items()}


def joint_reference(p: RobotParams, cols: dict[str, np.ndarray], dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The joint references ``(q1d, q2d)`` (rad) a log followed: its ``q1_d``, ``q2_d`` columns
    (driver logs), else recovered from the joint PD law per joint, ``kd dqd/dt + kp qd = tau +
    kp q + kd dq`` (a stable first-order ODE in ``qd``, as :func:`hip_reference` does for the
    hip)."""
    if "q1_d" in cols and "q2_d" in cols:
        return np.asarray(cols["q1_d"], float), np.asarray(cols["q2_d"], float)
    out = []
    for j in ("1", "2"):
        u = np.nan_to_num(cols["tau" + j] + p.kp * cols["q" + j] + p.kd * cols["dq" + j])
        qd = np.empty_like(u)
        qd[0] = cols["q" + j][0]
        a = dt / p.kd
        for i in range(len(u) - 1):
            qd[i + 1] = qd[i] + a * (u[i] - p.kp * qd[i])
        out.append(qd)
    return out[0], out[1]


def resimulate_lifted(p: RobotParams, cols: dict[str, np.ndarray], dt: float, seed: int = 0) -> dict[str, np.ndarray]:
    """Re-simulate a lifted log's motion (:func:`joint_reference`, clipped to the joint limits)
    with robot ``p`` (its effects on, sensing noise off) on the lifted leg
    (``grf_rs.simulate_lifted``: the same PD, plant and sensors, carriage held)."""
    import grf_rs

    q1d, q2d = joint_reference(p, cols, dt)
    (l1, u1), (l2, u2) = p.hip_limits, p.knee_limits
    q1d, q2d = np.clip(q1d, l1 + 1e-6, u1 - 1e-6), np.clip(q2d, l2 + 1e-6, u2 - 1e-6)
    out = grf_rs.simulate_lifted(p.rs(), q1d, q2d, seed=seed, effects={"encoder_noise": 0.0, "grf_noise": 0.0})
    return {k: np.asarray(v, float) for k, v in out.items()}
