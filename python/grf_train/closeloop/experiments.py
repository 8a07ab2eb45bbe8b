"""Separating experiments: the trajectory that tells apart what a log cannot.

When the data cannot separate two effects (their signatures nearly collinear on every row), the
report proposes the experiment that would, and writes its trajectory to a file:

- joint friction, viscous damping or torque scale confounded in stance (hip and knee enter the
  vertical GRF only in a fixed combination): a **lifted joint sweep**, the carriage held on a
  stop and the foot in the air, hip and knee following independent multi-sines within their
  joint limits, faded in from the rest pose; each joint's friction then shows in its own torque
  equation (:mod:`torque_views`);
- state delays and load-cell lags too small to show on slow moves: **faster stance moves**
  (hip-height sinusoids of a few hertz from rest), where a few milliseconds move the force by
  tenths of a newton.

Trajectory files are TOML. The stance one is a ``leg_model::Trajectory`` (``kind =
"sequence"`` of ``kind = "sine"`` parts, which ``leg-driver run --trajectory FILE`` reads); the
lifted one is a joint-space multi-sine::

    kind = "joint_multisine"
    duration = 30.0          # s
    fade = 2.0               # s, raised-cosine fade-in from the rest pose
    rest = [0.5, -1.0]       # rad, hip and knee
    hip = [{frequency = 0.23, amplitude = 0.25, phase = 1.2}, ...]   # Hz, rad, rad
    knee = [...]

Hip and knee use disjoint frequency sets (their velocities are independent) and the sum of the
amplitudes keeps each joint inside its limits with ``LIMIT_MARGIN`` to spare.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from grf_train.atomic import write_text
from grf_train.closeloop.robot import RobotParams

LIFTED_REST = (0.5, -1.0)  # rad: hip, knee (the knee bent as in stance)
# (frequency Hz, amplitude rad) per joint; disjoint frequencies so hip and knee are independent.
LIFTED_HIP = ((0.23, 0.25), (0.61, 0.15), (1.37, 0.07))
LIFTED_KNEE = ((0.31, 0.3), (0.83, 0.17), (1.71, 0.07))
LIFTED_FADE_S = 2.0
LIFTED_DURATION_S = 30.0
LIMIT_MARGIN = 0.1  # rad kept from each joint limit
FAST_MAX_ACC_G = 0.4  # peak base acceleration of the fast stance moves, share of gravity
JOINT_EFFECTS = ("hip_coulomb", "knee_coulomb", "hip_viscous", "knee_viscous", "torque_scale")
TIMING_EFFECTS = ("state_delay", "sensor_lag")


def lifted_sweep(p: RobotParams, duration: float = LIFTED_DURATION_S, seed: int = 0) -> dict:
    """The lifted identification trajectory for robot ``p`` (see module docstring): amplitudes
    scaled down when the rest pose is closer than their sum to a joint limit."""
    rng = np.random.default_rng(seed)
    spec: dict = {"kind": "joint_multisine", "duration": float(duration), "fade": LIFTED_FADE_S,
                  "rest": [LIFTED_REST[0], LIFTED_REST[1]]}
    for name, rest, comps, (lo, hi) in (("hip", LIFTED_REST[0], LIFTED_HIP, p.hip_limits),
                                         ("knee", LIFTED_REST[1], LIFTED_KNEE, p.knee_limits)):
        room = min(rest - lo, hi - rest) - LIMIT_MARGIN
        total = sum(a for _, a in comps)
        k = min(1.0, room / total) if room > 0 else 0.0
        spec[name] = [{"frequency": f, "amplitude": a * k, "phase": float(rng.uniform(0, 2 * math.pi))} for f, a in comps]
    return spec


def sample_joint_multisine(spec: dict, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint references ``(q1d, q2d)`` (rad) of a ``joint_multisine`` spec at period ``dt``:
    each joint its rest angle plus the faded-in sum of its sines (offset so that it starts at
    rest exactly)."""
    n = int(round(spec["duration"] / dt))
    t = np.arange(n) * dt
    fade_s = float(spec.get("fade", 0.0))
    fade = np.ones(n) if fade_s <= 0 else 0.5 - 0.5 * np.cos(np.pi * np.minimum(t, fade_s) / fade_s)
    out = []
    for rest, name in zip(spec["rest"], ("hip", "knee"), strict=True):
        x = np.zeros(n)
        for c in spec[name]:
            x += c["amplitude"] * np.sin(2 * math.pi * c["frequency"] * t + c["phase"])
        out.append(rest + fade * (x - x[0]))
    return out[0], out[1]


