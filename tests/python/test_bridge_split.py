"""train-bridge's contiguous split: the train, validation and test parts (and the windows cut
from them) are disjoint and in time order, so no held-out target is ever trained on."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from grf_train import cli


def two_column_log(path: Path, n: int = 12_000) -> Path:
    """A stage-1 / load-cell series with rests (where the cuts go) between slow pushes."""
    rng = np.random.default_rng(4)
    t = np.arange(n) / 1000.0
    push = np.clip(np.sin(2 * np.pi * 0.4 * t), 0.0, None) ** 2
    stage1 = 30.0 + 15.0 * push + rng.normal(0.0, 0.05, n)
    grf = 0.9 * stage1 + 2.0 + rng.normal(0.0, 0.05, n)
    np.savetxt(path, np.column_stack([stage1, grf]), delimiter=",", fmt="%.6f")
    return path


def test_contiguous_parts_are_disjoint_and_in_time_order(tmp_path: Path) -> None:
    log = two_column_log(tmp_path / "series.csv")
    out = tmp_path / "b"
    rc = cli.main(["train-bridge", "--data", str(log), "--out", str(out), "--epochs", "1",
                   "--ensemble", "1", "--jobs", "1", "--count", "5", "--interval", "10",
                   "--no-random"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    n, cuts, c = m["rows"], m["cuts"], m["contiguous"]
    span = (5 - 1) * 10  # rows of history before a window's target row
    assert 0 <= cuts["train_start"] < cuts["val_start"] <= cuts["test_start"] < n
    # each part's windows (one per target row) fit inside that part alone
    assert 0 < c["train_rows"] <= cuts["val_start"] - cuts["train_start"] - span
    assert 0 < c["test"]["n"] <= n - cuts["test_start"] - span
    val_len = cuts["test_start"] - cuts["val_start"]
    assert c["val_rows"] == max(0, val_len - span)  # the default recipe has no validation part
    # the series is used once: nothing is dropped but each part's first span rows
    parts = 2 + (val_len > 0)
    assert (c["train_rows"] + c["val_rows"] + c["test"]["n"]
            == n - cuts["train_start"] - parts * span)
    # the deployed bridge trains on every part but validation
    assert m["final"]["train_rows"] == c["train_rows"] + c["test"]["n"]
