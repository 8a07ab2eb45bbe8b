"""grf_rs array arguments take float32/float64 arrays, lists and CPU tensors alike; every
command answers ``--version``."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from grf_train import __version__, weights

grf_rs = pytest.importorskip("grf_rs")

ROOT = Path(__file__).resolve().parents[2]


def test_array_arguments_accept_every_kind(tmp_path: Path) -> None:
    torch.manual_seed(0)
    path = weights.save_model(tmp_path / "m.safetensors", stage1=weights.Mlp([14, 8, 1]),
                              bridge=weights.Mlp([20, 8, 1]))
    est = grf_rs.Estimator(str(path))
    x = np.random.default_rng(0).normal(size=(40, 14)).astype(np.float32).astype(np.float64)
    want = est.stage1_rows(x)
    for rows in (x.astype(np.float32), x.tolist(), torch.from_numpy(x), torch.from_numpy(x).float()):
        np.testing.assert_array_equal(est.stage1_rows(rows), want)
    y = 40 + np.sin(np.arange(500) * 0.01)
    want = est.bridge_series(y.astype(np.float32).astype(np.float64))
    for series in (y.astype(np.float32), y.astype(np.float32).tolist(), torch.tensor(y, dtype=torch.float32)):
        np.testing.assert_array_equal(est.bridge_series(series), want)
    cols = {k: np.random.default_rng(1).normal(size=100).astype(np.float32)
            for k in ("q1", "q2", "dq1", "dq2", "tau1", "tau2")}
    ref = est.estimate_log({k: v.astype(np.float64) for k, v in cols.items()})["stage1"]
    for conv in (lambda v: v, lambda v: v.tolist(), torch.from_numpy):
        got = est.estimate_log({k: conv(v) for k, v in cols.items()})["stage1"]
        np.testing.assert_array_equal(got, ref)
    table = np.column_stack([cols[k] for k in ("q1", "q2", "dq1", "dq2", "tau1", "tau2")])
    np.testing.assert_array_equal(est.estimate_log(torch.from_numpy(table))["stage1"], ref)
    with pytest.raises((TypeError, ValueError)):
        est.stage1_rows([["a"] * 14])


def _binary(name: str) -> str | None:
    for cand in (ROOT / ".venv" / "bin" / name, ROOT / "target" / "release" / name):
        if cand.exists():
            return str(cand)
    return shutil.which(name)


def test_every_command_answers_version() -> None:
    for args in (["--version"], ["export", "--version"], ["evaluate", "--version"]):
        r = subprocess.run([sys.executable, "-m", "grf_train.cli", *args], capture_output=True,
                           text=True, cwd=ROOT)
        assert r.returncode == 0 and r.stdout.strip() == f"grf-train {__version__}", (args, r)
    for name, sub in (("grf-infer", "bench"), ("leg-driver", "run")):
        exe = _binary(name)
        if exe is None:
            pytest.skip(f"{name} not built (scripts/setup)")
        for args in (["--version"], [sub, "--version"]):
            r = subprocess.run([exe, *args], capture_output=True, text=True)
            assert r.returncode == 0 and r.stdout.startswith(name), (args, r)
