"""Slow, stance-only training motions that match the authors' RaiSim validation sets.

The RaiSim sets in ``../shared/peer/`` are near-static or slow (|dq| below about 1 rad/s,
heights 0.077..0.22 m, the foot never leaves the ground), while the paper's sine grid reaches
20 rad/s and hops. :func:`slow_trajectories` builds runs of holds, small slow sinusoids and
rest-to-rest cubic moves over the whole reachable height range, as trajectory dicts for
``grf_rs.simulate`` (SI units: m, s, Hz).
"""

from __future__ import annotations

import numpy as np
from grf_rs import REST_START  # phase of a sine from rest at its top: no PD torque kick

SLOW_LOW = 0.082
"""Lowest commanded height, m (the authors' robot reaches 0.080 m)."""
SLOW_HIGH = 0.40
"""Highest commanded height, m."""
SINE_CLEARANCE = 0.01
"""Height a slow sine's bottom keeps above the lowest commanded height, m."""
REACH_MARGIN = 0.002
"""Distance the commanded heights keep from the robot's reachable range, m."""


def slow_run(rng: np.random.Generator, seconds: float, low: float = SLOW_LOW,
             high: float = SLOW_HIGH) -> dict:
    """One run of about ``seconds`` s: a settle hold, then random holds, slow sines and cubic
    moves, each starting where the previous one ended (a ``sequence`` trajectory dict)."""
    h = float(rng.uniform(low, high))
    parts: list[dict] = [{"kind": "hold", "h": h, "duration": 0.5}]
    total = 0.5
    while total < seconds:
        kind = rng.choice(3, p=[0.2, 0.4, 0.4])
        if kind == 0:
            d = float(rng.uniform(0.5, 2.0))
            parts.append({"kind": "hold", "h": h, "duration": d})
        elif kind == 1:
            amp = float(rng.uniform(0.002, 0.05))
            # the bottom stays SINE_CLEARANCE above the lowest height (a crouch there at speed
            # drives the knee onto its stop)
            amp = min(amp, (h - low - SINE_CLEARANCE) / 2)
            freq = float(rng.uniform(0.05, 1.0))
            d = min(float(rng.integers(1, 3)) / freq, 8.0)
            if amp < 1e-3:
                parts.append({"kind": "hold", "h": h, "duration": 1.0})
                d = 1.0
            else:
                # from rest at its top h, down first (mean h - amp), whole periods: ends at h
                periods = max(1.0, round(d * freq))
                d = periods / freq
                parts.append({"kind": "sine", "h0": h - amp, "amplitude": amp,
                              "frequency": freq, "phase": REST_START, "duration": d})
        else:
            to = float(rng.uniform(low, high))
            mt = float(rng.uniform(0.5, 3.0))
            hold = float(rng.uniform(0.2, 1.5))
            parts.append({"kind": "cubic", "from": h, "to": to, "move_time": mt, "hold": hold})
            h, d = to, mt + hold
        total += d
    return {"kind": "sequence", "parts": parts}


def height_band(reach: tuple[float, float] | None) -> tuple[float, float]:
    """Commanded height band, m: ``SLOW_LOW..SLOW_HIGH`` cut to a robot's reachable range
    ``reach`` (``grf_rs.Robot.height_range``) less ``REACH_MARGIN``; the whole band when
    ``reach`` is None. The built-in robots reach 0.080..0.46 m, so their band is unchanged."""
    if reach is None:
        return SLOW_LOW, SLOW_HIGH
    low = max(SLOW_LOW, reach[0] + REACH_MARGIN)
    high = min(SLOW_HIGH, reach[1] - REACH_MARGIN)
    if high - low < 2 * SINE_CLEARANCE:
        raise ValueError(f"reachable heights {reach[0]:.4f}..{reach[1]:.4f} m leave no band "
                         "for slow runs")
    return low, high


def slow_trajectories(runs: int, seconds: float, seed: int,
                      reach: tuple[float, float] | None = None) -> list[dict]:
    """``runs`` slow runs of about ``seconds`` s each, deterministic for ``seed``, within the
    reachable heights ``reach`` (m) of the robot they are for (see :func:`height_band`)."""
    low, high = height_band(reach)
    rng = np.random.default_rng(seed)
    return [slow_run(rng, seconds, low, high) for _ in range(runs)]
