"""One module per grf-train subcommand (see grf_train.cli), and the option parsers they share."""

from __future__ import annotations

import argparse
import math


def force_or_none(text: str) -> float | None:
    """An option's value: a finite force in N, or ``none`` (for options that can be switched off,
    e.g. ``--output-min``, ``--stance-min``)."""
    if text.strip().lower() == "none":
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a force in N or none") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite force in N or none")
    return v
