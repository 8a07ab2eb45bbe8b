"""The results pipeline's steps: run a ``grf-train`` command in-process, or reuse its output
when a stamp next to it records the same inputs (command, data bytes, ``grf_rs`` build)."""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

from grf_train import cli
from grf_train.atomic import write_text as write_text_atomic
from grf_train.chatter import armature_note, knee_nyquist_ratio, with_armature, zigzag_shares
from grf_train.results.checks import error_budget
from grf_train.results.paths import ROOT, SHARED
from grf_train.results.render import worst_run_sentence


def _run(argv: list[str]) -> dict:
    """One grf-train subcommand in-process; returns its ``--json`` output (plus seconds)."""
    print(f"$ grf-train {' '.join(argv)}", flush=True)
    return cli.call(argv)[0]


def digest(path: Path) -> str:
    """Content hash of a file (hex, 16 digits)."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def simulator_build() -> str:
    """Content hash of the loaded ``grf_rs`` extension: changes when the simulator is rebuilt."""
    import grf_rs._native as native  # type: ignore[import-not-found]

    return digest(Path(native.__file__))


def fresh(output: Path, stamp: Path, inputs: object, force: bool) -> bool:
    """True when ``output`` exists and ``stamp`` records the same ``inputs`` (JSON-able)."""
    if force or not output.exists() or not stamp.exists():
        return False
    try:
        return json.loads(stamp.read_text()) == json.loads(json.dumps(inputs))
    except json.JSONDecodeError:
        return False


def reuse_or_run(output: Path, inputs: dict, argv: list[str], force: bool,
                 stamp: Path | None = None, replace: bool = False) -> None:
    """Run ``grf-train argv`` unless ``output`` was made from the same ``inputs``, then record
    them in ``stamp`` (default ``<output>.inputs.json``); ``replace`` deletes a stale output
    first (for commands that refuse to overwrite)."""
    stamp = stamp or output.with_name(output.name + ".inputs.json")
    if fresh(output, stamp, inputs, force):
        return
    if replace:
        output.unlink(missing_ok=True)
    _run(argv)
    stamp.write_text(json.dumps(inputs) + "\n")



def stage1_simulates(argv: list[str]) -> bool:
    """Whether the ``train-stage1`` command ``argv`` simulates runs itself (slow runs, the
    coverage runs of ``--quick`` or ``--coverage-runs``, domain randomisation), so that its
    output also depends on the ``grf_rs`` build."""
    from grf_train.commands import train_stage1

    parser = argparse.ArgumentParser(prog="train-stage1", add_help=False)
    train_stage1.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    train_stage1.resolve_profile(args)
    return args.slow_runs > 0 or args.coverage_runs > 0 or bool(args.randomize)


def stage1_step(s1dir: Path, sim: Path, test: Path, cubic: Path, rand: Path,
                args: argparse.Namespace, plots: bool, extra: list[str] | None = None,
                argv: list[str] | None = None) -> tuple[dict, dict]:
    """Train (or reuse) one stage-1 recipe (the results recipe plus ``extra``, or the
    ``train-stage1`` command ``argv``) and score it on every evaluation set."""
    s1argv = (stage1_argv(sim, s1dir, args.stage1_seconds, args.robot) + list(extra or [])
              if argv is None else argv)
    inputs = {"argv": s1argv, "data": digest(sim),
              "grf_rs": simulator_build() if stage1_simulates(s1argv) else None}
    reuse_or_run(s1dir / "metrics.json", inputs, s1argv, args.force,
                 stamp=s1dir / "recipe.json")
    s1 = json.loads((s1dir / "metrics.json").read_text())
    s1["argv"] = s1argv
    model = s1dir / "stage1.safetensors"
    evals = {}
    for name, data in (("sine-grid-test", test), ("cubic", cubic), ("random-sines", rand),
                       ("raisim-valid1", SHARED / "peer" / "raisim-valid1.csv"),
                       ("raisim-valid2", SHARED / "peer" / "raisim-valid2.csv")):
        if data.exists():
            plot = ["--plot", str(s1dir.parent / f"eval-{name}.png")] if plots else []
            evals[name] = _run(["evaluate", "--model", str(model), "--data", str(data), "--robot", args.robot,
                                "--stage1-only", "--json", *plot])
    return s1, evals


#: Seeds and size of the simulated logs: the training sine grid, the independent sine runs.
SIM_SEED, TEST_SEED, TEST_ROWS = 3, 6, 40_000


def simulate_argv(robot: str, trajectory: str, samples: int, seed: int, out: Path) -> list[str]:
    """The ``grf-train simulate`` command of one simulated log."""
    return ["simulate", "--robot", robot, "--trajectory", trajectory, "--samples", str(samples),
            "--seed", str(seed), "--out", str(out)]


def armature_step(d: Path, args: argparse.Namespace, build: str, s1: dict, evals: dict,
                  sim: Path, test: Path) -> str:
    """The armature counterfactual (``grf_train.chatter``): ``args.robot`` with the `default`
    robot's rotor inertias, its sine grid and independent sine runs simulated with the same
    seeds, the same stage-1 recipe trained on them; returns the markdown comparing it with the
    main run (``s1``, ``evals``), or "" when the robot already has an armature."""
    import numpy as np

    from grf_train.closeloop.robot import load_params
    from grf_train.data import read_log
    from grf_train.rows import away_from_stops

    text = with_armature(args.robot)
    if text is None:
        return ""
    d.mkdir(parents=True, exist_ok=True)
    robot = d / "robot.toml"
    if not robot.exists() or robot.read_text() != text:
        write_text_atomic(robot, text)
    a_sim, a_test = d / "sim.csv", d / "sine-test.csv"
    for path, n, seed in ((a_sim, args.samples, SIM_SEED), (a_test, TEST_ROWS, TEST_SEED)):
        argv = simulate_argv(str(robot), "sine-grid", n, seed, path)
        reuse_or_run(path, {"argv": argv, "grf_rs": build, "robot": digest(robot)}, argv,
                     args.force, replace=True)
    s1dir = d / "stage1"
    argv = stage1_argv(a_sim, s1dir, args.stage1_seconds, str(robot))
    reuse_or_run(s1dir / "metrics.json", {"argv": argv, "data": digest(a_sim), "grf_rs": build,
                                          "robot": digest(robot)},
                 argv, args.force, stamp=s1dir / "recipe.json")
    model = s1dir / "stage1.safetensors"
    a_eval = _run(["evaluate", "--model", str(model), "--data", str(a_test), "--robot",
                   str(robot), "--stage1-only", "--json"])

    def side(spec: str, metrics: dict, ev: dict, log: Path, test_log: Path) -> dict:
        ratio, inertia = knee_nyquist_ratio(spec)
        cols = read_log(log)
        big = cols["grf"] > 200.0
        return {"ratio": ratio, "inertia": inertia, "zigzag": zigzag_shares(read_log(test_log)),
                "grf_max": float(np.max(cols["grf"])), "rows_200": int(big.sum()),
                "rows_200_stop": int((big & ~away_from_stops(cols, spec)).sum()),
                "s1": metrics, "test": ev}

    arm = side(str(robot), json.loads((s1dir / "metrics.json").read_text()), a_eval, a_sim,
               a_test)
    arm.update({"robot": robot.relative_to(ROOT) if robot.is_relative_to(ROOT) else robot,
                "armature": load_params(str(robot)).knee_armature,
                "budget": error_budget(model, a_test, str(robot)),
                "worst": worst_run_sentence(arm["s1"], "held-out runs with the armature")})
    base = side(args.robot, s1, evals.get("sine-grid-test", {}), sim, test)
    return armature_note(base, arm)


#: Loss weight of the rows outside settled stance in the results recipe.
OTHERS_WEIGHT = 1e-5


def stage1_argv(sim: Path, out: Path, seconds: float, robot: str) -> list[str]:
    """The stage-1 results recipe (not the paper's schedule; see docs/results.md): the sine grid
    plus 20 slow stance runs, trained on settled-stance rows with the rest (flight, landing
    impacts, joint stops) at loss weight 1e-5, fixed batch 1024, Adam 3e-3 with a cosine decay
    over 120 epochs."""
    return ["train-stage1", "--data", str(sim), "--out", str(out), "--robot", robot,
            "--slow-runs", "20", "--slow-seconds", "20",
            "--train-on", "stance", "--others-weight", str(OTHERS_WEIGHT),
            "--fixed-batch", "--batch", "1024", "--lr", "3e-3", "--schedule", "cosine",
            "--epochs", "120", "--max-seconds", str(seconds), "--json"]
