"""Reading the datasets the pipeline trains on, and building the network inputs.

Three file kinds are understood:

* the project's measured logs (``leg-log``: header ``t,q1,q2,dq1,dq2,tau1,tau2,grf`` plus
  optional columns such as ``run``; ``.csv`` or ``.npz``),
* the authors' RaiSim stage-1 CSV (headerless, 15 columns: the 14 stage-1 features then GRF),
* the paper's Sim2Real CSV (headerless, 2 columns: stage-1 estimate, load-cell GRF).

Every reader checks what it reads and raises :class:`DataError` (a ``ValueError``) naming the
file, the 1-based data row and the column at fault. Units: s, rad, rad/s, N m, N.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

LOG_COLUMNS: tuple[str, ...] = ("t", "q1", "q2", "dq1", "dq2", "tau1", "tau2", "grf")
"""Required measured-log columns, in this order."""

STAGE1_SIGNALS: tuple[str, ...] = ("q1", "q2", "dq1", "dq2")
STAGE1_LAGS_MS: tuple[int, ...] = (0, 20, 40)
STAGE1_TORQUES: tuple[str, ...] = ("tau1", "tau2")
PERIOD_MS = 1


class DataError(ValueError):
    """A dataset that cannot be used, with the file, row (1-based data row) and column."""

    def __init__(self, path: str | Path, message: str, row: int | None = None,
                 column: str | int | None = None) -> None:
        where = [str(path)]
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column {column}")
        super().__init__(f"{': '.join([', '.join(where), message])}")
        self.path = str(path)
        self.row = row
        self.column = column


@dataclass
class Table:
    """A parsed numeric CSV: column names (or ``None`` when headerless) and a float64 array."""

    path: str
    names: list[str] | None
    values: np.ndarray

    def column(self, name: str) -> np.ndarray:
        """One column by name (only for files with a header)."""
        if self.names is None or name not in self.names:
            raise DataError(self.path, f"missing column {name!r}", column=name)
        return self.values[:, self.names.index(name)]


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def read_csv(path: str | Path, expected_columns: int | None = None,
             allow_nan: bool = False) -> Table:
    """Read a numeric CSV with or without a header row.

    A header is detected when the first line has any non-numeric cell. Every data row must have
    the same number of cells as the first one (or ``expected_columns``), every cell must parse as
    a finite float (unless ``allow_nan``). Errors name the file, the 1-based data row and the
    column (by name when the file has a header, else 1-based index).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except UnicodeDecodeError as exc:
        raise DataError(path, f"not a text CSV file ({exc.reason})") from exc
    lines = text.splitlines()
    # tolerate trailing blank lines only
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise DataError(path, "empty file: no header and no data rows")
    reader = csv.reader(lines)
    first = next(reader)
    first = [c.strip() for c in first]
    names: list[str] | None = None
    if not all(_is_number(c) for c in first):
        names = first
        data_start = 1
    else:
        data_start = 0
    width = len(first)
    if expected_columns is not None and width != expected_columns:
        kind = "header" if names is not None else "row 1"
        raise DataError(path, f"{kind} has {width} columns, expected {expected_columns}",
                        row=None if names is not None else 1)
    n_rows = len(lines) - data_start
    if n_rows <= 0:
        raise DataError(path, "no data rows after the header")

    def col_name(j: int) -> str:
        if names is not None and j < len(names):
            return repr(names[j])
        return str(j + 1)

    # fast path: numpy parses the whole block; on failure, scan for the exact place
    values: np.ndarray | None = None
    try:
        values = np.loadtxt(lines[data_start:], delimiter=",", dtype=np.float64, ndmin=2)
        if values.shape[1] != width:
            values = None
    except ValueError:
        values = None
    if values is None:
        rows = csv.reader(lines[data_start:])
        out = np.empty((n_rows, width), dtype=np.float64)
        for i, cells in enumerate(rows):
            if len(cells) != width:
                raise DataError(path, f"has {len(cells)} columns, expected {width}", row=i + 1)
            for j, cell in enumerate(cells):
                try:
                    out[i, j] = float(cell)
                except ValueError:
                    raise DataError(path, f"non-numeric cell {cell.strip()!r}", row=i + 1,
                                    column=col_name(j)) from None
        values = out
    if not allow_nan:
        bad = ~np.isfinite(values)
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise DataError(path, f"non-finite value {float(values[i, j])}", row=i + 1,
                            column=col_name(j))
    return Table(str(path), names, values)


