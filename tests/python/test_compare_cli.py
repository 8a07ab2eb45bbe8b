"""``grf-train compare``: one JSON object with an entry per estimator, on a log the observers
can score exactly (a leg held still in stance) and, when grf_rs simulates, on a simulated log."""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
import torch

grf_rs = pytest.importorskip("grf_rs")
if not hasattr(grf_rs, "Observer"):
    pytest.skip("this build of grf_rs has no Observer", allow_module_level=True)

from grf_train import cli, weights  # noqa: E402

M1, M2, L1, L2, G = 0.349, 0.303, 0.23, 0.23, 9.81
TOTAL = 2.948 + M1 + M2


def stance_log(path: Path, n: int = 3000) -> Path:
    """A leg held still in stance: static torques from the constrained model (base from
    kinematics) carrying the weight; the load cell reads the weight plus a little noise."""
    t = np.arange(n) / 1000.0
    q1 = 0.6 + 0.0 * t
    q2 = -1.2 + 0.0 * t
    fz = np.full(n, TOTAL * G)
    s1, s12 = np.sin(q1), np.sin(q1 + q2)
    tau1 = G * (M1 * L1 / 2 * s1 + M2 * (L1 * s1 + L2 / 2 * s12)) - (L1 * s1 + L2 * s12) * fz
    tau2 = G * M2 * L2 / 2 * s12 - L2 * s12 * fz
    z = np.zeros(n)
    cols = {"t": t, "q1": q1, "q2": q2, "dq1": z, "dq2": z, "tau1": tau1, "tau2": tau2,
            "grf": fz + np.random.default_rng(0).normal(0.0, 0.05, n)}
    np.savez(path, **cols)
    return path


def tiny_model(path: Path, bridge: bool) -> Path:
    torch.manual_seed(0)
    s1 = weights.Mlp([14, 8, 1], "swish")
    br = weights.Mlp([20, 4, 1], "swish") if bridge else None
    return weights.save_model(path, stage1=s1, bridge=br, force=True)


def run_json(argv: list[str]) -> dict:
    buf = io.StringIO()
    with redirect_stdout(buf):
        code = cli.main(["compare", *argv])
    assert code == 0
    return json.loads(buf.getvalue())


def test_compare_json_has_every_estimator(tmp_path: Path) -> None:
    log = stance_log(tmp_path / "stance.npz")
    model = tiny_model(tmp_path / "s1.safetensors", bridge=False)
    bridge = tiny_model(tmp_path / "b.safetensors", bridge=True)
    out = run_json(["--data", str(log), "--model", str(model), "--json"])
    assert set(out) == {"stage1", "smo", "momentum"}
    for v in out.values():
        assert {"rmse", "r2"} <= set(v)
    # The observers see a static leg: both at the weight, so the RMSE is the load-cell noise.
    assert out["momentum"]["rmse"] < 0.06 and out["smo"]["rmse"] < 0.06
    assert abs(out["momentum"]["bias"]) < 0.01
    out = run_json(["--data", str(log), "--model", str(model), "--bridge",
                    str(bridge), "--json", "--plot", str(tmp_path / "cmp.png")])
    assert set(out) == {"stage1", "two_stage", "smo", "momentum"}
    assert all(math.isfinite(v["rmse"]) for v in out.values())
    assert (tmp_path / "cmp.png").stat().st_size > 1000


def test_compare_table_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = stance_log(tmp_path / "stance.npz")
    model = tiny_model(tmp_path / "s1.safetensors", bridge=False)
    assert cli.main(["compare", "--data", str(log), "--model", str(model)]) == 0
    text = capsys.readouterr().out
    assert "momentum observer" in text and "sliding-mode observer" in text and "RMSE" in text
    assert cli.main(["compare", "--data", str(tmp_path / "missing.csv"),
                     "--model", str(model)]) == 1
    capsys.readouterr()
    for option, message in ((["--skip", "-1"], "--skip -1.0 s: zero or positive"),
                            (["--momentum-bandwidth", "0"],
                             "`bandwidth` = 0: must be finite, positive and at most 1000")):
        assert cli.main(["compare", "--data", str(log), "--model", str(model), *option]) == 1
        assert message in capsys.readouterr().err


@pytest.mark.skipif(not hasattr(grf_rs, "simulate"), reason="grf_rs.simulate not in this build")
def test_compare_on_a_simulated_log(tmp_path: Path) -> None:
    robot = grf_rs.Robot.load("default")
    cols = grf_rs.simulate(robot, "random", 6000, 11)
    log = tmp_path / "sim.npz"
    np.savez(log, **{k: np.asarray(v) for k, v in cols.items()})
    model = tiny_model(tmp_path / "s1.safetensors", bridge=False)
    out = run_json(["--data", str(log), "--model", str(model), "--json"])
    grf = np.asarray(cols["grf"])
    assert out["momentum"]["rmse"] < 0.05 * (grf.max() - grf.min())
    assert out["smo"]["rmse"] < 0.05 * (grf.max() - grf.min())


@pytest.mark.skipif(not hasattr(grf_rs, "simulate"), reason="grf_rs.simulate not in this build")
def test_the_quick_model_folder_keeps_the_model_not_the_simulated_log(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse
    import tempfile

    from grf_train.commands import compare

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    args = argparse.Namespace(work=None, quick_samples=3000, robot="default", seed=5)
    model = compare.quick_stage1(args)
    work = model.parent.parent
    assert work.parent == tmp_path and work.name.startswith("grf-compare-")
    assert model.exists() and not (work / "train.npz").exists()
    kept = tmp_path / "kept"
    args.work = str(kept)  # a named folder keeps everything
    assert compare.quick_stage1(args).exists() and (kept / "train.npz").exists()
