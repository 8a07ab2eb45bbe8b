"""grf_train.weights and `grf-train export`: format, atomic writes, refusals, checkpoints."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from grf_train import weights
from support.cli import Ran, grf_train

ROOT = Path(__file__).resolve().parents[2]
PT = ROOT.parent / "shared" / "peer" / "author-stage1-model1.pt"


def test_save_refuses_overwrite_and_leaves_no_temp(tmp_path: Path) -> None:
    p = tmp_path / "m.safetensors"
    weights.save_model(p, stage1=weights.Mlp([14, 8, 1]))
    before = p.read_bytes()
    with pytest.raises(FileExistsError):
        weights.save_model(p, stage1=weights.Mlp([14, 4, 1]))
    assert p.read_bytes() == before
    weights.save_model(p, stage1=weights.Mlp([14, 4, 1]), force=True)
    assert p.read_bytes() != before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.safetensors"]


def test_bad_networks_rejected(tmp_path: Path) -> None:
    net = weights.Mlp([14, 8, 1])
    with torch.no_grad():
        net.layers[0].weight[0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        weights.save_model(tmp_path / "a.safetensors", stage1=net)
    with pytest.raises(ValueError, match="activation"):
        weights.save_model(tmp_path / "b.safetensors", stage1=weights.Mlp([14, 8, 1]), stage1_activation="gelu")
    with pytest.raises(ValueError, match="1 output"):
        weights.save_model(tmp_path / "c.safetensors", stage1=torch.nn.Sequential(torch.nn.Linear(14, 2)))
    with pytest.raises(ValueError):
        weights.save_model(tmp_path / "d.safetensors")
    assert not list(tmp_path.iterdir())


def test_metadata_and_round_trip(tmp_path: Path) -> None:
    net = weights.Mlp([14, 8, 8, 1], "tanh")
    net.set_norm(np.arange(14), np.ones(14) * 2, [40.0], [10.0])
    p = weights.save_model(tmp_path / "m.safetensors", stage1=net, info={"robot": "authors"})
    meta = weights.read_metadata(p)
    assert meta["format"] == "grf-mlp/1" and meta["stage1.activation"] == "tanh"
    assert json.loads(meta["stage1.features"]) == weights.STAGE1_FEATURES
    back = weights.load_model(p)
    x = torch.randn(50, 14)
    with torch.inference_mode():
        assert torch.equal(back["stage1"](x), net(x))
    assert back["info"] == {"robot": "authors"} and back["bridge"] is None


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    s1, br = weights.Mlp([14, 8, 1]), weights.Mlp([20, 8, 1], "softsign")
    ck = weights.save_checkpoint(tmp_path / "c.pt", stage1=s1, bridge=br, info={"epoch": 3}, extra={"epoch": 3})
    back = weights.load_checkpoint(ck)
    assert back["bridge"].activation == "softsign" and back["info"] == {"epoch": 3}
    x = torch.randn(5, 14)
    with torch.inference_mode():
        assert torch.equal(back["stage1"](x), s1(x))


def test_features_helpers() -> None:
    cols = {k: np.arange(100, dtype=float) + 1000 * i for i, k in enumerate(("q1", "q2", "dq1", "dq2", "tau1", "tau2"))}
    f = weights.stage1_features(cols)
    assert f.shape == (100, 14)
    assert list(f[60, :3]) == [60.0, 40.0, 20.0] and list(f[10, :3]) == [10.0, 0.0, 0.0]
    assert list(f[60, 12:]) == [4060.0, 5060.0]
    b = weights.bridge_features(np.arange(500.0))
    assert b.shape == (500, 20) and b[499, -1] == 499 and b[499, 0] == 499 - 380 and b[5, 0] == 0


def _console(*args: str) -> subprocess.CompletedProcess[str]:
    """The console entry point in a fresh interpreter."""
    return subprocess.run([sys.executable, "-m", "grf_train.cli", "export", *args], capture_output=True, text=True,
                          cwd=ROOT)


def _cli(*args: str) -> Ran:
    return grf_train("export", *args)


@pytest.mark.skipif(not PT.exists(), reason="authors' model not available")
def test_export_torchscript_cli(tmp_path: Path) -> None:
    out = tmp_path / "M1.safetensors"
    r = _console("--torchscript", str(PT), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["stage1_sizes"] == [14] + [32] * 8 + [1]
    r = _cli("--torchscript", str(PT), "--out", str(out))
    assert r.returncode == 1 and "--force" in r.stderr
    r = _cli("--torchscript", str(PT), "--out", str(out), "--force", "--check", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["stage1_max_rel_diff"] <= 1e-5
    # Independently of the export's own check: the authors' file holds only fc1..fc9 (no
    # forward); their network is those layers with swish between them (the paper's model 15).
    import grf_rs

    layers = dict(torch.jit.load(str(PT)).named_parameters())
    x = np.random.default_rng(0).normal(size=(500, 14))
    h = x
    for i in range(1, 10):
        h = h @ layers[f"fc{i}.weight"].detach().double().numpy().T + layers[f"fc{i}.bias"].detach().double().numpy()
        if i < 9:
            h = h / (1.0 + np.exp(-h))
    got = np.asarray(grf_rs.Estimator(str(out)).stage1_rows(x)).ravel()
    np.testing.assert_allclose(got, h.ravel(), rtol=1e-5, atol=1e-5)


def test_export_checkpoint_cli_with_bridge(tmp_path: Path) -> None:
    torch.manual_seed(3)
    stage1, bridge_net = weights.Mlp([14, 8, 1]), weights.Mlp([20, 8, 1])
    ck = weights.save_checkpoint(tmp_path / "c.pt", stage1=stage1)
    bridge = weights.save_model(tmp_path / "b.safetensors", bridge=bridge_net)
    out = tmp_path / "both.safetensors"
    r = _cli("--checkpoint", str(ck), "--bridge", str(bridge), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    back = weights.load_model(out)
    assert back["stage1"].sizes == [14, 8, 1] and back["bridge"].sizes == [20, 8, 1]
    assert back["info"]["bridge_source"] == str(bridge)
    # Value by value: every exported weight is the one the checkpoint and the bridge file held.
    for name, net in (("stage1", stage1), ("bridge", bridge_net)):
        want, got = net.state_dict(), back[name].state_dict()
        assert want.keys() == got.keys(), name
        for key, value in want.items():
            assert torch.equal(value.to(got[key].dtype), got[key]), f"{name}.{key}"


def test_export_names_a_file_that_is_not_a_model(tmp_path: Path) -> None:
    junk = tmp_path / "junk.bin"
    junk.write_text("t,q1\n0,1\n")
    ck = weights.save_checkpoint(tmp_path / "c.pt", stage1=weights.Mlp([14, 8, 1]))
    wrong = torch.load(ck, weights_only=True)
    wrong["stage1_arch"]["sizes"] = [14, 16, 1]
    torch.save(wrong, tmp_path / "wrong.pt")
    bad_json = tmp_path / "bad-json.safetensors"
    bad_json.write_bytes((10).to_bytes(8, "little") + b"{garbage!!")
    out = tmp_path / "out.safetensors"
    cases = [
        (("--torchscript", str(junk)), "not a TorchScript archive"),
        (("--torchscript", str(tmp_path / "absent.pt")), "no such TorchScript file"),
        (("--checkpoint", str(junk)), "not a grf-ckpt/1 checkpoint"),
        (("--checkpoint", str(tmp_path / "wrong.pt")), "stage1 does not match stage1_arch"),
        (("--weights", str(junk)), "not a safetensors file"),
        (("--weights", str(bad_json)), "not a safetensors file"),
    ]
    for source, message in cases:
        r = _cli(*source, "--out", str(out))
        assert r.returncode == 1, (source, r.stderr)
        assert "Traceback" not in r.stderr and "Warning" not in r.stderr, r.stderr
        assert f"error: {source[1]}: {message}" in r.stderr, r.stderr
        assert not out.exists()
