"""Dataset readers and feature builders of grf_train: exact features, clear errors on bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from grf_train import cli
from grf_train.data import (
    DataError,
    bridge_windows,
    detect_kind,
    read_log,
    read_sim2real,
    stage1_features,
)

HEADER = "t,q1,q2,dq1,dq2,tau1,tau2,grf"


def write_log(path: Path, n: int = 100, runs: int = 1, extra: str = "") -> Path:
    lines = [HEADER + (",run" if runs > 1 else "")]
    for i in range(n):
        r = i * runs // n
        row = [i / 1000, 0.1 * i, -0.2 * i, 1.0, -1.0, 0.5, 0.25, 30 + i % 7]
        lines.append(",".join(f"{v:g}" for v in row) + (f",{r}" if runs > 1 else ""))
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def test_stage1_features_column_order_and_run_boundaries(tmp_path: Path) -> None:
    cols = read_log(write_log(tmp_path / "a.csv", n=200, runs=2))
    x, y, rows = stage1_features(cols)
    # each run of 100 rows gives 60 feature rows (40 ms history, never across the boundary)
    assert len(rows) == 120
    assert rows[0] == 40 and rows[60] == 140
    t = rows[0]
    q1 = cols["q1"]
    np.testing.assert_allclose(x[0, :3], [q1[t], q1[t - 20], q1[t - 40]])
    np.testing.assert_allclose(x[0, 3:6], cols["q2"][[t, t - 20, t - 40]])
    np.testing.assert_allclose(x[0, 12:], [0.5, 0.25])
    np.testing.assert_allclose(y, cols["grf"][rows])


def test_bridge_windows_oldest_first() -> None:
    s = np.arange(100.0)
    w = bridge_windows(s, count=5, interval=10)
    assert w.shape == (60, 5)
    np.testing.assert_array_equal(w[0], [0, 10, 20, 30, 40])
    np.testing.assert_array_equal(w[-1], [59, 69, 79, 89, 99])


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("", "empty file"),
        (HEADER + "\n", "no data rows"),
        ("t,q1,q2,dq1,dq2,tau1,grf\n0,0,0,0,0,0,0\n", "missing required column(s) tau2"),
        (HEADER + "\n0,0,0,0,0,0,0,1\n0,0,0,0,0,0,0\n", "row 2"),
        (HEADER + "\n0,0,0,0,0,0,0,1\n0,0,abc,0,0,0,0,1\n", "row 2, column `q2`"),
        (HEADER + "\n0,0,0,0,0,0,0,1\n0,0,0,nan,0,0,0,1\n", "row 2, column `dq1`"),
        (HEADER + "\n0,0,0,0,0,0,0,1,9\n", "row 1"),
    ],
)
def test_bad_logs_name_file_row_column(tmp_path: Path, content: str, needle: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(content)
    with pytest.raises(DataError) as err:
        read_log(p)
    msg = str(err.value)
    assert str(p) in msg and needle in msg, msg


def test_bad_sim2real(tmp_path: Path) -> None:
    p = tmp_path / "s.csv"
    p.write_text("1,2\n3,4,5\n")
    with pytest.raises(DataError, match="row 1: row 1 has|expected 2|has 3 columns"):
        read_sim2real(p)
    p.write_text("1,2\n3,x\n")
    with pytest.raises(DataError, match="row 2, column 2: non-numeric cell 'x'"):
        read_sim2real(p)


def test_a_two_column_estimate_log_with_a_header_reads_by_name(tmp_path: Path) -> None:
    rows = "40.5,38.0\n41.0,38.5\n"
    (tmp_path / "plain.csv").write_text(rows)
    (tmp_path / "named.csv").write_text("stage1,grf\n" + rows)
    swapped = "".join(f"{b},{a}\n" for a, b in (r.split(",") for r in rows.split()))
    (tmp_path / "swapped.csv").write_text("grf,estimate\n" + swapped)
    expect = read_sim2real(tmp_path / "plain.csv")
    np.testing.assert_array_equal(expect[0], [40.5, 41.0])
    for name in ("named.csv", "swapped.csv"):
        assert detect_kind(tmp_path / name) == "sim2real"
        got = read_sim2real(tmp_path / name)
        np.testing.assert_array_equal(got[0], expect[0])
        np.testing.assert_array_equal(got[1], expect[1])
    # Other names are not guessed at: the error says which header is expected.
    (tmp_path / "other.csv").write_text("stage1,loadcell\n" + rows)
    assert detect_kind(tmp_path / "other.csv") == "log"
    with pytest.raises(DataError, match="headed stage1,grf or estimate,grf"):
        read_log(tmp_path / "other.csv")


def test_detect_kind(tmp_path: Path) -> None:
    assert detect_kind(write_log(tmp_path / "l.csv")) == "log"
    (tmp_path / "r.csv").write_text(",".join(["0"] * 15) + "\n")
    assert detect_kind(tmp_path / "r.csv") == "raisim"
    (tmp_path / "s.csv").write_text("1,2\n")
    assert detect_kind(tmp_path / "s.csv") == "sim2real"
    (tmp_path / "x.csv").write_text("1,2,3\n")
    with pytest.raises(DataError, match="3 columns"):
        detect_kind(tmp_path / "x.csv")


def test_too_few_rows_for_history(tmp_path: Path) -> None:
    cols = read_log(write_log(tmp_path / "short.csv", n=30))
    with pytest.raises(DataError, match="too few rows for the stage-1 history"):
        stage1_features(cols, tmp_path / "short.csv")


def test_cli_bad_input_one_error_nothing_written(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text(HEADER + "\n" + "0,0,0,0,0,0,0,1\n" * 50 + "0,0,0,0,zz,0,0,1\n")
    out = tmp_path / "out"
    rc = cli.main(["train-stage1", "--data", str(bad), "--out", str(out), "--quick"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "row 51, column `dq2`" in err and str(bad) in err
    assert not out.exists() or not any(out.iterdir())
    s2r = tmp_path / "short.csv"
    s2r.write_text("1,2\n" * 100)
    rc = cli.main(["train-bridge", "--data", str(s2r), "--out", str(out)])
    assert rc == 1
    assert "too few rows for the bridge history" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())
