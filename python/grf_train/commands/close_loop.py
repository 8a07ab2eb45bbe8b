"""``grf-train close-loop``: trace the sim-to-real residual of a measured log to missing physics.

Writes ``DIR/report.json``, ``DIR/report.md``, plots and (joint-state logs) the updated robot
``DIR/robot.toml``. See ``grf_train.closeloop`` for the report's fields and docs/close-loop.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

NAME = "close-loop"
HELP = "trace the sim-to-real residual to missing physics, update the model, report before/after"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line options."""
    parser.add_argument("--measured", required=True, action="append",
                        help="measured log: CSV (t,q1,q2,dq1,dq2,tau1,tau2,grf, or 2 columns estimate,grf), .npz or "
                             "driver .mcap; repeat for several joint-state logs of one robot (e.g. a stance log and a "
                             "lifted one): each log's rows enter every view that applies")
    parser.add_argument("--robot", default="default", help="current model: default | seed | authors | robot TOML (default: default)")
    parser.add_argument("--out", required=True, help="output directory (report.json, report.md, plots, robot.toml)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    parser.add_argument("--fit-fraction", type=float, default=2.0 / 3.0, help="leading fraction of the log used for fitting; the rest is held out (default 0.667)")
    parser.add_argument("--bootstrap", type=int, default=200, help="block-bootstrap resamples for uncertainties (default 200)")
    parser.add_argument("--stage1", help="stage-1 weights trained on the current model's simulation (third view; stage-1 and two-stage errors)")
    parser.add_argument("--stage1-after", help="stage-1 weights trained on the updated model's simulation (after)")
    parser.add_argument("--retrain", action="store_true", help="re-train stage 1 (quick profile) on the current and the updated model's simulation")
    parser.add_argument("--retrain-seconds", type=float, default=0.0, metavar="S",
                        help="wall budget of each --retrain training in seconds (default 0: the quick profile's)")
    parser.add_argument("--no-resim", action="store_true", help="skip re-simulating the held-out motion with the reference simulator")
    parser.add_argument("--no-bridge", action="store_true", help="estimate logs: skip training the bridge networks")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """Run close-the-loop; returns the exit code."""
    from grf_train.closeloop import report as rep
    from grf_train.closeloop.logio import kind_of, read_measured, sample_period

    t0 = time.perf_counter()
    if not 0.2 <= args.fit_fraction <= 0.9:
        raise ValueError("--fit-fraction must be in [0.2, 0.9]")
    if args.bootstrap < 2:
        raise ValueError(f"--bootstrap {args.bootstrap}: at least 2 resamples (the parameters' "
                         "uncertainties are their spread)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    paths = list(args.measured)
    logs = [read_measured(m) for m in paths]
    kinds = [kind_of(c) for c in logs]
    dts = [sample_period(c) for c in logs]
    if len(logs) > 1 and any(k != "joint" for k in kinds):
        bad = next(m for m, k in zip(paths, kinds, strict=True) if k != "joint")
        raise ValueError(f"{bad}: an estimate log; several --measured logs must all be joint-state logs")
    if any(abs(d - dts[0]) > 1e-3 * dts[0] for d in dts):
        raise ValueError("the logs have different sample periods: " + ", ".join(f"{m} {d * 1e3:.3g} ms" for m, d in zip(paths, dts, strict=True)))
    cols, kind, dt = logs[0], kinds[0], dts[0]
    if kind == "joint":
        from grf_train.closeloop.pipeline import Options, run_joint

        opts = Options(
            robot=args.robot,
            fit_fraction=args.fit_fraction,
            bootstrap=args.bootstrap,
            resim=not args.no_resim,
            stage1=args.stage1,
            stage1_after=args.stage1_after,
            log_path=str(paths[0]),
            log_names=[str(m) for m in paths],
            progress=not args.quiet and sys.stderr.isatty(),
        )
        if args.retrain:
            from grf_train.closeloop.retrain import retrain_pair

            opts.retrain = lambda robot_path: retrain_pair(args.robot, robot_path, out,
                                                          seconds=args.retrain_seconds)
        report = run_joint(logs if len(logs) > 1 else cols, dt, out, opts)
    else:
        from grf_train.closeloop.signal_level import run_estimate

        report = run_estimate(cols, dt, out, fit_fraction=args.fit_fraction, bootstrap=args.bootstrap,
                              bridges=not args.no_bridge, progress=not args.quiet and sys.stderr.isatty())
    report["measured"] = str(paths[0]) if len(paths) == 1 else [str(m) for m in paths]
    report["timing"]["command_s"] = time.perf_counter() - t0
    clean = rep.write(out, report)
    if args.json:
        json.dump(clean, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"decision: {clean['decision']}")
        print(rep.table(clean))
        print(f"unexplained: {clean['unexplained']}")
        print(f"wrote {out / 'report.json'}, {out / 'report.md'}")
    return 0
