"""The Table 6 stand-in step's pieces that need no training: the stand-in driver logs (the
`default` robot with the undeclared effects, four motions, reused while their inputs hold) and
their split into fit and scored parts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from grf_train.results import table6


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    try:
        table6.driver()
    except ValueError:
        pytest.skip("leg-driver not built")
    work = tmp_path_factory.mktemp("t6")
    return work, table6.stand_in_logs(work, table6.Table6Budget(seconds=2.0), False)


def test_stand_in_logs_carry_the_effects_and_are_reused(logs: tuple[Path, list[Path]]) -> None:
    from grf_train.data import read_log

    work, csvs = logs
    assert [c.name for c in csvs] == [f"standin-{m}.csv" for m in table6.MOTIONS]
    assert 'robot = "default"' in (work / "sim-default.toml").read_text()
    for c in csvs:
        cols = read_log(c)
        assert len(cols["t"]) >= 2000 and np.all(cols["grf"] > 0)
        stamp = json.loads(c.with_name(c.name + ".inputs.json").read_text())
        for k, v in table6.EFFECTS.items():
            assert f"{k}={v:g}" in stamp["argv"]
    before = [c.stat().st_mtime_ns for c in csvs]
    again = table6.stand_in_logs(work, table6.Table6Budget(seconds=2.0), False)
    assert [c.stat().st_mtime_ns for c in again] == before  # same inputs: not run again


def test_split_keeps_every_row_once(logs: tuple[Path, list[Path]]) -> None:
    from grf_train.data import read_log

    _, csvs = logs
    cols = read_log(csvs[0])
    fit, rest = table6.split_log(csvs[0], 0.6)
    a, b = read_log(fit), read_log(rest)
    assert len(a["t"]) == int(0.6 * len(cols["t"]))
    assert np.array_equal(np.concatenate([a["grf"], b["grf"]]), cols["grf"])
    assert b["t"][0] > a["t"][-1]


def test_identified_effects_are_read_from_the_report(tmp_path: Path) -> None:
    r = tmp_path / "report.json"
    r.write_text(json.dumps({"updated_effects": {"knee_coulomb": 0.41, "hip_coulomb": 0.0}}))
    assert table6._identified(r) == "`knee_coulomb=0.41`"
    assert table6._identified(tmp_path / "none.json") == ""
