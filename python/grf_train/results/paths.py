"""Where the results pipeline reads and writes: the repository, the shared reference data."""

from __future__ import annotations

from pathlib import Path

#: The repository root.
ROOT = Path(__file__).resolve().parents[3]
#: The read-only reference data next to the repository (``../shared``).
SHARED = ROOT.parent / "shared"
#: The paper's real robot measurements (the head of the published set).
SIM2REAL = SHARED / "data" / "sim2real" / "sim2real-head.csv"
