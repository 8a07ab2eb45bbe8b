"""Watched logs: the stage-1 network scored on extra measured logs after every epoch.

``train-stage1 --watch cubic.csv`` answers "how long does training take to reach the target on
these motions": after each epoch the network (with its prior and output floor, as exported) is
scored on every row of each watched log that has a full feature history, and the first epoch
whose RMSE is below ``--watch-target`` is reported with its training time. The time excludes the
watch's own scoring; the ``--max-seconds`` budget does not (it is wall time).
"""

from __future__ import annotations

import math
import time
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
        self._t0 = time.perf_counter()
        self._own = 0.0  # seconds spent scoring, left out of the reported training time

    def start(self) -> None:
        """Mark the start of training (the reported times count from here)."""
        self._t0, self._own = time.perf_counter(), 0.0

    def __call__(self, epoch: int, model: MLP) -> None:
        """Score ``model`` on every watched log (``fit``'s ``on_epoch`` hook)."""
        t = time.perf_counter()
        rec: dict = {"epoch": epoch, "seconds": t - self._t0 - self._own}
        for name, (x, base, y) in self.logs.items():
            p = predict(model, x) + base
            if self.floor is not None:
                p = np.where(p < self.floor, self.floor, p)
            rec[name] = float(np.sqrt(np.mean((p - y) ** 2)))
        self.epochs.append(rec)
        self._own += time.perf_counter() - t

    def summary(self) -> dict:
        """Per log: rows, the last and best RMSE (N), and the first epoch (and training seconds)
        below the target, or None where it was not reached."""
        out: dict = {"target_rmse": self.target, "logs": {}}
        for name, (x, _, _) in self.logs.items():
            series = [(r["epoch"], r["seconds"], r[name]) for r in self.epochs]
            hit = next((s for s in series if s[2] < self.target), None)
            out["logs"][name] = {
                "rows": int(len(x)),
                "last_rmse": series[-1][2] if series else None,
                "best_rmse": min(s[2] for s in series) if series else None,
                "first_epoch_below": hit[0] if hit else None,
                "seconds_to_target": hit[1] if hit else None,
            }
        out["epochs"] = self.epochs
        return out