class LogError(DataError):
    """A measured log the Rust reader (``leg-log``) refused; its message names the file, row and
    column already."""

    def __init__(self, path: str | Path, text: str) -> None:
        ValueError.__init__(self, text)
        self.path, self.row, self.column = str(path), None, None


def read_log(path: str | Path, period: float | None = PERIOD_MS / 1000.0) -> dict[str, np.ndarray]:
    """Read a measured log (``.csv`` or ``.npz``) into columns, through the one reader Rust and
    Python share (``grf_rs.read_log``, crate ``leg-log``): the required columns present and
    finite, optional ones finite or NaN (an empty CSV cell is NaN), and ``t`` stepping by
    ``period`` (s; the robot's control period, ``None``: not checked). pandas' ``to_csv`` with
    its index, quoted headers and a BOM are read; a bad file raises :class:`LogError`."""
    import grf_rs

    path = Path(path)
    if not path.exists():
        raise DataError(path, "no such file")
    try:
        cols = grf_rs.read_log(str(path), period=period)
    except OSError as exc:
        raise LogError(path, str(exc)) from None
    except ValueError as exc:
        text = str(exc)
        names = _header_names(path)
        if names is not None and len(names) == 2 and "missing required column" in text:
            text += "; a two-column estimate log is headed stage1,grf or estimate,grf"
        raise LogError(path, text) from None
    return {k: np.asarray(v, dtype=np.float64) for k, v in cols.items()}


def _header_names(path: Path) -> list[str] | None:
    if path.suffix != ".csv":
        return None
    with path.open(errors="replace") as f:
        first = f.readline()
    return [c.strip() for c in next(csv.reader([first]), [])] if first.strip() else None


def detect_kind(path: str | Path) -> str:
    """``"log"`` (measured log), ``"raisim"`` (15 columns) or ``"sim2real"`` (2 columns)."""
    path = Path(path)
    if path.suffix == ".npz":
        return "log"
    if not path.exists():
        raise DataError(path, "no such file")
    with path.open(errors="replace") as f:
        first = f.readline().strip()
    if not first:
        raise DataError(path, "empty file: no header and no data rows")
    cells = [c.strip() for c in first.split(",")]
    if not all(_is_number(c) for c in cells):
        return "sim2real" if sim2real_header(cells) else "log"
    if len(cells) == 15:
        return "raisim"
    if len(cells) == 2:
        return "sim2real"
    raise DataError(path, f"headerless CSV with {len(cells)} columns: expected 15 (RaiSim "
                    "stage-1 set) or 2 (Sim2Real set), or a measured log with a header", row=1)


