"""The explicit 1 kHz PD's zig-zag on a knee without armature, and the armature counterfactual.

An explicit PD computes the torque from the state at a tick and holds it for the control
period ``dt``. Its derivative gain alone is unstable at the Nyquist frequency (the torque's step
changing sign every tick) once ``Kd dt`` exceeds twice the inertia ``I`` it drives. In flight
the knee drives only the calf: :func:`knee_nyquist_ratio` gives ``Kd dt / I`` there,
:func:`zigzag_shares` measures the zig-zag on a simulated log, and :func:`with_armature` writes
the robot with another robot's rotor inertias, the counterfactual that ``grf_train.results``
simulates and trains on (:func:`armature_note` compares the two in docs/results.md).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import tomllib

#: Rows (1 kHz) before a lift-off counted as its unloading phase.
LIFTOFF_ROWS = 30


def rows_to_flight(contact: np.ndarray) -> np.ndarray:
    """Per row: rows to the next flight row (``contact`` < 0.5; 0 in flight, ``len + 1`` when
    no flight follows)."""
    n = len(contact)
    flight = np.flatnonzero(np.asarray(contact) < 0.5)
    nxt = np.searchsorted(flight, np.arange(n))
    out = np.full(n, n + 1)
    has = nxt < len(flight)
    out[has] = flight[nxt[has]] - np.arange(n)[has]
    return out


def knee_nyquist_ratio(robot_spec: str) -> tuple[float, float]:
    """``(Kd dt / I, I)`` for the knee in flight, where it drives only the calf: ``I`` is the
    calf's inertia about the knee plus the knee's armature, kg m^2. An explicit derivative gain
    held over the control period is unstable at the Nyquist frequency (the torque's sign
    flipping every tick) when the ratio exceeds 2."""
    from grf_train.closeloop.robot import load_params

    p = load_params(robot_spec)
    inertia = p.calf.inertia + p.calf.mass * p.calf.com ** 2 + p.knee_armature
    return p.kd * p.control_period / inertia, inertia


def zigzag_shares(cols: dict[str, np.ndarray]) -> dict[str, float]:
    """Where the knee torque zig-zags (its step changes sign at a tick, within one run) on a
    simulated log with a contact column: percent of the flight ticks (``flight``), of the
    contact ticks in the last :data:`LIFTOFF_ROWS` before a lift-off (``last30``) and of the
    other contact ticks (``other``), NaN where there are none; ``peak_flight_nm``: the largest
    knee torque in flight, N m (0 without flight)."""
    tau2, contact = cols["tau2"], cols["contact"] > 0.5
    n = len(tau2)
    step = np.diff(tau2)
    zigzag = np.zeros(n, bool)
    zigzag[1:-1] = step[:-1] * step[1:] < 0
    if "run" in cols:
        zigzag[1:-1] &= cols["run"][2:] == cols["run"][:-2]
    last30 = contact & (rows_to_flight(cols["contact"]) <= LIFTOFF_ROWS)
    other = contact & ~last30
    out = {k: 100 * float(zigzag[m].mean()) if m.any() else float("nan")
           for k, m in (("flight", ~contact), ("last30", last30), ("other", other))}
    out["peak_flight_nm"] = float(np.abs(tau2[~contact]).max()) if (~contact).any() else 0.0
    return out


def pd_chatter_note(log: Path, robot_spec: str, test: dict | None) -> str:
    """Markdown paragraph: the explicit PD's Nyquist instability in flight, measured on a
    simulated log, and the scores on the rows the authors' data collector keeps."""
    from grf_train.data import read_log
    from grf_train.rows import COLLECTOR_MAX_GRF, COLLECTOR_MAX_TORQUE_STEP

    cols = read_log(log)
    if "contact" not in cols:
        return ""
    ratio, inertia = knee_nyquist_ratio(robot_spec)
    share = zigzag_shares(cols)
    text = (f"Why flight, landings and the last milliseconds before a lift-off score as they do: "
            f"the 1 kHz PD is explicit (the torque computed from the state at a tick and held "
            f"for the period, as in the authors' controller), and an explicit derivative gain "
            f"is unstable at the Nyquist frequency (500 Hz: the torque zig-zags, its step "
            f"changing sign every tick) once `Kd dt` exceeds twice the inertia it drives. In "
            f"flight the knee drives only the calf, {inertia:.3g} kg m^2 about the knee with no "
            f"armature in the authors' URDF: `Kd dt / I` = {ratio:.2f}. On `{log.name}` the "
            f"knee torque zig-zags at {share['flight']:.0f} % of the flight ticks (reaching "
            f"{share['peak_flight_nm']:.0f} N m), at {share['last30']:.0f} % of the contact "
            f"ticks in the last 30 ms before a lift-off, where the contact unloads, and at "
            f"{share['other']:.0f} % of the other contact ticks, where the ground ties the knee "
            f"to the guided mass. With the armature of our `default` robot (rotor inertia "
            f"reflected through its gears) the ratio is {knee_nyquist_ratio('default')[0]:.2f}. "
            f"The authors' RaiSim collector "
            f"(`collectData` in their Estimation-GRF code) ends a run at its first zero-GRF row, "
            f"at a GRF above {COLLECTOR_MAX_GRF:g} N (their \"RaiSim error 1\") or at a "
            f"knee-torque step above {COLLECTOR_MAX_TORQUE_STEP:g} N m (\"RaiSim error 2\"), "
            f"so their training and validation rows hold no flight, landing or grown zig-zag. ")
    c = (test or {}).get("collector_rows")
    if c:
        cuts = c["runs_cut"]
        text += (f"Our independent sine runs scored on the rows that collector keeps "
                 f"(*collector rows* in the table; {cuts['whole']} runs whole, "
                 f"{cuts['flight']} cut at a flight, {cuts['torque_step']} at a torque step, "
                 f"{cuts['grf']} at the GRF bound): {c['rmse']:.3g} N RMSE over {c['n']} rows, "
                 f"max {c['max_error']:.3g} N.")
    return text + "\n"


