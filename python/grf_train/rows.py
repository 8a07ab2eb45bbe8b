"""Row masks: which rows of a measured log are scored (and trained on) as what.

Every mask is a boolean array over the log's rows (1 kHz: one row per millisecond). Settled
stance, joint stops, the friction cone's edge, the rows the authors' RaiSim collector keeps,
and the rows whose estimator histories are warm. ``evaluate``, ``train-stage1``, ``simulate``
and the results read them from here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from grf_train.data import run_ids, run_segments


def clear_of(events: np.ndarray, back: int, ahead: int = 0) -> np.ndarray:
    """Rows with no event from ``back`` rows before to ``ahead`` rows after them (inclusive)."""
    c = np.concatenate([[0], np.cumsum(events)])
    idx = np.arange(len(events))
    return (c[np.minimum(idx + ahead + 1, len(events))] - c[np.maximum(idx - back, 0)]) == 0


def settled_stance(contact: np.ndarray, after_ms: int = 100) -> np.ndarray:
    """Rows in contact with no flight in the previous ``after_ms`` rows (1 kHz): excludes
    flight phases and the landing impacts, which the 20 ms feature lags cannot resolve."""
    return clear_of(np.asarray(contact) < 0.5, after_ms)


#: A joint within this much of a limit of the robot file is at its stop, rad.
STOP_MARGIN_RAD = 0.02
#: Rows left out before and after a stop contact, ms (the feature lags and the impact's ringing).
STOP_BEFORE_MS, STOP_AFTER_MS = 5, 40


def at_stops(cols: dict[str, np.ndarray], robot_spec: str) -> np.ndarray:
    """Rows with a joint at its stop: within ``STOP_MARGIN_RAD`` of a joint limit of
    ``robot_spec``."""
    from grf_train.closeloop.robot import load_params

    p = load_params(robot_spec)
    at = np.zeros(len(cols["q1"]), dtype=bool)
    for q, (lo, hi) in (("q1", p.hip_limits), ("q2", p.knee_limits)):
        at |= (cols[q] <= lo + STOP_MARGIN_RAD) | (cols[q] >= hi - STOP_MARGIN_RAD)
    return at


def away_from_stops(cols: dict[str, np.ndarray], robot_spec: str) -> np.ndarray:
    """Rows with no joint at its stop (:func:`at_stops`) from ``STOP_BEFORE_MS`` ahead to
    ``STOP_AFTER_MS`` back (1 kHz rows).

    A stop's reaction torque is never in the logged motor torques, so no estimator that reads
    them can know the GRF there (on the authors' robot a crouch onto the knee stop makes
    100-300 N spikes); these rows are scored apart, like landings."""
    return clear_of(at_stops(cols, robot_spec), STOP_AFTER_MS, STOP_BEFORE_MS)


#: A row in contact is on the friction cone when its horizontal foot force reaches this fraction
#: of the cone's edge: ``|grf_x| >= CONE_FRACTION * mu * grf``.
CONE_FRACTION = 0.99


def on_friction_cone(cols: dict[str, np.ndarray], robot_spec: str) -> np.ndarray:
    """Rows in contact whose foot force lies on the edge of the friction cone of
    ``robot_spec`` (``foot_friction``, see :data:`CONE_FRACTION`): the foot slides, or rests
    where it stopped sliding, so the horizontal force is friction's bound and not what the
    joint torques alone would set (on the authors' robot, in a deep crouch, the joint PD
    presses the foot sideways with twice the normal force, its friction coefficient). All
    False without a ``grf_x`` column (the simulator logs it; a load cell does not)."""
    from grf_train.closeloop.robot import load_params

    n = len(cols["t"])
    if "grf_x" not in cols or "contact" not in cols:
        return np.zeros(n, dtype=bool)
    mu = load_params(robot_spec).foot_friction
    fz = cols["grf"]
    return (cols["contact"] > 0.5) & (fz > 0) & \
        (np.abs(cols["grf_x"]) >= CONE_FRACTION * mu * fz)


def stance_rows(cols: dict[str, np.ndarray], robot_spec: str | None,
                away: np.ndarray | None = None) -> np.ndarray:
    """The rows scored (and trained on) as settled stance: :func:`settled_stance`, and with a
    robot spec also :func:`away_from_stops` (or ``away``, that mask computed already)."""
    rows = settled_stance(cols["contact"])
    if robot_spec is None:
        return rows
    return rows & (away if away is not None else away_from_stops(cols, robot_spec))


#: The authors' RaiSim data collector (``collectData`` in their Estimation-GRF code) ends a run
#: at its first row with zero GRF (flight), a GRF above this ("RaiSim error 1"), N ...
COLLECTOR_MAX_GRF = 80.0
#: ... or a knee-torque step from the previous tick above this ("RaiSim error 2"), N m.
COLLECTOR_MAX_TORQUE_STEP = 1.0


def collector_rows(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, int]]:
    """The rows the authors' data collector would have kept: each run up to its first row in
    flight (``contact`` 0 or GRF <= 0), with a GRF above ``COLLECTOR_MAX_GRF`` or a knee-torque
    step above ``COLLECTOR_MAX_TORQUE_STEP``. Returns the row mask and how many runs each rule
    cut (``flight``, ``grf``, ``torque_step``; ``whole`` for runs kept to their end).

    Their training and validation rows were collected this way, so none of them holds a
    flight, a landing or the knee's tick-by-tick torque chatter."""
    grf = cols["grf"]
    flight = grf <= 0
    if "contact" in cols:
        flight |= cols["contact"] < 0.5
    keep = np.zeros(len(grf), dtype=bool)
    cuts = {"whole": 0, "flight": 0, "grf": 0, "torque_step": 0}
    for a, b in run_segments(run_ids(cols)):
        tau2 = cols["tau2"][a:b]
        step = np.abs(np.diff(tau2, prepend=tau2[0]))
        rules = (("flight", flight[a:b]), ("grf", grf[a:b] > COLLECTOR_MAX_GRF),
                 ("torque_step", step > COLLECTOR_MAX_TORQUE_STEP))
        first = {name: int(np.argmax(bad)) for name, bad in rules if bad.any()}
        if not first:
            keep[a:b] = True
            cuts["whole"] += 1
            continue
        name = min(first, key=first.__getitem__)
        keep[a:a + first[name]] = True
        cuts[name] += 1
    return keep, cuts


def warm_rows(model: str | Path, cols: dict[str, np.ndarray]) -> np.ndarray:
    """Rows whose estimator histories hold only samples of their own run (one log may hold
    several runs back to back; the estimator runs straight through them)."""
    from grf_train import weights

    loaded = weights.load_model(model)
    spec1 = loaded["stage1_features"] or weights.STAGE1_FEATURES
    need = max(int(v) for v in spec1["lags_ms"]) // int(spec1.get("period_ms", 1))
    if loaded["bridge"] is not None:
        spec = loaded["bridge_features"] or weights.BRIDGE_FEATURES
        need += (int(spec["count"]) - 1) * int(spec["interval_ms"]) // int(spec.get("period_ms", 1))
    runs = run_ids(cols)
    start = np.zeros(len(runs), dtype=np.int64)
    for a, b in run_segments(runs):
        start[a:b] = a
    return np.arange(len(runs)) - start >= need
