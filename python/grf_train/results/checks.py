"""Physics checks and error breakdowns written into the results: the simulators against
leg-model's rigid-body stance dynamics, where a stage-1 network's stance error lives, the
bridge's stance gate on the real data."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from grf_train.chatter import rows_to_flight
from grf_train.results.paths import SHARED

if TYPE_CHECKING:
    import numpy as np


def static_check(robot_spec: str, sim: Path) -> str:
    """Cross-simulator physics check (markdown paragraph): both simulators' GRF against
    leg-model's rigid-body stance dynamics evaluated on their own logged states (the joint
    view ``J^-T (M ddq + h - tau)``, accelerations from the logged rates)."""
    import numpy as np

    try:
        import grf_rs  # type: ignore[import-not-found]

        from grf_train.data import read_log, read_raisim
    except ImportError:
        return ""
    robot = grf_rs.Robot.load(robot_spec)

    def resid(q1, q2, dq1, dq2, a1, a2, t1, t2, g) -> np.ndarray:  # noqa: ANN001
        return rigid_residual(robot, (q1, q2, dq1, dq2, a1, a2, t1, t2), g)

    parts = []
    for name in ("raisim-valid1", "raisim-valid2"):
        path = SHARED / "peer" / f"{name}.csv"
        if not path.exists():
            continue
        x, g = read_raisim(path)
        # The rows hold rates at t and t - 20 ms: a backward difference over 20 ms.
        r = resid(x[:, 0], x[:, 3], x[:, 6], x[:, 9], (x[:, 6] - x[:, 7]) / 0.02,
                  (x[:, 9] - x[:, 10]) / 0.02, x[:, 12], x[:, 13], g)
        parts.append(f"RaiSim {name.split('-')[1]}: mean {np.mean(r):+.1e} N, "
                     f"RMS {np.sqrt(np.mean(r ** 2)):.1e} N")
    c = read_log(sim)
    dt = 1e-3
    a1 = np.diff(c["dq1"], append=c["dq1"][-1]) / dt
    a2 = np.diff(c["dq2"], append=c["dq2"][-1]) / dt
    r = resid(c["q1"], c["q2"], c["dq1"], c["dq2"], a1, a2, c["tau1"], c["tau2"], c["grf"])
    stance = (c["contact"] > 0.5) & np.isfinite(r)
    rest = stance & (np.abs(c["dq1"]) < 1e-3) & (np.abs(c["dq2"]) < 1e-3) & (np.abs(a1) < 0.05)
    parts.append(f"our simulator at rest: mean {np.mean(r[rest]):+.1e} N ({int(rest.sum())} rows), "
                 f"in stance: median |error| {np.median(np.abs(r[stance])):.1e} N")
    return ("Physics check: the GRF of each simulator against leg-model's rigid-body stance "
            "dynamics evaluated on that simulator's own states (" + "; ".join(parts) + "). "
            "RaiSim follows the rigid-body model of the URDF to the precision of its logged "
            "rates; so does ours since its contact stiffness was raised to 1000 Hz (with "
            "rapier's default 60 Hz contact the authors' leg sank 5.6 mm into the ground and "
            "the torque-to-GRF relation was off by 0.06 N, which a network trained on it "
            "carried as a bias on the RaiSim sets). The remaining cross-simulator error is "
            "the network's own.\n\n")


def error_budget(model: Path, log: Path, robot_spec: str) -> str:
    """Markdown paragraph: where the settled-stance error of ``model`` on a simulated sine log
    lives (reference starts, the last 200 ms before lift-off, the rest)."""
    import numpy as np

    from grf_train import engine
    from grf_train.data import read_log
    from grf_train.rows import stance_rows, warm_rows

    cols = read_log(log)
    if "h_d" not in cols or "contact" not in cols:
        return ""
    out, _ = engine.estimate_log(model, log, cols)
    ok = np.asarray(out["valid"], bool) & warm_rows(model, cols)
    err = np.asarray(out["stage1"], float) - cols["grf"]
    stance = ok & stance_rows(cols, robot_spec)
    n = len(err)
    # A sine starts after its settle hold (from rest since trajectory::REST_START; before, with
    # a step in the reference rate: a PD torque kick).
    moving = np.abs(np.diff(cols["h_d"], prepend=cols["h_d"][0])) > 0
    same_run = np.concatenate([[False], cols["run"][1:] == cols["run"][:-1]]) \
        if "run" in cols else np.ones(n, bool)
    # A start: the first moving row after at least 50 still rows of the same run.
    still = np.concatenate([[0], np.cumsum(~moving)])
    idx = np.arange(n)
    held = (idx >= 50) & ((still[idx] - still[np.maximum(idx - 50, 0)]) == 50)
    starts = np.flatnonzero(moving & held & same_run)
    kick = np.zeros(n, bool)
    for i in starts:
        kick[max(i - 1, 0):i + 30] = True
    to_flight = rows_to_flight(cols["contact"])
    last30 = to_flight <= 30
    before = (to_flight <= 200) & ~last30
    total = float(np.sum(err[stance] ** 2))
    # Bound: leg-model's rigid-body stance dynamics fed the logged states and their
    # central-difference accelerations (information no 20/40 ms feature set holds).
    rigid = rigid_stance_error(cols, robot_spec)

    def part(mask: np.ndarray) -> str:
        m = stance & mask
        share = float(np.sum(err[m] ** 2)) / total if total > 0 else float("nan")
        bound = (f"; rigid-body model {np.sqrt(np.mean(rigid[m] ** 2)):.3g} N"
                 if rigid is not None else "")
        return (f"{np.sqrt(np.mean(err[m] ** 2)):.3g} N over {int(m.sum())} rows, "
                f"{100 * share:.0f} %{bound}")

    return (f"Where the settled-stance error on `{log.name}` lives (RMSE, rows, share of the "
            f"squared error): the 30 ms after each of the {len(starts)} sine starts: "
            f"{part(kick)}; the last 30 ms before a lift-off: {part(last30 & ~kick)}; "
            f"30-200 ms before a lift-off: {part(before & ~kick)}; "
            f"the rest: {part(~kick & ~before & ~last30)}. Median |error| over settled stance "
            f"{np.median(np.abs(err[stance])):.2g} N. The rigid-body figures are leg-model's "
            f"stance dynamics fed each row's logged state and central-difference joint "
            f"accelerations.\n")


def rigid_residual(robot: object, state: tuple, grf: np.ndarray) -> np.ndarray:
    """leg-model's rigid-body stance GRF (``grf_rs.joint_view`` on ``state = (q1, q2, dq1,
    dq2, ddq1, ddq2, tau1, tau2)``) minus ``grf``, N."""
    import grf_rs  # type: ignore[import-not-found]
    import numpy as np

    return np.asarray(grf_rs.joint_view(robot, *state)["fz"], float) - grf


def rigid_stance_error(cols: dict, robot_spec: str) -> np.ndarray | None:
    """Per row: :func:`rigid_residual` of a log, accelerations by central differences of the
    logged rates at 1 kHz, N; None without grf_rs."""
    import numpy as np

    try:
        import grf_rs  # type: ignore[import-not-found]
    except ImportError:
        return None
    a1, a2 = np.gradient(cols["dq1"], 1e-3), np.gradient(cols["dq2"], 1e-3)
    state = (cols["q1"], cols["q2"], cols["dq1"], cols["dq2"], a1, a2, cols["tau1"], cols["tau2"])
    return rigid_residual(grf_rs.Robot.load(robot_spec), state, cols["grf"])


def gate_check(model: Path, stage1: np.ndarray) -> dict:
    """The deployed bridge's stance gate against the real data: the gate (N), the data's lowest
    stage-1 value (N), and what the network alone answers for a window of flight zeros (N)."""
    import numpy as np
    import torch

    from grf_train.weights import load_model

    net = load_model(model)["bridge"]
    gate, net.stance_min = net.stance_min, None
    with torch.no_grad():
        flight = float(net(torch.zeros(1, net.sizes[0])).item())
    return {"stance_min": gate, "data_min": float(np.min(stage1)), "ungated_flight": flight}

