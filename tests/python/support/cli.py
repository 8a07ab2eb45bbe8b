"""``grf-train`` run inside the test process: the same ``grf_train.cli.main`` the console script
calls, with stdout, stderr and warnings captured, and none of a fresh interpreter's seconds of
importing torch. Tests that check the console entry point itself keep a subprocess."""

from __future__ import annotations

import contextlib
import io
import warnings
from dataclasses import dataclass


@dataclass
class Ran:
    """What a finished command left: its exit status and the text it wrote."""

    returncode: int
    stdout: str
    stderr: str


def grf_train(*argv: str) -> Ran:
    """Run ``grf-train ARGV...`` in this process. Warnings raised during the run are appended to
    ``stderr`` as the interpreter would print them; an exception that escapes the command's own
    error handling propagates (it would be a traceback on the command line)."""
    from grf_train import cli

    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = cli.main(list(argv))
            except SystemExit as exc:  # argparse's usage errors and --help
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    shown = "".join(f"{w.filename}:{w.lineno}: {w.category.__name__}: {w.message}\n" for w in caught)
    return Ran(code, out.getvalue(), err.getvalue() + shown)
