"""Table 6 on a stand-in physical robot: the paper's Table 6 needs joint states of its real
robot, which the shared data lacks, so a robot with a known gap to the model stands in.

1. Stand-in logs: ``leg-driver run --sim --fast`` on the `default` robot with effects the
   estimators are not told about (:data:`EFFECTS`: joint Coulomb friction, a torque scale, a
   state delay, an extra base mass), four motions (:data:`MOTIONS`), each exported to CSV.
2. Stage 1 trained on the nominal simulator (``grf-train simulate`` + ``train-stage1 --quick``
   on the `default` robot, no effects).
3. Each log split in time: the first :data:`FIT_FRACTION` fits, the rest is scored.
4. The bridge trained on the fit parts' stage-1 series against their load-cell column (windows
   never cross a log).
5. Scored on the rest: the two-stage estimate, the naive stage 1, the SMO and the momentum
   observer (``grf_rs.Observer`` on the nominal model), and stage 1 trained on the robot that
   ``grf-train close-loop`` identifies from the fit parts (the fifth row).

Every output is reused while a stamp next to it records the same inputs
(:func:`grf_train.results.steps.reuse_or_run`'s rule).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from grf_train import paper
from grf_train.results.paths import ROOT
from grf_train.results.steps import digest, fresh, reuse_or_run, simulate_argv, simulator_build

#: The stand-in robot's undeclared gap to the `default` model (``leg-driver run --effect``).
EFFECTS = {"hip_coulomb": 0.15, "knee_coulomb": 0.4, "torque_scale": 0.92,
           "state_delay": 0.002, "extra_base_mass": 0.4}
#: The four motions (``leg-driver run --trajectory``), like the paper's four.
MOTIONS = ("sine", "cubic", "sine-grid", "hold-sine")
#: Leading share of each stand-in log the bridge and close-the-loop fit on.
FIT_FRACTION = 0.6
#: Seconds left out at the start of each scored part (observer convergence, histories).
SKIP_S = 0.5
#: Seed of the nominal stage-1 training log (other than every results log).
NOMINAL_SEED = 21


@dataclass
class Table6Budget:
    """How much the step may spend: seconds per motion, nominal samples, bridge members and
    epochs, bridge window."""

    seconds: float = 60.0
    samples: int = 200_000
    ensemble: int = 4
    epochs: int = 30
    count: int = 20
    interval_ms: int = 20

    def caption(self) -> str:
        """Markdown sentence naming the budget."""
        return (f"{len(MOTIONS)} motions of {self.seconds:g} s each; stage 1: `train-stage1 "
                f"--quick` on {self.samples:,} nominal sine-grid samples; bridge "
                f"{self.count} x {self.interval_ms} ms, {self.ensemble} members, "
                f"{self.epochs} epochs.")


def driver() -> Path:
    """The ``leg-driver`` binary next to this interpreter, else the release build."""
    for p in (Path(sys.executable).parent / "leg-driver", ROOT / "target" / "release" /
              "leg-driver"):
        if p.is_file():
            return p
    raise ValueError("table6 needs the leg-driver binary (scripts/setup builds it)")


def sim_config(work: Path) -> Path:
    """The driver's built-in sim configuration with the `default` robot."""
    src = (ROOT / "crates" / "leg-driver" / "config" / "sim.toml").read_text()
    text = src.replace('robot = "seed"', 'robot = "default"', 1)
    if text == src:
        raise ValueError("table6: the sim config no longer names robot = \"seed\"")
    path = work / "sim-default.toml"
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return path


def motion_argv(motion: str, work: Path) -> list[str]:
    """The ``--trajectory`` value of a motion (``hold-sine``: a file written here, a hold then
    slow sines at two heights)."""
    if motion != "hold-sine":
        return [motion]
    path = work / "hold-sine.toml"
    text = ('kind = "sequence"\nparts = [\n'
            '  { kind = "hold", h = 0.36, duration = 3.0 },\n'
            '  { kind = "sine", h0 = 0.36, amplitude = 0.02, frequency = 0.3, '
            'phase = 1.5707963267948966, duration = 20.0 },\n'
            '  { kind = "sine", h0 = 0.32, amplitude = 0.03, frequency = 0.7, '
            'phase = 1.5707963267948966, duration = 40.0 },\n]\n')
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return [str(path)]