def read_raisim(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The authors' RaiSim CSV: ``(features [n, 14], grf [n])``."""
    t = read_csv(path, expected_columns=15)
    if t.names is not None:
        raise DataError(path, "expected a headerless 15-column RaiSim CSV", row=None)
    return t.values[:, :14].copy(), t.values[:, 14].copy()


#: Header names of a two-column estimate log (the close-the-loop convention): the stage-1
#: estimate under one of these, the measured force under ``grf``.
STAGE1_NAMES: tuple[str, ...] = ("stage1", "estimate")


def sim2real_header(names: list[str]) -> bool:
    """True for the header of a two-column estimate log: ``stage1,grf`` or ``estimate,grf``
    (either order)."""
    return len(names) == 2 and "grf" in names and any(n in names for n in STAGE1_NAMES)


def read_sim2real(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``(stage-1 estimate [n], measured grf [n])`` in N from the paper's headerless Sim2Real
    CSV (estimate first) or a two-column CSV with the header ``stage1,grf`` or ``estimate,grf``
    (columns by name)."""
    t = read_csv(path, expected_columns=2)
    if t.names is None:
        return t.values[:, 0].copy(), t.values[:, 1].copy()
    if not sim2real_header(t.names):
        raise DataError(path, f"a two-column CSV with a header needs the columns stage1 (or "
                        f"estimate) and grf; the header is {','.join(t.names)}")
    est = next(i for i, n in enumerate(t.names) if n in STAGE1_NAMES)
    return t.values[:, est].copy(), t.values[:, t.names.index("grf")].copy()


def run_ids(cols: dict[str, np.ndarray]) -> np.ndarray:
    """Run id per row: the ``run`` column when present, else all zeros."""
    n = len(cols["t"])
    if "run" in cols:
        return np.asarray(np.round(cols["run"]), dtype=np.int64)
    return np.zeros(n, dtype=np.int64)


def run_segments(runs: np.ndarray) -> list[tuple[int, int]]:
    """Contiguous ``(start, stop)`` row ranges with the same run id."""
    if len(runs) == 0:
        return []
    cuts = np.flatnonzero(np.diff(runs) != 0) + 1
    starts = np.concatenate([[0], cuts])
    stops = np.concatenate([cuts, [len(runs)]])
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


def stage1_history() -> int:
    """Rows of history stage 1 needs before its first complete feature row."""
    return max(STAGE1_LAGS_MS) // PERIOD_MS


def stage1_features(cols: dict[str, np.ndarray], path: str | Path = "<log>"
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stage-1 features as in ``docs/weights-format.md``, never crossing run boundaries.

    Returns ``(x [m, 14] float64, grf [m], row_index [m])`` where ``row_index`` gives the source
    row of each feature row (rows without full 40 ms history in their run are skipped).
    """
    runs = run_ids(cols)
    h = stage1_history()
    xs, ys, idx = [], [], []
    for a, b in run_segments(runs):
        if b - a <= h:
            continue
        rows = np.arange(a + h, b)
        feats = []
        for s in STAGE1_SIGNALS:
            v = cols[s]
            for lag in STAGE1_LAGS_MS:
                feats.append(v[rows - lag // PERIOD_MS])
        for s in STAGE1_TORQUES:
            feats.append(cols[s][rows])
        xs.append(np.stack(feats, axis=1))
        ys.append(cols["grf"][rows])
        idx.append(rows)
    if not xs:
        raise DataError(path, f"too few rows for the stage-1 history: every run needs more "
                        f"than {h} rows ({h} ms of history)", row=len(runs))
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(idx)


def bridge_windows(series: np.ndarray, count: int, interval: int) -> np.ndarray:
    """Windows of ``count`` samples spaced ``interval`` rows, oldest first, one per row t >= span.

    Row ``k`` of the result is ``series[t-(count-1)*interval : t+1 : interval]`` with
    ``t = k + (count-1)*interval``.
    """
    span = (count - 1) * interval
    n = len(series) - span
    if n <= 0:
        return np.empty((0, count), dtype=series.dtype)
    offsets = np.arange(count) * interval
    return series[np.arange(n)[:, None] + offsets[None, :]]


def check_history(path: str | Path, n_rows: int, count: int, interval: int) -> None:
    """Raise when ``n_rows`` cannot fill one bridge window."""
    span = (count - 1) * interval
    if n_rows <= span:
        raise DataError(path, f"too few rows for the bridge history: {n_rows} rows, need more "
                        f"than {span} ({count} samples x {interval} ms)", row=n_rows)


def rest_cut(series: np.ndarray, near: int, window: int = 300, tol: float = 0.3) -> int:
    """A row near ``near`` inside a rest period (rolling std of ``series`` below ``tol`` N).

    Used to cut contiguous splits where the leg stands still, so no motion is split in two.
    Falls back to ``near`` when no rest is found within 10 s.
    """
    n = len(series)
    if n < 2 * window:
        return near
    c = np.concatenate([[0.0], np.cumsum(series)])
    c2 = np.concatenate([[0.0], np.cumsum(series * series)])
    m = (c[window:] - c[:-window]) / window
    var = (c2[window:] - c2[:-window]) / window - m * m
    quiet = np.sqrt(np.maximum(var, 0.0)) < tol
    best, best_d = near, math.inf
    lo, hi = max(0, near - 10_000), min(len(quiet), near + 10_000)
    # centre of each quiet run
    k = lo
    while k < hi:
        if quiet[k]:
            j = k
            while j < hi and quiet[j]:
                j += 1
            centre = (k + j) // 2 + window // 2
            if j - k > window and abs(centre - near) < best_d:
                best, best_d = centre, abs(centre - near)
            k = j
        else:
            k += 1
    return int(best)
