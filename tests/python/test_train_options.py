"""train-bridge and train-stage1 refuse a setting out of its range at once, writing nothing."""

from __future__ import annotations

from pathlib import Path

import pytest
from grf_train import cli


@pytest.mark.parametrize(("option", "message"), [
    (["--count", "0"], "count 0: at least 1"),
    (["--interval", "-1"], "interval -1 ms"),
    (["--ensemble", "0"], "ensemble 0: at least 1"),
    (["--epochs", "0"], "epochs 0: at least 1"),
    (["--hidden", "8x0"], "hidden []"),
    (["--lr", "nan"], "learning rate nan"),
    (["--drop-head", "1"], "drop_head 1.0"),
    (["--activation", "gelu"], "activation 'gelu'"),
    (["--jobs", "0"], "--jobs 0"),
])
def test_train_bridge_refuses_a_setting_out_of_range_before_any_work(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], option: list[str], message: str
) -> None:
    data = tmp_path / "s2r.csv"
    data.write_text("".join(f"{40 + i % 7},{13 + i % 5}\n" for i in range(3000)))
    out = tmp_path / "bridge"
    assert cli.main(["train-bridge", "--data", str(data), "--out", str(out), *option]) == 1
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_train_stage1_refuses_a_setting_out_of_range_before_reading_data(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s1"
    for option, message in ((["--epochs", "0"], "training: epochs 0"),
                            (["--batch", "0"], "training: batch 0"),
                            (["--lr", "-1"], "training: learning rate -1.0"),
                            (["--max-seconds", "-1"], "training: time budget -1.0 s"),
                            (["--max-rows", "-3"], "--max-rows -3")):
        argv = ["train-stage1", "--data", str(tmp_path / "absent.csv"), "--out", str(out)]
        assert cli.main([*argv, *option]) == 1
        assert message in capsys.readouterr().err
        assert not out.exists()