def stand_in_logs(work: Path, budget: Table6Budget, force: bool) -> list[Path]:
    """Run (or reuse) the four stand-in driver logs; returns their CSV exports."""
    exe, cfg = driver(), sim_config(work)
    effects = [a for k, v in EFFECTS.items() for a in ("--effect", f"{k}={v:g}")]
    out = []
    for motion in MOTIONS:
        mcap, csv = work / f"standin-{motion}.mcap", work / f"standin-{motion}.csv"
        traj = motion_argv(motion, work)
        argv = [str(exe), "run", "--sim", "--fast", "--no-realtime", "--config", str(cfg),
                "--trajectory", *traj, "--duration", f"{budget.seconds:g}", *effects,
                "--log", str(mcap), "--overwrite"]
        inputs = {"argv": argv[1:], "driver": digest(exe), "config": digest(cfg),
                  "trajectory": digest(Path(traj[0])) if Path(traj[0]).is_file() else None}
        stamp = csv.with_name(csv.name + ".inputs.json")
        if not fresh(csv, stamp, inputs, force):
            print(f"$ {' '.join(argv)}", flush=True)
            subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
            csv.unlink(missing_ok=True)
            subprocess.run([str(exe), "export", str(mcap), "--csv", str(csv)], check=True,
                           stdout=subprocess.DEVNULL)
            stamp.write_text(json.dumps(inputs) + "\n")
        out.append(csv)
    return out


def split_log(csv: Path, fraction: float) -> tuple[Path, Path]:
    """Write the first ``fraction`` and the rest of a log as ``.npz`` logs next to it."""
    from grf_train.data import read_log

    cols = read_log(csv)
    cut = int(len(cols["t"]) * fraction)
    parts = []
    for name, sl in (("fit", slice(0, cut)), ("rest", slice(cut, None))):
        path = csv.with_name(f"{csv.stem}-{name}.npz")
        np.savez(path, **{k: v[sl] for k, v in cols.items()})
        parts.append(path)
    return parts[0], parts[1]


def stage1_model(d: Path, robot: str, budget: Table6Budget, force: bool,
                 extra: dict | None = None) -> Path:
    """Simulate a sine grid on ``robot`` and train ``train-stage1 --quick`` on it (reused)."""
    d.mkdir(parents=True, exist_ok=True)
    sim = d / "train.csv"
    sim_argv = simulate_argv(robot, "sine-grid", budget.samples, NOMINAL_SEED, sim)
    build = simulator_build()
    reuse_or_run(sim, {"argv": sim_argv, "grf_rs": build, **(extra or {})}, sim_argv, force,
                 replace=True)
    argv = ["train-stage1", "--data", str(sim), "--out", str(d / "stage1"), "--robot", robot,
            "--quick", "--json"]
    reuse_or_run(d / "stage1" / "metrics.json", {"argv": argv, "data": digest(sim),
                                                 "grf_rs": build}, argv, force,
                 stamp=d / "stage1" / "recipe.json")
    return d / "stage1" / "stage1.safetensors"


def fit_bridge(model: Path, fits: list[Path], out: Path, budget: Table6Budget) -> Path:
    """Train the bridge on the fit parts' stage-1 series (nominal ``model``) against their
    load-cell column; windows never cross a log. Returns the weights file."""
    from grf_train import weights
    from grf_train.bridge import BridgeRecipe, stance_gate, train_bridge, windows
    from grf_train.commands import compare
    from grf_train.data import read_log
    from grf_train.models import to_format

    xs, ys, segs, at = [], [], [], 0
    for f in fits:
        cols = read_log(f)
        s1 = compare.learned(argparse.Namespace(bridge=None), model, cols)["stage1"]
        ok = np.flatnonzero(np.isfinite(s1))
        a = int(ok[0]) if len(ok) else len(s1)
        xs.append(s1[a:])
        ys.append(cols["grf"][a:])
        segs.append((at, at + len(s1) - a))
        at += len(s1) - a
    x, y = np.concatenate(xs), np.concatenate(ys)
    recipe = BridgeRecipe(count=budget.count, interval_ms=budget.interval_ms,
                          epochs=budget.epochs, ensemble=budget.ensemble, drift="none",
                          drop_head=0.0).check()
    recipe.stance_min = stance_gate(recipe.stance_min, x)
    w, t, _ = windows(x, y, segs, recipe.count, recipe.interval_ms)
    with tqdm(total=recipe.ensemble, desc="table6 bridge", unit="member") as bar:
        net, _, _ = train_bridge(w, t, w[:0], t[:0], recipe, progress=bar)
    weights.save_model(out, bridge=to_format(net),
                       bridge_features={"count": recipe.count,
                                        "interval_ms": recipe.interval_ms, "period_ms": 1},
                       info={"kind": "bridge", "recipe": recipe.to_dict(),
                             "data": [str(f) for f in fits]}, force=True)
    return out


