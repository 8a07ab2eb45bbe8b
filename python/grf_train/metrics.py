"""Error figures of an estimate against a measured GRF (all in N, N^2)."""

from __future__ import annotations

import math

import numpy as np


def scores(estimate: np.ndarray, measured: np.ndarray) -> dict[str, float | int]:
    """RMSE (N), MSE (N^2), R^2, max absolute error (N), bias (N) and n over finite pairs.

    R^2 is ``1 - SSE / SST`` with SST about the mean of ``measured`` (NaN when ``measured`` is
    constant).
    """
    e = np.asarray(estimate, dtype=np.float64)
    m = np.asarray(measured, dtype=np.float64)
    if e.shape != m.shape:
        raise ValueError(f"estimate shape {e.shape} differs from measured shape {m.shape}")
    ok = np.isfinite(e) & np.isfinite(m)
    e, m = e[ok], m[ok]
    n = int(len(e))
    if n == 0:
        nan = float("nan")
        return {"rmse": nan, "mse": nan, "r2": nan, "max_error": nan, "bias": nan, "n": 0}
    err = e - m
    mse = float(np.mean(err * err))
    sst = float(np.sum((m - m.mean()) ** 2))
    r2 = 1.0 - float(np.sum(err * err)) / sst if sst > 0 else float("nan")
    return {"rmse": math.sqrt(mse), "mse": mse, "r2": r2,
            "max_error": float(np.max(np.abs(err))), "bias": float(np.mean(err)), "n": n}


def fmt(s: dict[str, float | int]) -> str:
    """One-line summary of :func:`scores`."""
    return (f"RMSE {s['rmse']:.4g} N, MSE {s['mse']:.4g} N^2, R^2 {s['r2']:.4f}, "
            f"max {s['max_error']:.4g} N, n {s['n']}")


def by_run(estimate: np.ndarray, measured: np.ndarray, runs: np.ndarray,
           flags: dict[str, np.ndarray] | None = None) -> list[dict]:
    """Where a set's squared error lives, run by run, worst first.

    ``runs`` holds a run id per row. Each entry: ``run``, ``rows``, ``rmse`` (N), ``share`` (of
    the whole set's squared error, 0..1) and, for each row mask in ``flags`` (e.g. ``stop``:
    rows at a joint stop), ``{name}_rows`` and ``{name}_share`` (of the run's squared error).
    Non-finite pairs are left out, as in :func:`scores`.
    """
    e = np.asarray(estimate, dtype=np.float64)
    m = np.asarray(measured, dtype=np.float64)
    r = np.asarray(runs)
    if not e.shape == m.shape == r.shape:
        raise ValueError(f"estimate {e.shape}, measured {m.shape} and runs {r.shape} differ")
    flags = flags or {}
    ok = np.isfinite(e) & np.isfinite(m)
    err2 = np.where(ok, (e - m) ** 2, 0.0)
    total = float(err2.sum())
    out = []
    for run in np.unique(r):
        sel = (r == run) & ok
        n = int(sel.sum())
        if n == 0:
            continue
        s = float(err2[sel].sum())
        entry: dict = {"run": run.item(), "rows": n, "rmse": math.sqrt(s / n),
                       "share": s / total if total > 0 else 0.0}
        for name, mask in flags.items():
            f = sel & np.asarray(mask, dtype=bool)
            entry[f"{name}_rows"] = int(f.sum())
            entry[f"{name}_share"] = float(err2[f].sum()) / s if s > 0 else 0.0
        out.append(entry)
    return sorted(out, key=lambda d: -d["share"])