def fast_moves(p: RobotParams, duration: float = 30.0) -> dict:
    """Faster stance moves for delays and lags: hip-height sinusoids from rest at the top, at
    1.5, 2.5 and 3.5 Hz, within the robot's height range, the amplitude capped so that the foot
    stays on the ground (a ``leg_model::Trajectory``)."""
    lo, hi = _height_range(p)
    h0 = 0.5 * (lo + hi)
    amp = min(0.03, 0.4 * (hi - lo))
    parts = [{"kind": "hold", "h": h0 + amp, "duration": 1.0}]
    per = duration / 3.0
    top = h0 + amp
    for f in (1.5, 2.5, 3.5):
        # peak acceleration at most FAST_MAX_ACC_G of gravity: the foot stays on the ground
        a = min(amp, FAST_MAX_ACC_G * p.gravity / (2 * math.pi * f) ** 2)
        cycles = max(1, int(per * f))
        parts.append({"kind": "cubic", "from": top, "to": h0 + a, "move_time": 0.5, "hold": 0.3})
        parts.append({"kind": "sine", "h0": h0, "amplitude": a, "frequency": f, "phase": math.pi / 2,
                      "duration": cycles / f})
        top = h0 + a
    return {"kind": "sequence", "parts": parts}


def _height_range(p: RobotParams) -> tuple[float, float]:
    l1, l2 = p.thigh.length, p.calf.length
    q2 = max(min(p.knee_limits[0], 0.0), -math.pi)
    h_min = max(math.sqrt(max(l1 * l1 + l2 * l2 + 2 * l1 * l2 * math.cos(q2), 0.0)), abs(l1 - l2))
    # The paper's working range, inside the reachable one.
    return max(h_min, 0.2), min(l1 + l2, 0.4)


def _toml_value(v: object) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        if v and isinstance(v[0], dict):
            return "[\n" + ",\n".join("  " + _inline(x) for x in v) + ",\n]"
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return _inline(v)
    return repr(float(v))


def _inline(d: dict) -> str:
    return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in d.items()) + " }"


def to_toml(spec: dict) -> str:
    """A trajectory spec as TOML text (top-level keys; lists of tables inline)."""
    return "".join(f"{k} = {_toml_value(v)}\n" for k, v in spec.items())


def propose(out: Path, p: RobotParams, robot: str, confounded: list[dict], timing_hint: str | None,
            measured: list[str]) -> list[dict]:
    """Write the separating experiments' trajectory files into ``out`` and return the proposals
    (``for``, ``why``, ``trajectory``, ``record``: the command that records it in simulation,
    ``record_driver``: the same through the driver's loop against the simulator, ``robot``: the
    driver command on the robot, ``then``: the close-loop run that uses it)."""
    proposals = []
    joint_sets = [c for c in confounded if any(e in JOINT_EFFECTS for e in c["effects"])]
    logs = " ".join(f"--measured {m}" for m in measured)
    if joint_sets:
        path = out / "experiment_lifted.toml"
        write_text(path, "# Lifted joint sweep (grf-train close-loop): carriage held, foot in the air.\n"
                   + to_toml(lifted_sweep(p)))
        effects = sorted({e for c in joint_sets for e in c["effects"]})
        proposals.append({
            "for": effects,
            "why": "in stance these effects enter the vertical GRF only in a fixed combination; lifted, "
                   "each joint's friction shows in its own torque equation",
            "trajectory": str(path),
            "record": f"grf-train simulate --lifted --trajectory-file {path} --samples {int(LIFTED_DURATION_S * 1000)} "
                      f"--robot {robot} --out lifted.csv",
            "record_driver": f"leg-driver run --sim --fast --lifted --trajectory {path} --duration {LIFTED_DURATION_S:g} "
                             "--log lifted.mcap && leg-driver export lifted.mcap --csv lifted.csv",
            "robot": f"leg-driver run --config CONFIG --lifted --trajectory {path} --duration {LIFTED_DURATION_S:g} "
                     "--log lifted.mcap  (robot hoisted, the carriage on its stop)",
            "then": f"grf-train close-loop {logs} --measured lifted.csv --robot {robot} --out DIR",
        })
    timing_sets = [c for c in confounded if any(e in TIMING_EFFECTS for e in c["effects"])]
    if timing_sets or timing_hint:
        path = out / "experiment_fast.toml"
        write_text(path, "# Faster stance moves (grf-train close-loop): delays and lags show at higher rates.\n"
                   + to_toml(fast_moves(p)))
        effects = sorted({e for c in timing_sets for e in c["effects"]} | ({timing_hint} if timing_hint else set()))
        proposals.append({
            "for": effects,
            "why": "on slow moves a few milliseconds of delay or lag move the GRF by hundredths of a newton; "
                   "faster moves raise that above the noise",
            "trajectory": str(path),
            "record": f"grf-train simulate --trajectory-file {path} --samples 30000 --robot {robot} --out fast.csv",
            "record_driver": f"leg-driver run --sim --fast --trajectory {path} --duration 30 --log fast.mcap "
                             "&& leg-driver export fast.mcap --csv fast.csv",
            "robot": f"leg-driver run --config CONFIG --trajectory {path} --duration 30 --log fast.mcap",
            "then": f"grf-train close-loop {logs} --measured fast.csv --robot {robot} --out DIR",
        })
    return proposals
