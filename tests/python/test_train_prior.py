"""The stage-1 static-map prior: same formula as leg-model, carried through export, checkpoints
and grf-infer, and it leaves the network only a small residual to learn."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from grf_train import prior, weights

grf_rs = pytest.importorskip("grf_rs")

PEER = Path(__file__).resolve().parents[2].parent / "shared" / "peer"


def _spec() -> dict:
    return prior.spec_for(grf_rs.Robot.load("authors"))


def test_static_map_equals_leg_model() -> None:
    robot = grf_rs.Robot.load("authors")
    rng = np.random.default_rng(0)
    q1, q2 = rng.uniform(0.3, 1.5, 200), rng.uniform(-2.8, -0.6, 200)
    t1, t2 = rng.uniform(-5, 5, 200), rng.uniform(-5, 5, 200)
    want = np.asarray(grf_rs.torque_to_grf(robot, q1, q2, t1, t2)["fz"], float)
    got = prior.static_map_fz(*(torch.tensor(v) for v in (q1, q2, t1, t2)), _spec()).numpy()
    assert np.allclose(got, want, rtol=1e-9, atol=1e-9)


def test_bad_specs_and_layouts_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown kind"):
        prior.check_spec({"kind": "rigid", "l1": 0.2, "l2": 0.2})
    with pytest.raises(ValueError, match="positive"):
        prior.check_spec({"kind": "static_map", "l1": 0.0, "l2": 0.2})
    with pytest.raises(ValueError, match="tau1"):
        prior.columns({"signals": ["q1", "q2"], "lags_ms": [0, 20], "torques": []})
    with pytest.raises(ValueError, match="lag 0"):
        prior.columns({"signals": ["q1", "q2"], "lags_ms": [20], "torques": ["tau1", "tau2"]})


def test_prior_carries_most_of_the_raisim_grf() -> None:
    path = PEER / "raisim-valid2.csv"
    if not path.exists():
        pytest.skip(f"{path} not available")
    data = np.loadtxt(path, delimiter=",")
    fz = prior.StaticMap(_spec(), weights.STAGE1_FEATURES).numpy(data[:, :14])
    resid = data[:, 14] - fz
    # The residual (link weights and dynamics) is a fraction of the GRF's own spread.
    assert np.std(resid) < 0.5 * np.std(data[:, 14])
    assert 0.5 < np.mean(resid) < 2.0  # the links' weight the torques do not carry


def test_export_round_trip_and_rust_parity(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = weights.Mlp([14, 16, 16, 1])
    net.prior = prior.StaticMap(_spec(), weights.STAGE1_FEATURES)
    path = weights.save_model(tmp_path / "m.safetensors", stage1=net)
    meta = weights.read_metadata(path)
    assert json.loads(meta["stage1.prior"]) == _spec()
    loaded = weights.load_model(path)
    assert loaded["stage1_prior"] == _spec() and loaded["stage1"].prior is not None
    rng = np.random.default_rng(1)
    x = rng.normal(size=(300, 14))
    x[:, 0], x[:, 3] = rng.uniform(0.5, 1.4, 300), rng.uniform(-2.6, -1.0, 300)
    with torch.inference_mode():
        ref = loaded["stage1"](torch.tensor(x, dtype=torch.float32)).numpy()[:, 0]
        plain = weights.Mlp([14, 16, 16, 1])
        plain.load_state_dict(net.state_dict())
        no_prior = plain(torch.tensor(x, dtype=torch.float32)).numpy()[:, 0]
    fz = net.prior.numpy(x)
    assert np.allclose(ref, no_prior + fz, atol=1e-4)
    if hasattr(grf_rs, "Estimator"):
        y = grf_rs.Estimator(str(path)).stage1_rows(x)
        assert np.abs(y - ref).max() < 1e-4


def test_checkpoint_keeps_the_prior(tmp_path: Path) -> None:
    net = weights.Mlp([14, 8, 1])
    spec = _spec()
    weights.save_checkpoint(tmp_path / "c.pt", stage1=net, extra={"stage1_prior": spec})
    back = weights.load_checkpoint(tmp_path / "c.pt")
    assert back["stage1_prior"] == spec and back["stage1"].prior is not None
    out = weights.save_model(tmp_path / "from-ckpt.safetensors", stage1=back["stage1"])
    assert "stage1.prior" in weights.read_metadata(out)


def test_train_stage1_prior_option(tmp_path: Path) -> None:
    from grf_train.cli import main

    log = tmp_path / "sim.csv"
    assert main(["simulate", "--robot", "authors", "--trajectory", "sine-grid", "--samples", "8000",
                 "--seed", "5", "--out", str(log)]) == 0
    for choice in ("static-map", "none"):
        out = tmp_path / choice
        assert main(["train-stage1", "--data", str(log), "--out", str(out), "--quick", "--coverage-runs", "0", "--epochs", "1",
                     "--prior", choice, "--json"]) == 0
        meta = weights.read_metadata(out / "stage1.safetensors")
        assert ("stage1.prior" in meta) == (choice == "static-map")
        metrics = json.loads((out / "metrics.json").read_text())
        assert (metrics["prior"] is not None) == (choice == "static-map")
        ckpt = weights.load_checkpoint(out / "checkpoint.pt")
        assert (ckpt["stage1_prior"] is not None) == (choice == "static-map")


def test_output_floor_is_written_kept_and_served_by_both_engines(tmp_path: Path) -> None:
    from grf_train import engine
    from grf_train.cli import main

    log = tmp_path / "sim.csv"
    assert main(["simulate", "--robot", "authors", "--trajectory", "sine-grid", "--samples", "8000",
                 "--seed", "5", "--out", str(log)]) == 0
    outs = {}
    for choice in ("0", "none"):
        out = tmp_path / f"floor-{choice}"
        assert main(["train-stage1", "--data", str(log), "--out", str(out), "--quick", "--coverage-runs", "0", "--epochs", "1",
                     "--output-min", choice, "--json"]) == 0
        outs[choice] = out
    floored = weights.read_metadata(outs["0"] / "stage1.safetensors")
    assert json.loads(floored["stage1.output_min"]) == 0.0
    assert "stage1.output_min" not in weights.read_metadata(outs["none"] / "stage1.safetensors")
    assert weights.load_checkpoint(outs["0"] / "checkpoint.pt")["stage1_output_min"] == 0.0
    # Rows that push the network below zero: a free leg with large torques.
    rng = np.random.default_rng(0)
    rows = np.zeros((200, 14))
    rows[:, 0], rows[:, 3] = 1.0, -2.1
    rows[:, 12:14] = rng.uniform(-8, 8, (200, 2))
    free, _ = engine.stage1_rows(outs["none"] / "stage1.safetensors", rows)
    assert (free < 0).any(), "the test needs rows with negative raw estimates"
    rust, _ = engine.stage1_rows(outs["0"] / "stage1.safetensors", rows)
    net = weights.load_model(outs["0"] / "stage1.safetensors")["stage1"]
    with torch.no_grad():
        torch_y = net(torch.tensor(rows, dtype=torch.float32)).double().numpy().ravel()
    assert rust.min() >= 0.0 and torch_y.min() >= 0.0
    np.testing.assert_allclose(rust, torch_y, atol=1e-3)
    # Export from the checkpoint keeps the floor.
    assert main(["export", "--checkpoint", str(outs["0"] / "checkpoint.pt"), "--out",
                 str(tmp_path / "exported.safetensors")]) == 0
    assert "stage1.output_min" in weights.read_metadata(tmp_path / "exported.safetensors")
    with pytest.raises(SystemExit):
        main(["train-stage1", "--data", str(log), "--out", str(tmp_path / "bad"),
              "--output-min", "inf"])
