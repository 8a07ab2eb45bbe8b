"""The ``grf-train`` command: one subcommand per module, each with ``--help`` and ``--json``.

A subcommand module exposes ``NAME`` (the subcommand), ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Modules are imported lazily so that
``grf-train --help`` stays fast and one broken optional dependency cannot break the others.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import json
import sys
import time

#: Exit status of an interrupted command (128 + SIGINT, as a shell reports it).
INTERRUPTED = 130

# subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("grf_train.commands.simulate", "simulate the leg and write a measured log"),
    "train-stage1": ("grf_train.commands.train_stage1", "train the stage-1 GRF network on simulated logs"),
    "train-bridge": ("grf_train.commands.train_bridge", "train the Sim2Real bridge on measured data"),
    "export": ("grf_train.commands.export", "write a model as safetensors for the Rust runtime"),
    "evaluate": ("grf_train.commands.evaluate", "score a model on a log: RMSE, R^2, plot"),
    "sweep": ("grf_train.commands.sweep", "regenerate the paper's Table 4 / Table 5 sweeps"),
    "compare": ("grf_train.commands.compare", "Table 6: learned estimators against SMO and momentum observer"),
    "close-loop": ("grf_train.commands.close_loop", "trace the sim-to-real residual to missing physics"),
}


def version_text(prog: str = "grf-train") -> str:
    """``grf-train 0.1.0`` (the package version, as ``--version`` prints it)."""
    from grf_train import __version__

    return f"{prog} {__version__}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="grf-train",
        description="Sensorless GRF estimation: simulate, train, export, evaluate, close the loop.",
    )
    parser.add_argument("--version", action="version", version=version_text())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-V", "--version"):
        print(version_text())
        return 0
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        parser = build_parser()
        if argv and argv[0] not in ("-h", "--help"):
            parser.print_usage(sys.stderr)
            print(f"grf-train: unknown command {argv[0]!r}", file=sys.stderr)
            return 2
        parser.print_help()
        return 0
    name, rest = argv[0], argv[1:]
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"grf-train {name}", description=module.HELP)
    parser.add_argument("--version", action="version", version=version_text())
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        # On a terminal a progress bar may hold the line: start a new one. Outputs are written
        # atomically, so what the command had not finished writing is simply absent.
        lead = "\n" if sys.stderr.isatty() else ""
        print(f"{lead}grf-train {name}: interrupted", file=sys.stderr)
        return INTERRUPTED
    except (ValueError, OSError) as exc:
        print(f"grf-train {name}: error: {exc}", file=sys.stderr)
        return 1


def call(argv: list[str]) -> tuple[dict, str]:
    """Run one subcommand in-process with its standard output captured, for pipelines.

    Returns its last JSON line parsed (``{}`` when it printed none) with ``"_seconds"`` added,
    and the captured text. An interrupted command raises ``KeyboardInterrupt``; a failed one
    prints what it wrote and raises ``RuntimeError``.
    """
    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf):
        rc = main(argv)
    if rc == INTERRUPTED:
        raise KeyboardInterrupt
    if rc != 0:
        print(buf.getvalue())
        raise RuntimeError(f"grf-train {' '.join(argv)} failed with exit code {rc}")
    lines = [ln for ln in buf.getvalue().splitlines() if ln.startswith("{")]
    out = json.loads(lines[-1]) if lines else {}
    out["_seconds"] = time.perf_counter() - t0
    return out, buf.getvalue()


if __name__ == "__main__":
    sys.exit(main())
