"""train-stage1, train-bridge and evaluate end to end on small data (real torch, real files)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from grf_train import cli, weights

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
HEAD = SHARED / "data" / "sim2real" / "sim2real-head.csv"


def synthetic_log(path: Path, runs: int = 6, n: int = 1500) -> Path:
    """Smooth joint motions per run, GRF a known function of the stage-1 features."""
    rng = np.random.default_rng(1)
    out = ["t,q1,q2,dq1,dq2,tau1,tau2,grf,run"]
    for r in range(runs):
        t = np.arange(n) / 1000.0
        f = rng.uniform(0.5, 2.0)
        q1 = 0.5 + 0.3 * np.sin(2 * np.pi * f * t)
        q2 = -1.0 + 0.4 * np.sin(2 * np.pi * f * t + 1.0)
        dq1, dq2 = np.gradient(q1, t), np.gradient(q2, t)
        tau1, tau2 = np.sin(3 * t + r), np.cos(2 * t)
        grf = 20 + 5 * tau1 - 3 * tau2 + 2 * q1
        for row in zip(t, q1, q2, dq1, dq2, tau1, tau2, grf, strict=True):
            out.append(",".join(f"{v:.6f}" for v in row) + f",{r}")
    path.write_text("\n".join(out) + "\n")
    return path


def test_stage1_train_then_evaluate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = synthetic_log(tmp_path / "sim.csv")
    out = tmp_path / "s1"
    rc = cli.main(["train-stage1", "--data", str(log), "--out", str(out), "--epochs", "3",
                   "--batch", "64", "--max-rows", "3000", "--layers", "3", "--nodes", "16",
                   "--json"])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["split"].startswith("by run: 5 train runs, 1 validation runs")
    assert metrics["epochs_done"] == 3
    (held,) = metrics["val_runs"]  # one held-out run, named in its own source
    assert held["source"] == str(log) and 0 <= held["source_run"] < 6
    assert held["rows"] == metrics["val"]["n"] and held["share"] == pytest.approx(1.0)
    assert (out / "checkpoint.pt").exists() and (out / "stage1.png").exists()
    capsys.readouterr()
    model = out / "stage1.safetensors"
    assert weights.read_metadata(model)["format"] == "grf-mlp/1"
    rc = cli.main(["evaluate", "--model", str(model), "--data", str(log), "--json",
                   "--plot", str(tmp_path / "e.png")])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("rmse", "mse", "r2", "n", "max_error"):
        assert key in res
    assert res["n"] == 6 * (1500 - 40)
    # Against the trivial baseline, not a fixed figure: predicting the mean force scores the
    # target's standard deviation (about 4.1 N here); three epochs must clearly beat it.
    baseline = float(np.genfromtxt(log, delimiter=",", names=True)["grf"].std())
    assert res["rmse"] < 0.7 * baseline and res["r2"] > 0.5, (res, baseline)
    assert (tmp_path / "e.png").exists()


def test_resume_refuses_a_checkpoint_of_another_run_and_keeps_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = synthetic_log(tmp_path / "sim.csv")
    out = tmp_path / "s1"
    argv = ["train-stage1", "--data", str(log), "--out", str(out), "--epochs", "2",
            "--batch", "64", "--max-rows", "3000", "--layers", "3", "--json"]
    assert cli.main([*argv, "--nodes", "16"]) == 0
    ckpt = out / "checkpoint.pt"
    kept = ckpt.read_bytes()
    capsys.readouterr()
    assert cli.main([*argv, "--nodes", "8", "--resume"]) == 1
    err = capsys.readouterr().err
    assert f"{ckpt}: cannot resume this run from it (size mismatch" in err, err
    assert ckpt.read_bytes() == kept
    ckpt.write_text("not a checkpoint\n")
    assert cli.main([*argv, "--nodes", "16", "--resume"]) == 1
    assert f"{ckpt}: not a training checkpoint" in capsys.readouterr().err


@pytest.mark.skipif(not HEAD.exists(), reason="shared Sim2Real data not present")
def test_bridge_train_then_evaluate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    part = tmp_path / "head.csv"
    part.write_text("".join(HEAD.read_text().splitlines(keepends=True)[:24_000]))
    out = tmp_path / "b"
    rc = cli.main(["train-bridge", "--data", str(part), "--out", str(out), "--epochs", "2",
                   "--ensemble", "2", "--jobs", "1", "--no-random"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    naive = m["contiguous"]["naive_test"]["mse"]
    assert m["contiguous"]["test"]["mse"] < naive  # the bridge beats the raw stage-1 estimate
    assert m["final"]["architecture"].startswith("40-18x6-1")  # 2 x 8 + the linear skip's 2
    assert m["paper_mse"] == 0.9949
    capsys.readouterr()
    rc = cli.main(["evaluate", "--model", str(out / "bridge.safetensors"), "--data", str(part),
                   "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["kind"] == "sim2real" and res["n"] == 24_000 - 195  # 40 x 5 ms window
    assert res["mse"] < naive
    rc = cli.main(["evaluate", "--model", str(out / "bridge.safetensors"), "--data", str(part),
                   "--stage1-only", "--json"])
    assert rc == 0
    alone = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert alone["stage"] == "stage1" and alone["n"] == res["n"]  # the CSV's column, same rows
    assert alone["mse"] == alone["stage1"]["mse"] > res["mse"]


@pytest.mark.skipif(not (SHARED / "peer").exists(), reason="shared peer data not present")
def test_evaluate_authors_model_on_raisim(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    m1 = tmp_path / "M1.safetensors"
    weights.convert_torchscript(SHARED / "peer" / "author-stage1-model1.pt", m1)
    for name, rmse in (("raisim-valid1.csv", 0.0006), ("raisim-valid2.csv", 0.0025)):
        rc = cli.main(["evaluate", "--model", str(m1), "--data",
                       str(SHARED / "peer" / name), "--json"])
        assert rc == 0
        res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert abs(res["rmse"] - rmse) < 5e-5


def test_bridge_from_measured_log_with_stage1_model(tmp_path: Path) -> None:
    import torch
    from grf_train.models import MLP, to_format

    torch.manual_seed(0)
    s1 = MLP(14, [8, 8])
    stage1 = weights.save_model(tmp_path / "s1.safetensors", stage1=to_format(s1))
    log = synthetic_log(tmp_path / "real.csv", runs=2, n=6000)
    out = tmp_path / "b"
    rc = cli.main(["train-bridge", "--data", str(log), "--stage1", str(stage1), "--out",
                   str(out), "--epochs", "1", "--ensemble", "1", "--count", "5",
                   "--interval", "10", "--no-random"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["rows"] == 12_000 and m["contiguous"]["test"]["n"] > 0
    assert m["paper_mse"] is None  # the paper's figure is for its own Sim2Real data only
    assert weights.load_model(out / "bridge.safetensors")["bridge_features"]["count"] == 5
    rc = cli.main(["train-bridge", "--data", str(log), "--out", str(tmp_path / "c")])
    assert rc == 1  # a measured log needs --stage1, or a stage1 column of its own


def test_bridge_from_a_driver_log_uses_its_logged_stage1_column(tmp_path: Path) -> None:
    from grf_train.commands.train_bridge import logged_series

    cols = {"t": np.arange(8) / 1000, "grf": np.arange(8.0),
            "run": np.array([0, 0, 0, 0, 1, 1, 1, 1.0]),
            "stage1": np.array([np.nan, 1, 2, np.nan, 4, 5, 6, 7])}
    x, y, runs, engine = logged_series(cols)
    np.testing.assert_array_equal(x, [1, 2, 4, 5, 6, 7])
    np.testing.assert_array_equal(y, [1, 2, 4, 5, 6, 7])
    assert engine == "logged" and list(runs) == [1, 1, 2, 2, 2, 2]  # gap and run both split
    log = synthetic_log(tmp_path / "robot.csv", runs=2, n=6000)
    lines = log.read_text().splitlines()
    rows = [line + f",{'nan' if k < 40 else 30 + (k % 97) / 10}" for k, line in enumerate(lines[1:])]
    log.write_text("\n".join([lines[0] + ",stage1", *rows]) + "\n")
    out = tmp_path / "b"
    rc = cli.main(["train-bridge", "--data", str(log), "--out", str(out), "--epochs", "1",
                   "--ensemble", "1", "--count", "5", "--interval", "10", "--no-random"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["stage1_engine"] == "logged" and m["rows"] == 12_000 - 40


def test_stage1_domain_randomisation_simulates_sampled_effects(tmp_path: Path) -> None:
    grf_rs = pytest.importorskip("grf_rs")
    if not hasattr(grf_rs, "simulate"):
        pytest.skip("grf_rs.simulate not built")
    out = tmp_path / "dr"
    rc = cli.main(["train-stage1", "--randomize", "knee_coulomb=0..0.5,hip_viscous=0..0.02",
                   "--samples", "4000", "--sim-runs", "2", "--robot", "authors", "--out",
                   str(out), "--epochs", "1", "--batch", "256", "--layers", "3", "--nodes", "8"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    drawn = [json.loads(s["source"].split("effects ", 1)[1]) for s in m["data"]]
    assert len(drawn) == 2 and drawn[0] != drawn[1]
    for eff in drawn:
        assert 0 <= eff["knee_coulomb"] <= 0.5 and 0 <= eff["hip_viscous"] <= 0.02
    assert cli.main(["train-stage1", "--randomize", "knee_coulomb=0.5..0", "--out",
                     str(tmp_path / "x")]) == 1