def with_armature(robot_spec: str, like: str = "default") -> str | None:
    """Robot-file text (TOML, as ``grf_rs.Robot.to_toml`` writes it) of ``robot_spec`` with the
    rotor inertia of ``like``'s hip and knee, named ``<name>+armature``; None when ``robot_spec``
    already has an armature on a joint (there is no counterfactual to make)."""
    import grf_rs  # type: ignore[import-not-found]

    base = grf_rs.Robot.load(robot_spec).to_toml()
    cur = tomllib.loads(base)
    donor = tomllib.loads(grf_rs.Robot.load(like).to_toml())
    if cur["hip"]["rotor_inertia"] > 0 or cur["knee"]["rotor_inertia"] > 0:
        return None
    lines, section = [], None
    for line in base.splitlines():
        head = re.match(r"\[(\w+)\]\s*$", line)
        if head:
            section = head.group(1)
        elif section in ("hip", "knee") and line.startswith("rotor_inertia"):
            line = f"rotor_inertia = {donor[section]['rotor_inertia']!r}"
        elif section is None and line.startswith("name ="):
            line = f"name = \"{cur['name']}+armature\""
        lines.append(line)
    text = "\n".join(lines) + "\n"
    new = tomllib.loads(text)
    for joint in ("hip", "knee"):
        if new[joint]["rotor_inertia"] != donor[joint]["rotor_inertia"]:
            raise ValueError(f"{robot_spec}: could not set the {joint}'s rotor_inertia")
    return text


def landing_share(s1: dict) -> float:
    """Share (0-1) of a stage-1 run's held-out squared error in its flight/landing rows (0 when
    its held-out runs have none)."""
    fl, whole = s1.get("val_flight_landing"), s1["val"]
    if not fl or whole["rmse"] == 0:
        return 0.0
    return fl["rmse"] ** 2 * fl["n"] / (whole["rmse"] ** 2 * whole["n"])


