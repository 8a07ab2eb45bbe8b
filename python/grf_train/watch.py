"""Watched logs: the stage-1 network scored on extra measured logs after every epoch.

``train-stage1 --watch cubic.csv`` answers "how long does training take to reach the target on
these motions": after each epoch the network (with its prior and output floor, as exported) is
scored on every row of each watched log that has a full feature history, and the first epoch
whose RMSE is below ``--watch-target`` is reported with its training time, as is the epoch from
which it stays below. Times are the training history's (wall time from the first epoch's start),
which includes the watch's own scoring (a few milliseconds per epoch for a 12,000-row log).

``train-stage1`` also watches its own held-out runs' *collector rows* (the rows the authors'
RaiSim data collector keeps, ``rows.collector_rows``) whenever the held-out runs have any,
so every run reports when the network first met the target on the kind of rows the paper's
validation figure is measured on (:meth:`Watch.add`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from grf_train.data import read_log, stage1_features
from grf_train.models import MLP
from grf_train.training import predict


class Watch:
    """Per-epoch RMSE of the network on watched logs (N), and when each first met the target.

    ``base`` maps feature rows to the prior's share of the estimate (zeros without a prior);
    ``floor`` is the exported output floor (N, or None).
    """

    def __init__(self, paths: list[str], base: Callable[[np.ndarray], np.ndarray],
                 floor: float | None, target: float) -> None:
        if not (math.isfinite(target) and target > 0):
            raise ValueError(f"--watch-target {target}: expected a positive RMSE in N")
        self.target, self.floor = target, floor
        self.logs: dict[str, tuple[torch.Tensor, np.ndarray, np.ndarray]] = {}
        for p in paths:
            x, y, _ = stage1_features(read_log(p), p)
            name = Path(p).stem
            if name in self.logs:
                raise ValueError(f"--watch {p}: two watched logs are named {name!r}")
            self.logs[name] = (torch.tensor(x, dtype=torch.float32), base(x), y)
        self.epochs: list[dict] = []

    def add(self, name: str, x: np.ndarray, base: np.ndarray, y: np.ndarray) -> None:
        """Watch rows already in memory: features ``x`` [n, 14], the prior's share ``base`` and
        the measured GRF ``y`` [n] (N)."""
        if name in self.logs:
            raise ValueError(f"two watched sets are named {name!r}")
        if not len(x) == len(base) == len(y):
            raise ValueError(f"watched set {name!r}: {len(x)} feature rows, {len(base)} prior "
                             f"values and {len(y)} targets")
        self.logs[name] = (torch.tensor(x, dtype=torch.float32), base, y)

    def __call__(self, epoch: int, model: MLP) -> None:
        """Score ``model`` on every watched log (``fit``'s ``on_epoch`` hook)."""
        rec: dict = {"epoch": epoch}
        for name, (x, base, y) in self.logs.items():
            p = predict(model, x) + base
            if self.floor is not None:
                p = np.where(p < self.floor, self.floor, p)
            rec[name] = float(np.sqrt(np.mean((p - y) ** 2)))
        self.epochs.append(rec)

    def summary(self, history: list[dict]) -> dict:
        """Per log: rows, the last and best RMSE (N), the first epoch below the target and the
        first from which every later one stays below, each with its training seconds (from
        ``history``, ``fit``'s per-epoch records), None where not reached."""
        secs = {r["epoch"]: r["seconds"] for r in history}
        for r in self.epochs:
            r["seconds"] = secs.get(r["epoch"])
        out: dict = {"target_rmse": self.target, "logs": {}}
        for name, (x, _, _) in self.logs.items():
            series = [(r["epoch"], r["seconds"], r[name]) for r in self.epochs]
            hit = next((s for s in series if s[2] < self.target), None)
            above = [k for k, s in enumerate(series) if not s[2] < self.target]  # NaN: above
            k_stay = above[-1] + 1 if above else 0
            stay = series[k_stay] if k_stay < len(series) else None
            out["logs"][name] = {
                "rows": int(len(x)),
                "last_rmse": series[-1][2] if series else None,
                "best_rmse": min(s[2] for s in series) if series else None,
                "first_epoch_below": hit[0] if hit else None,
                "seconds_to_target": hit[1] if hit else None,
                "stays_below_from_epoch": stay[0] if stay else None,
                "seconds_to_stay_below": stay[1] if stay else None,
            }
        out["epochs"] = self.epochs
        return out
