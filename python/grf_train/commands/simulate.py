"""``grf-train simulate``: simulate the leg (rapier, Rust) and write a measured log.

The robot (``--robot default|seed|authors|FILE.toml``) follows a named trajectory set
(``sine-grid``, ``random``, ``cubic``, ``mix``) under the 1 kHz PD controller; ``--effect
name=value`` (repeatable) adds physical or sensing effects on top of the robot's own. The log
has exactly ``--samples`` rows in the measured-log format (``t,q1,q2,dq1,dq2,tau1,tau2,grf``
then ``contact,grf_x,z_base,run,h_d,grf_true``); the file format follows the extension of
``--out`` (``.csv`` or ``.npz``). Same arguments, same bytes. The summary names the runs in
which a joint reaches its stop: no estimator that reads the motor torques can know the GRF there.

``--lifted`` simulates the leg lifted instead (the carriage held on a stop, the foot never
touching): the joints follow the lifted identification trajectory (independent hip and knee
multi-sines within the joint limits, faded in from the rest pose;
``grf_train.closeloop.experiments``), or the ``joint_multisine`` file given with
``--trajectory-file`` (as close-loop writes it); ``grf`` is then the load cell's reading of no
force. Such a log, next to a stance log, separates per-joint effects in close-loop.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

NAME = "simulate"
HELP = "simulate the leg (rapier) under the PD controller and write a measured log"
SETS = ("sine-grid", "random", "cubic", "mix")
#: Extensions of the log formats ``--out`` can take (``grf_rs.write_log``).
OUT_FORMATS = (".csv", ".npz")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line options."""
    parser.add_argument("--robot", default="default",
                        help="default | seed | authors | FILE.toml (default: default)")
    parser.add_argument("--trajectory", default="sine-grid", choices=SETS,
                        help="trajectory set (default: sine-grid)")
    parser.add_argument("--samples", type=int, required=True, help="rows to simulate (1 kHz)")
    parser.add_argument("--seed", type=int, default=0, help="seed of trajectories and noise")
    parser.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                        help="add an effect, e.g. knee_coulomb=0.4 (repeatable; SI units)")
    parser.add_argument("--joint-margin", type=float, default=0.0, metavar="RAD",
                        help="plan the set's motions for joints this far off their stops, rad "
                        "(e.g. 0.17 = 10 deg; the robot keeps its stops; default 0)")
    parser.add_argument("--lifted", action="store_true",
                        help="the leg lifted (carriage held, foot in the air) following the lifted identification "
                             "trajectory (joint multi-sines); --trajectory is then ignored")
    parser.add_argument("--trajectory-file", metavar="FILE",
                        help="a trajectory TOML instead of --trajectory: a hip-height trajectory (kind sine, cubic, "
                             "hold, sequence), or with --lifted a joint_multisine (as close-loop writes them)")
    parser.add_argument("--out", required=True, help="output log: FILE.csv or FILE.npz")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def parse_effects(items: list[str]) -> dict[str, float]:
    """``["knee_coulomb=0.4", ...]`` -> ``{"knee_coulomb": 0.4}``; ValueError naming the item."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--effect {item!r}: expected NAME=VALUE, e.g. knee_coulomb=0.4")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--effect {item!r}: {value!r} is not a number") from None
    return out


def simulate_columns(robot: object, trajectory: str, samples: int, seed: int,
                     effects: dict[str, float], progress: bool = True,
                     joint_margin: float = 0.0, out: str | None = None,
                     overwrite: bool = False) -> dict[str, np.ndarray]:
    """One ``grf_rs.simulate`` of the set (all cores, the runs batched in rapier worlds), with a
    progress bar fed as runs finish; with ``out``, the log is also written there (by Rust, from
    the simulated columns)."""
    import grf_rs

    with tqdm(total=samples, unit="rows", unit_scale=True, disable=not progress,
              desc=f"simulate {trajectory}") as bar:
        return grf_rs.simulate(robot, trajectory, samples, seed, effects=effects,
                               joint_margin=joint_margin, progress=bar.update, out=out,
                               overwrite=overwrite)


def read_trajectory_file(path: str) -> dict:
    """A trajectory TOML (a ``leg_model::Trajectory`` table, or ``joint_multisine``) as a dict."""
    import tomllib

    try:
        spec = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"--trajectory-file {path}: {exc}") from exc
    if "kind" not in spec:
        raise ValueError(f"--trajectory-file {path}: no `kind` (sine, cubic, hold, sequence, joint_multisine)")
    return spec


def simulate_lifted(robot: object, spec_robot: str, samples: int, seed: int, effects: dict[str, float],
                    trajectory_file: str | None = None) -> dict[str, np.ndarray]:
    """``samples`` rows of the lifted leg following the lifted identification trajectory (or a
    ``joint_multisine`` file); the trajectory repeats when the file is shorter."""
    import grf_rs

    from grf_train.closeloop.experiments import lifted_sweep, sample_joint_multisine
    from grf_train.closeloop.robot import load_params

    dt = robot.control_period  # type: ignore[attr-defined]
    if trajectory_file:
        spec = read_trajectory_file(trajectory_file)
        if spec.get("kind") != "joint_multisine":
            raise ValueError(f"--trajectory-file {trajectory_file}: kind {spec.get('kind')!r}, expected 'joint_multisine'")
        spec = dict(spec, duration=samples * dt)
    else:
        spec = lifted_sweep(load_params(spec_robot), samples * dt, seed)
    q1, q2 = sample_joint_multisine(spec, dt)
    cols = grf_rs.simulate_lifted(robot, q1, q2, seed=seed, effects=effects)
    return {k: np.asarray(v, float) for k, v in cols.items()}


def run(args: argparse.Namespace) -> int:
    """Simulate, write ``--out``, print a one-line summary."""
    import grf_rs

    if args.samples <= 0:
        raise ValueError(f"--samples {args.samples}: must be positive")
    if args.seed < 0:
        raise ValueError(f"--seed {args.seed}: must be non-negative")
    check_out(args.out, args.overwrite)  # before the work, not after it
    effects = parse_effects(args.effect)
    robot = grf_rs.Robot.load(args.robot)
    start = time.perf_counter()
    written = False
    if args.trajectory_file and not args.lifted:
        spec = read_trajectory_file(args.trajectory_file)
        if spec.get("kind") == "joint_multisine":
            raise ValueError(f"--trajectory-file {args.trajectory_file}: a joint-space trajectory; it needs --lifted")
        cols = {k: np.asarray(v, float) for k, v in
                grf_rs.simulate(robot, [spec], args.samples, args.seed, effects=effects).items()}
    elif args.lifted:
        cols = simulate_lifted(robot, args.robot, args.samples, args.seed, effects, args.trajectory_file)
    else:
        # The simulator writes the log itself (no copy of the columns through numpy); the
        # time below then includes the write.
        cols = simulate_columns(robot, args.trajectory, args.samples, args.seed, effects,
                                progress=not args.no_progress, joint_margin=args.joint_margin,
                                out=args.out, overwrite=args.overwrite)
        written = True
    sim_s = time.perf_counter() - start
    if not written:
        grf_rs.write_log(args.out, cols, overwrite=args.overwrite)
    total_s = time.perf_counter() - start
    grf = cols["grf"]
    run_ids = cols["run"]
    # A run's rows are contiguous: the distinct ids are among those that start a block.
    starts = np.concatenate([[True], run_ids[1:] != run_ids[:-1]])
    summary = {
        "out": args.out,
        "rows": int(grf.size),
        "runs": int(np.unique(run_ids[starts]).size),
        "grf_min": float(grf.min()),
        "grf_max": float(grf.max()),
        "grf_mean": float(grf.mean()),
        "flight_fraction": float(1.0 - cols["contact"].mean()),
        "simulate_s": round(sim_s, 3),
        "total_s": round(total_s, 3),
        "robot": args.robot,
        "trajectory": "lifted" if args.lifted else args.trajectory,
        "seed": args.seed,
        "effects": effects,
        "joint_margin": args.joint_margin,
        **stop_summary(cols, args.robot),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {args.out}: {summary['rows']} rows, {summary['runs']} runs, "
              f"GRF {summary['grf_min']:.2f}..{summary['grf_max']:.2f} N "
              f"(mean {summary['grf_mean']:.2f} N, flight {100 * summary['flight_fraction']:.1f} %), "
              f"simulated in {sim_s:.2f} s, total {total_s:.2f} s")
        if summary["runs_at_stop"]:
            print(stop_note(summary))
    return 0


def check_out(out: str, overwrite: bool) -> None:
    """Refuse an ``--out`` that the log writer would refuse after the work: an unknown
    extension, an existing file without ``overwrite``, a directory in its place, or a folder
    that cannot be made or written to (created when missing)."""
    path = Path(out)
    if path.suffix.lower() not in OUT_FORMATS:
        raise ValueError(f"--out {out}: unknown log format {path.suffix or '(no extension)'!r}; "
                         f"use {' or '.join(OUT_FORMATS)}")
    if path.is_dir():
        raise IsADirectoryError(f"--out {out} is a directory")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{out} exists (use --overwrite to replace it)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"--out {out}: cannot make the folder {path.parent} ({exc.strerror or exc})") from exc
    # A file made and removed there, as the writer's temporary file will be (a permission
    # check alone would pass for root on a read-only file system).
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=path.parent)
    except OSError as exc:
        raise PermissionError(f"--out {out}: cannot write to the folder {path.parent} "
                              f"({exc.strerror or exc})") from exc
    os.close(fd)
    os.unlink(probe)


def stop_summary(cols: dict[str, np.ndarray], robot_spec: str) -> dict:
    """The rows and runs where a joint reaches its stop (``rows.at_stops``): ``stop_rows``
    (count) and ``runs_at_stop`` (run ids)."""
    from grf_train.rows import at_stops

    at = at_stops(cols, robot_spec)
    return {"stop_rows": int(at.sum()),
            "runs_at_stop": [int(r) for r in np.unique(cols["run"][at])]}


def stop_note(summary: dict) -> str:
    """One line telling the user that some rows carry a force no torque-based estimator sees."""
    from grf_train.rows import STOP_MARGIN_RAD

    runs = summary["runs_at_stop"]
    shown = ", ".join(map(str, runs[:8])) + (", ..." if len(runs) > 8 else "")
    return (f"note: {len(runs)} of {summary['runs']} runs reach a joint stop (runs {shown}; "
            f"{summary['stop_rows']} rows within {STOP_MARGIN_RAD} rad of a limit): the stop's "
            "reaction torque is in no motor torque, so no torque-based estimator sees the GRF "
            "there; evaluate --robot scores those rows apart; --joint-margin plans the motions "
            "farther from the stops")
