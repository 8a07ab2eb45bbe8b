"""Measured logs with undeclared effects, for tests and demonstrations.

``make_log`` simulates the nominal robot with effects switched on (and sensing nuisances) with
``grf_rs.simulate`` (the rapier simulator, engine ``"grf_rs"``, the default) or with the
independent numpy simulator :mod:`refsim` (engine ``"refsim"``: different contact model,
integrator and reference, for logs from a simulator close-the-loop was not built on); it writes
the eight standard columns only, so that close-the-loop sees nothing but what a measured log
holds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from grf_train.closeloop.robot import load_params

from support import refsim

COLUMNS = ("t", "q1", "q2", "dq1", "dq2", "tau1", "tau2", "grf")
NUISANCE = {"encoder_noise": 1e-4, "grf_noise": 0.2}


def simulate(effects: dict[str, float], seconds: float, seed: int = 1, robot: str = "default",
             engine: str | None = None, trajectory: str = "sine-grid") -> dict[str, np.ndarray]:
    """Simulate ``seconds`` of motion with ``effects`` (nuisances included) with ``engine``
    ``"grf_rs"`` (default; ``trajectory`` is a ``grf_rs.simulate`` set: sine-grid, random,
    cubic, mix, or ``lifted``: ``grf_rs.simulate_lifted`` on the lifted sweep) or ``"refsim"`` (``sine-grid`` or ``cubic`` stance, or ``lifted``: the carriage
    held, joint multi-sines)."""
    engine = engine or "grf_rs"
    n = int(round(seconds * 1000))
    if engine == "grf_rs":
        import grf_rs

        r = grf_rs.Robot.load(robot)
        if trajectory == "lifted":
            from grf_train.closeloop.experiments import lifted_sweep, sample_joint_multisine

            q1, q2 = sample_joint_multisine(lifted_sweep(load_params(robot), seconds, seed), 0.001)
            cols = grf_rs.simulate_lifted(r, q1, q2, seed=seed, effects=dict(effects))
        else:
            cols = grf_rs.simulate(r, trajectory, n, seed, effects=dict(effects))
        return {k: np.asarray(v, float) for k, v in cols.items()}
    p = load_params(robot)
    if trajectory == "lifted":
        q = refsim.lifted_reference(p, seconds, 0.001, seed)
        return refsim.simulate_lifted(p, q, 0.001, effects=effects, seed=seed + 100, substeps=2)
    if trajectory == "cubic":
        h = refsim.cubic_reference(seconds, 0.001, seed)
    elif trajectory == "sine-grid":
        h = refsim.sine_grid_reference(seconds, 0.001, seed)
    else:
        raise ValueError(f"engine refsim simulates sine-grid, cubic or lifted, not {trajectory!r}")
    return refsim.simulate_stance(p, h, 0.001, effects=effects, seed=seed + 100, substeps=2)


def make_log(path: Path, effects: dict[str, float], seconds: float = 30.0, seed: int = 1,
             nuisance: bool = True, engine: str | None = None, trajectory: str = "sine-grid") -> Path:
    """Write a standard 8-column CSV log with ``effects`` (plus nuisances) to ``path``."""
    eff = dict(NUISANCE) if nuisance else {}
    eff.update(effects)
    return write_log(path, simulate(eff, seconds, seed, engine=engine, trajectory=trajectory))


def write_log(path: Path, cols: dict[str, np.ndarray]) -> Path:
    """Write the eight standard columns of ``cols`` as a CSV log at ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.stack([cols[c] for c in COLUMNS], axis=1), delimiter=",",
               header=",".join(COLUMNS), comments="", fmt="%.9g")
    return path
