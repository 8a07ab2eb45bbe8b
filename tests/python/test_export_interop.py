"""Export of a user's torch model is exact or refuses: layers and activations read from the model
(TorchScript graph, torch.export program, nn.Module, state dict), unsupported layers named,
``--check`` against the original model, ``--force`` replacing only after the new file passes,
bad features refused with nothing written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from grf_train import export_module, weights
from grf_train.torch_import import UnsupportedModel
from safetensors.torch import save_file
from support.cli import Ran, grf_train
from torch import nn

grf_rs = pytest.importorskip("grf_rs")

ROOT = Path(__file__).resolve().parents[2]


def relu_net(seed: int = 0) -> nn.Sequential:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(14, 32), nn.ReLU(), nn.Linear(32, 32), nn.ReLU(),
                         nn.Linear(32, 1)).eval()


def _cli(*args: str) -> Ran:
    return grf_train("export", *args)


def _console(*args: str) -> subprocess.CompletedProcess[str]:
    """The console entry point in a fresh interpreter (one test keeps this path covered)."""
    return subprocess.run([sys.executable, "-m", "grf_train.cli", "export", *args],
                          capture_output=True, text=True, cwd=ROOT)


def _torch(net: nn.Module, x: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        return net(torch.as_tensor(x, dtype=torch.float32)).numpy()[:, 0].astype(np.float64)


@pytest.mark.parametrize("how", ["script", "trace"])
def test_relu_torchscript_exports_exactly(tmp_path: Path, how: str) -> None:
    net = relu_net()
    ts = torch.jit.script(net) if how == "script" else torch.jit.trace(net, torch.zeros(1, 14))
    user = tmp_path / "USER.pt"
    ts.save(str(user))
    out = tmp_path / "M.safetensors"
    run = _console if how == "script" else _cli
    r = run("--torchscript", str(user), "--out", str(out), "--check", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["stage1_activation"] == "relu" and summary["reference"].startswith("the original")
    x = np.random.default_rng(3).normal(size=(3000, 14))
    got = grf_rs.Estimator(str(out)).stage1_rows(x)
    np.testing.assert_allclose(got, _torch(net, x), rtol=0, atol=1e-4)


def layer_norm_net() -> nn.Sequential:
    return nn.Sequential(nn.Linear(14, 32), nn.ReLU(), nn.Linear(32, 32), nn.LayerNorm(32),
                         nn.Linear(32, 1)).eval()


@pytest.mark.parametrize(
    ("net", "needle"),
    [
        (layer_norm_net(), "layer `3` (LayerNorm)"),
        (nn.Sequential(nn.Linear(14, 8), nn.GELU(), nn.Linear(8, 1)), "layer `1` (GELU)"),
        (nn.Sequential(nn.Linear(14, 8), nn.ReLU(), nn.Linear(8, 1), nn.ReLU()), "after the last Linear"),
        (nn.Sequential(nn.Linear(14, 8), nn.ReLU(), nn.Linear(8, 8), nn.Tanh(), nn.Linear(8, 1)),
         "mixed activations"),
    ],
)
def test_unsupported_layers_are_refused_by_name(tmp_path: Path, net: nn.Module, needle: str) -> None:
    user = tmp_path / "USER.pt"
    torch.jit.script(net.eval()).save(str(user))
    out = tmp_path / "M.safetensors"
    r = _cli("--torchscript", str(user), "--out", str(out))
    assert r.returncode == 1 and needle in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not out.exists()
    with pytest.raises(UnsupportedModel, match=needle.replace("(", r"\(").replace(")", r"\)")):
        export_module(net, tmp_path / "api.safetensors")
    assert not (tmp_path / "api.safetensors").exists()


def test_export_module_reads_an_in_process_module_and_checks_it(tmp_path: Path) -> None:
    class Custom(nn.Module):  # a forward of the user's own, not a Sequential
        def __init__(self) -> None:
            super().__init__()
            self.inp, self.hid, self.out = nn.Linear(14, 16), nn.Linear(16, 16), nn.Linear(16, 1)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.out(torch.tanh(self.hid(torch.tanh(self.inp(x)))))

    torch.manual_seed(2)
    net = Custom().eval()
    summary = export_module(net, tmp_path / "m.safetensors", features=weights.STAGE1_FEATURES)
    assert summary["stage1_activation"] == "tanh" and summary["stage1_max_rel_diff"] <= 1e-4
    x = np.random.default_rng(0).normal(size=(500, 14))
    got = grf_rs.Estimator(str(tmp_path / "m.safetensors")).stage1_rows(x)
    np.testing.assert_allclose(got, _torch(net, x), atol=1e-4)
    with pytest.raises(FileExistsError):
        export_module(net, tmp_path / "m.safetensors")


def test_exported_program_file(tmp_path: Path) -> None:
    net = relu_net(1)
    ep = torch.export.export(net, (torch.zeros(2, 14),))
    torch.export.save(ep, str(tmp_path / "m.pt2"))
    out = tmp_path / "M.safetensors"
    r = _cli("--exported", str(tmp_path / "m.pt2"), "--out", str(out), "--check", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["stage1_activation"] == "relu"
    # A decomposed program (addmm on transposed weights) reads the same.
    export_module(ep.run_decompositions(), tmp_path / "dec.safetensors")
    x = np.random.default_rng(1).normal(size=(200, 14))
    np.testing.assert_allclose(grf_rs.Estimator(str(tmp_path / "dec.safetensors")).stage1_rows(x),
                               _torch(net, x), atol=1e-4)


def test_state_dicts_need_the_activation(tmp_path: Path) -> None:
    net = relu_net(2)
    pt, st = tmp_path / "sd.pt", tmp_path / "sd.safetensors"
    torch.save(net.state_dict(), pt)
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(st))  # no "format"
    for src in (pt, st):
        out = tmp_path / f"{src.suffix[1:]}.safetensors"
        r = _cli("--state-dict", str(src), "--out", str(out))
        assert r.returncode == 1 and "--activation" in r.stderr and not out.exists(), r.stderr
        r = _cli("--state-dict", str(src), "--activation", "relu", "--sizes", "14,32,32,1",
                 "--out", str(out), "--check", "--json")
        assert r.returncode == 0, r.stderr
        x = np.random.default_rng(2).normal(size=(300, 14))
        np.testing.assert_allclose(grf_rs.Estimator(str(out)).stage1_rows(x), _torch(net, x), atol=1e-4)
    r = _cli("--state-dict", str(pt), "--activation", "relu", "--sizes", "14,16,1",
             "--out", str(tmp_path / "x.safetensors"))
    assert r.returncode == 1 and "given architecture is [14, 16, 1]" in r.stderr, r.stderr
    torch.save(layer_norm_net().state_dict(), tmp_path / "ln.pt")
    r = _cli("--state-dict", str(tmp_path / "ln.pt"), "--activation", "relu",
             "--out", str(tmp_path / "x.safetensors"))
    assert r.returncode == 1 and "layer `3`" in r.stderr and "LayerNorm" in r.stderr, r.stderr


def test_parameters_only_archive_needs_an_activation(tmp_path: Path) -> None:
    class Params(nn.Module):  # parameters only: nothing says which activation goes between
        def __init__(self) -> None:
            super().__init__()
            self.fc1, self.fc2 = nn.Linear(14, 8), nn.Linear(8, 1)

    # A ScriptModule compiled with no methods, as the authors' archive is.
    bare = torch.jit._recursive.create_script_module(Params(), lambda m: [])
    path = tmp_path / "bare.pt"
    bare.save(str(path))
    out = tmp_path / "m.safetensors"
    r = _cli("--torchscript", str(path), "--out", str(out))
    assert r.returncode == 1 and "parameters only" in r.stderr and not out.exists(), r.stderr
    r = _cli("--torchscript", str(path), "--activation", "relu", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    assert weights.read_metadata(out)["stage1.activation"] == "relu"


def test_check_fails_above_the_tolerance_and_force_keeps_the_old_file(tmp_path: Path) -> None:
    torch.manual_seed(4)
    swish = nn.Sequential(nn.Linear(14, 16), nn.SiLU(), nn.Linear(16, 1)).eval()
    user = tmp_path / "swish.pt"
    torch.jit.script(swish).save(str(user))
    out = tmp_path / "M.safetensors"
    relu_src = tmp_path / "relu.pt"
    torch.jit.script(relu_net()).save(str(relu_src))
    assert _cli("--torchscript", str(relu_src), "--out", str(out)).returncode == 0
    good = out.read_bytes()
    # The engine's fast swish is within about 1e-7 of torch's: a 1e-12 tolerance must fail.
    r = _cli("--torchscript", str(user), "--out", str(out), "--force", "--check", "--tolerance", "1e-12")
    assert r.returncode == 1 and "check failed" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert out.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["M.safetensors", "relu.pt", "swish.pt"]
    r = _cli("--torchscript", str(user), "--out", str(out), "--force", "--check", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["tolerance"] == 1e-4 and out.read_bytes() != good


def test_bad_width_lag_and_feature_json_write_nothing(tmp_path: Path) -> None:
    narrow = nn.Sequential(nn.Linear(10, 8), nn.ReLU(), nn.Linear(8, 1)).eval()
    src = tmp_path / "narrow.pt"
    torch.jit.script(narrow).save(str(src))
    out = tmp_path / "M.safetensors"
    wide = tmp_path / "wide.pt"
    torch.jit.script(relu_net()).save(str(wide))
    feats = dict(weights.STAGE1_FEATURES)
    cases = [
        (("--torchscript", str(src)), "the network takes 10"),
        (("--torchscript", str(wide), "--features", "{not json"), "not valid JSON"),
        (("--torchscript", str(wide), "--features", "[1, 2]"), "expected a JSON object"),
        (("--torchscript", str(wide), "--features", json.dumps({**feats, "lags_ms": [0, 20, 41],
                                                                 "period_ms": 2})),
         "not a multiple of period_ms"),
        (("--torchscript", str(wide), "--features", json.dumps({**feats, "lags_ms": [0, -20, 40]})),
         "stage1.features"),
        (("--torchscript", str(wide), "--features", json.dumps({**feats, "signals": ["q1", "qq"],
                                                                 "lags_ms": [0, 20, 40, 60, 80, 100]})),
         "unknown signal"),
    ]
    for args, needle in cases:
        r = _cli(*args, "--out", str(out))
        assert r.returncode == 1 and needle in r.stderr, (args, r.stderr)
        assert "Traceback" not in r.stderr and not out.exists(), r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["narrow.pt", "wide.pt"]