def armature_note(base: dict, arm: dict) -> str:
    """Markdown: the robot against its armature counterfactual, same recipe and seeds.

    Each of ``base`` and ``arm`` holds ``ratio`` (:func:`knee_nyquist_ratio`), ``zigzag``
    (:func:`zigzag_shares` of its independent sine runs), ``grf_max`` (N, its training log),
    ``rows_200`` and ``rows_200_stop`` (its rows above 200 N, and how many of them are at a
    joint stop), ``s1`` (the stage-1 metrics) and ``test`` (``evaluate --json`` on its
    independent sine runs);
    each also ``inertia`` (the knee's in flight, armature included, kg m^2); ``arm`` also
    ``robot`` (its file), ``armature`` (kg m^2 at each joint), ``budget`` (the error-budget
    paragraph of its network) and optionally ``worst`` (markdown with a leading space: the
    held-out run that holds its whole-run error)."""
    def z(d: dict) -> str:
        s = d["zigzag"]
        return f"{s['flight']:.0f} / {s['last30']:.0f} / {s['other']:.0f} %"

    def held(d: dict) -> str:
        s1 = d["s1"]
        parts = [s1.get("val"), s1.get("val_settled_stance"), s1.get("val_collector_rows")]
        return " / ".join(f"{p['rmse']:.3g}" if p else "-" for p in parts) + " N"

    def big(d: dict) -> str:
        return f"{d['grf_max']:.0f} N; {d['rows_200']} ({d['rows_200_stop']})"

    def test(d: dict) -> str:
        t = d["test"]
        parts = [t, t.get("settled_stance"), t.get("flight_landing"), t.get("collector_rows")]
        return " / ".join(f"{p['rmse']:.3g}" if p else "-" for p in parts) + " N"

    rows = [("knee `Kd dt / I` in flight", f"{base['ratio']:.2f}", f"{arm['ratio']:.3f}"),
            ("knee torque zig-zag on the independent sine runs: flight / last 30 ms before a "
             "lift-off / other contact ticks", z(base), z(arm)),
            ("largest knee torque in flight", f"{base['zigzag']['peak_flight_nm']:.1f} N m",
             f"{arm['zigzag']['peak_flight_nm']:.1f} N m"),
            ("largest GRF in the training log; its rows above 200 N (of them at a joint stop)",
             big(base), big(arm)),
            ("held-out runs: all / settled stance / collector rows", held(base), held(arm)),
            ("independent sine runs: all / settled stance / flight-landing / collector rows",
             test(base), test(arm))]
    out = ["### Counterfactual: the same robot with an armature", "",
           f"Is the missing armature what keeps whole held-out runs above 0.01 N? The same "
           f"pipeline (sine grid of the same size and seed, slow set, results recipe, "
           f"independent sine runs of the same seed) on `{arm['robot']}`: the robot above with "
           f"the `default` robot's rotor inertia, {arm['armature']:.4g} kg m^2 at each joint "
           "after its gears.", "",
           "| | without armature | with armature |", "|---|---|---|"]
    out += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    stopped = arm["zigzag"]["flight"] < 10 <= base["zigzag"]["flight"]
    share = landing_share(arm["s1"])
    tail = ("The armature stops the zig-zag" if stopped else "The zig-zag stays")
    tail += (f" but not the impacts, which still dominate whole runs (the flight/landing "
             f"rows hold {100 * share:.0f} % of the held-out runs' squared error)."
             if share > 0.9 else ".")
    tail += arm.get("worst", "") + " "
    budget = arm["budget"].strip()
    weight = arm["armature"] / (arm["inertia"] - arm["armature"])
    out += ["", tail + "With the armature, the rotor's inertial torque (armature times joint "
            "acceleration) is in the motor torques, while the features see the joint rates only "
            "at 0, 20 and 40 ms. For the network trained with the armature, "
            + budget[:1].lower() + budget[1:] + f" (Here the armature weighs joint "
            f"accelerations {weight:.0f} times more than the calf's own inertia does.)", ""]
    return "\n".join(out) + "\n"
