"""Logs from the data tools people use: pandas' ``to_csv`` (index, empty cells, quoting, BOM)
reads the same as the original through the one reader Rust and Python share; a wrong separator,
a ``t`` off the control period and a zero-byte or corrupt ``.npz`` are refused by name."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from grf_train import weights
from grf_train.data import DataError, read_log
from support.cli import Ran, grf_train

grf_rs = pytest.importorskip("grf_rs")
pd = pytest.importorskip("pandas")

ROOT = Path(__file__).resolve().parents[2]


def columns(n: int = 1500) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    t = np.arange(n) * 1e-3
    cols = {"t": t, "q1": 1.0 + 0.2 * np.sin(9 * t), "q2": -2.1 - 0.4 * np.sin(9 * t),
            "dq1": 1.8 * np.cos(9 * t), "dq2": -3.6 * np.cos(9 * t), "tau1": -0.7 + 0.3 * np.sin(9 * t),
            "tau2": 3.4 + np.sin(9 * t), "grf": 40 + rng.normal(size=n)}
    cols["stage1"] = np.where(np.arange(n) % 3 == 0, np.nan, 40.0)  # optional, with gaps
    return cols


@pytest.fixture()
def model(tmp_path: Path) -> Path:
    torch.manual_seed(3)
    net = weights.Mlp([14, 16, 1])
    net.set_norm(out_mean=[40.0])
    return weights.save_model(tmp_path / "M.safetensors", stage1=net)


def _evaluate(model: Path, data: Path, console: bool = False) -> subprocess.CompletedProcess[str] | Ran:
    """``grf-train evaluate --stage1-only --json``: in this process, or with ``console`` through
    the console entry point in a fresh interpreter."""
    args = ["evaluate", "--model", str(model), "--data", str(data), "--stage1-only", "--json"]
    if not console:
        return grf_train(*args)
    return subprocess.run([sys.executable, "-m", "grf_train.cli", *args], capture_output=True, text=True,
                          cwd=ROOT)


def test_pandas_csv_with_its_index_scores_as_the_original(tmp_path: Path, model: Path) -> None:
    cols = columns()
    original = tmp_path / "log.csv"
    grf_rs.write_log(str(original), cols)
    frame = pd.DataFrame(cols)
    variants = {
        "index.csv": {},
        "quoted.csv": {"quoting": csv.QUOTE_ALL},
        "bom.csv": {"encoding": "utf-8-sig"},
    }
    want = json.loads(_evaluate(model, original, console=True).stdout)["rmse"]
    for name, options in variants.items():
        path = tmp_path / name
        frame.to_csv(path, **options)  # index=True, NaN as empty cells: pandas' defaults
        r = _evaluate(model, path)
        assert r.returncode == 0, (name, r.stderr)
        assert json.loads(r.stdout)["rmse"] == want, name
        back = read_log(path)
        assert list(back) == list(cols), name
        for k in cols:
            np.testing.assert_array_equal(back[k], cols[k], err_msg=f"{name}: {k}")


def test_a_wrong_separator_is_named(tmp_path: Path) -> None:
    path = tmp_path / "semi.csv"
    pd.DataFrame(columns(50)).to_csv(path, sep=";", index=False)
    with pytest.raises(ValueError, match="separated by `;`"):
        grf_rs.read_log(str(path))


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (lambda t: t * 1000.0, "milliseconds"),
        (lambda t: t * 10.0, "gap of 10 periods"),
        (lambda t: np.zeros_like(t), "does not increase"),
        (lambda t: t[::-1].copy(), "does not increase"),
    ],
)
def test_time_off_the_control_period_is_refused_naming_the_row(tmp_path: Path, model: Path,
                                                               change: object, needle: str) -> None:
    cols = columns(200)
    cols["t"] = change(cols["t"])  # type: ignore[operator]
    path = tmp_path / "bad-t.csv"
    grf_rs.write_log(str(path), cols)
    with pytest.raises(DataError, match=f"row 2, column `t`.*{needle}"):
        read_log(path)
    r = _evaluate(model, path)
    assert r.returncode == 1 and "row 2" in r.stderr and "Traceback" not in r.stderr, r.stderr
    # A gap in the middle names its row; the check can be turned off.
    cols = columns(200)
    cols["t"][120:] += 0.004
    grf_rs.write_log(str(path), cols, overwrite=True)
    with pytest.raises(ValueError, match="row 121"):
        grf_rs.read_log(str(path))
    assert len(grf_rs.read_log(str(path), period=None)["t"]) == 200
    # Another control period is another robot's: told, it reads.
    cols["t"] = np.arange(200) * 2e-3
    grf_rs.write_log(str(path), cols, overwrite=True)
    assert len(grf_rs.read_log(str(path), period=2e-3)["t"]) == 200


def test_zero_byte_and_corrupt_npz_are_refused_by_name(tmp_path: Path, model: Path) -> None:
    empty, junk = tmp_path / "empty.npz", tmp_path / "junk.npz"
    empty.write_bytes(b"")
    junk.write_bytes(b"PK\x03\x04 not really a zip")
    for path in (empty, junk):
        with pytest.raises(DataError, match=path.name):
            read_log(path)
        r = _evaluate(model, path)
        assert r.returncode == 1 and path.name in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_rust_and_python_readers_agree_on_odd_numbers(tmp_path: Path) -> None:
    cols = columns(60)
    path = tmp_path / "odd.csv"
    grf_rs.write_log(str(path), cols)
    text = path.read_text().splitlines()
    cells = text[5].split(",")
    cells[1] = "1_0"  # Python's float() reads 10.0; a log reader must not
    text[5] = ",".join(cells)
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(ValueError, match="row 5, column `q1`"):
        grf_rs.read_log(str(path))
    with pytest.raises(DataError, match="row 5, column `q1`"):
        read_log(path)