def score(model: Path, bridge: Path, after: Path | None, rests: list[Path]) -> dict:
    """Every estimator on the scored parts, pooled over the motions on the rows where all are
    valid (after ``SKIP_S`` s of each part): {estimator: scores}."""
    from grf_train.commands import compare
    from grf_train.data import read_log
    from grf_train.metrics import scores

    pooled: dict[str, list[np.ndarray]] = {}
    for r in rests:
        cols = read_log(r)
        ns = argparse.Namespace(bridge=str(bridge), robot="default", momentum_bandwidth=None,
                                smo_rate=None, smo_boundary=None)
        series = compare.learned(ns, model, cols)
        series.update(compare.observers(ns, cols))
        if after is not None:
            series["closeloop"] = compare.learned(argparse.Namespace(bridge=None), after,
                                                  cols)["stage1"]
        mask = compare.common_mask(cols, series, SKIP_S)
        for k, v in series.items():
            pooled.setdefault(k, []).append(v[mask])
        pooled.setdefault("_measured", []).append(cols["grf"][mask])
        stance = compare.settled_stance(cols)
        pooled.setdefault("_stance", []).append(
            (np.ones(len(mask), bool) if stance is None else stance)[mask])
    measured = np.concatenate(pooled.pop("_measured"))
    stance = np.concatenate(pooled.pop("_stance"))
    out = {}
    for k, v in pooled.items():
        est = np.concatenate(v)
        out[k] = {**scores(est, measured), "stance": scores(est[stance], measured[stance])}
    return out


def step(work: Path, budget: Table6Budget, force: bool) -> tuple[dict, str]:
    """Run (or reuse) the whole stand-in comparison; returns (scores, caption markdown)."""
    work.mkdir(parents=True, exist_ok=True)
    logs = stand_in_logs(work, budget, force)
    parts = [split_log(c, FIT_FRACTION) for c in logs]
    fits, rests = [p[0] for p in parts], [p[1] for p in parts]
    model = stage1_model(work / "nominal", "default", budget, force)
    inputs = {"budget": budget.__dict__, "model": digest(model),
              "logs": [digest(c) for c in logs], "fit": FIT_FRACTION}
    bridge = work / "bridge.safetensors"
    if not fresh(bridge, work / "bridge.inputs.json", inputs, force):
        print("$ table6: bridge on the stand-in logs' fit parts", flush=True)
        fit_bridge(model, fits, bridge, budget)
        (work / "bridge.inputs.json").write_text(json.dumps(inputs) + "\n")
    cl = work / "close-loop"
    cl_argv = ["close-loop", *[a for f in fits for a in ("--measured", str(f))], "--robot",
               "default", "--out", str(cl), "--bootstrap", "20", "--no-resim", "--quiet"]
    reuse_or_run(cl / "robot.toml", {"argv": cl_argv, "logs": inputs["logs"]}, cl_argv, force)
    after = stage1_model(work / "updated", str(cl / "robot.toml"), budget, force,
                         {"robot": digest(cl / "robot.toml")})
    result = score(model, bridge, after, rests)
    found = _identified(cl / "report.json")
    caption = ("Stand-in robot: `leg-driver run --sim --fast` on the `default` robot with "
               "effects the estimators are not told of ("
               + ", ".join(f"`{k}={v:g}`" for k, v in EFFECTS.items())
               + f"), motions {', '.join(f'`{m}`' for m in MOTIONS)}; each log's first "
               f"{100 * FIT_FRACTION:.0f} % trains the bridge against the load-cell column (`grf`) and "
               "feeds close-the-loop, the rest is scored (all rows where every estimator is "
               f"valid, after {SKIP_S:g} s; settled stance: in contact, at least "
               f"{compare_settle_ms()} ms after the last flight). Observers on the nominal "
               "`default` model. "
               + budget.caption()
               + (f" Close-the-loop identified: {found}." if found else "")
               + f" The naive row's paper column is the paper's naive Sim2Real figure "
               f"({paper.NAIVE_SIM2REAL_RMSE:g} N, stage 1 alone on its robot); its Table 6 "
               "has no momentum observer.")
    return result, caption


def compare_settle_ms() -> str:
    """The settled-stance rule's wait after a flight, ms (``compare.SETTLE``)."""
    from grf_train.commands import compare

    return f"{compare.SETTLE * 1000:.0f}"


def _identified(report: Path) -> str:
    """The effects close-the-loop's report accepted, as text (empty when unreadable)."""
    try:
        r = json.loads(report.read_text())
    except (OSError, json.JSONDecodeError):
        return ""
    eff = r.get("updated_effects") or {}
    if not isinstance(eff, dict):
        return ""
    return ", ".join(f"`{k}={v:.3g}`" for k, v in eff.items()
                     if isinstance(v, (int, float)) and not isinstance(v, bool) and v)
