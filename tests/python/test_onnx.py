"""ONNX out and in: ``grf-train export --onnx`` writes the two-stage estimator as one stateless
graph that onnxruntime runs as grf-infer does (checked, refused above the tolerance, a good
target kept), and ``--from-onnx`` reads an ONNX MLP of the supported layers or refuses the node."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from grf_train import onnx_export, onnx_import, prior, weights
from grf_train.drift import ThermalDrift
from grf_train.torch_import import UnsupportedModel
from support.cli import Ran, grf_train
from torch import nn

grf_rs = pytest.importorskip("grf_rs")
onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args: str) -> Ran:
    return grf_train("export", *args)


def _console(*args: str) -> subprocess.CompletedProcess[str]:
    """The console entry point in a fresh interpreter (the acceptance form's path)."""
    return subprocess.run([sys.executable, "-m", "grf_train.cli", "export", *args],
                          capture_output=True, text=True, cwd=ROOT)


def two_stage(path: Path, drift: bool = True) -> Path:
    """A two-stage file with every run-time feature: normalisation, prior, floor, stance gate,
    drift correction."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    s1 = weights.Mlp([14, 32, 32, 1], "swish")
    s1.set_norm(in_mean=rng.normal(size=14) * 0.1, in_std=np.full(14, 1.5), out_mean=[20.0],
                out_std=[5.0])
    s1.prior = prior.StaticMap(prior.spec_for(grf_rs.Robot.authors()), weights.STAGE1_FEATURES)
    s1.output_min = 0.0
    br = weights.Mlp([20, 8, 8, 1], "tanh")
    br.set_norm(in_mean=np.full(20, 40.0), in_std=np.full(20, 10.0), out_mean=[40.0],
                out_std=[10.0])
    br.stance_min = 4.6
    if drift:
        br.drift = ThermalDrift(tau_s=0.2, ref_n=40.0, gain=-0.05, offset_n=-1.0, centre_n=42.0)
    weights.save_model(path, stage1=s1, bridge=br)
    return path


def test_two_stage_onnx_checked_against_onnxruntime(tmp_path: Path) -> None:
    src = two_stage(tmp_path / "two.safetensors")
    out = tmp_path / "two.onnx"
    r = _console("--weights", str(src), "--onnx", "--out", str(out), "--check", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["format"] == "onnx" and s["onnx_tolerance"] == 1e-4
    assert s["onnx_inputs"] == ["stage1_input", "stage1_history", "bridge_drift_state"]
    for stage in ("stage1", "two_stage", "bridge"):
        assert s[f"onnx_{stage}_max_rel_diff"] <= 1e-4, stage
    assert s["onnx_drift_state_max_abs_diff"] < 1e-6
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert json.loads(meta["stage1.features"]) == weights.STAGE1_FEATURES
    assert json.loads(meta["bridge.drift"])["tau_s"] == 0.2


def test_onnx_as_a_controller_runs_it_equals_estimator_update(tmp_path: Path) -> None:
    """One graph call per tick, the caller holding the stage-1 history and the drift state: the
    same estimates as ``grf_rs.Estimator.update``, through the stance gate opening and closing."""
    src = two_stage(tmp_path / "two.safetensors")
    out = tmp_path / "two.onnx"
    assert _cli("--weights", str(src), "--onnx", "--out", str(out)).returncode == 0
    n = 1500
    t = np.arange(n) * 1e-3
    cols = {"q1": 0.8 + 0.2 * np.sin(7 * t), "q2": -1.6 + 0.3 * np.sin(5 * t),
            "dq1": 1.4 * np.cos(7 * t), "dq2": 1.5 * np.cos(5 * t),
            "tau1": 3.0 * np.sin(3 * t), "tau2": -4.0 + 6.0 * np.sin(2 * t)}
    est = grf_rs.Estimator(str(src))
    want = np.array([est.update(*(float(cols[k][i]) for k in ("q1", "q2", "dq1", "dq2", "tau1", "tau2")))[:2]
                     for i in range(n)])
    rows = weights.stage1_features(cols).astype(np.float32)
    sess = onnx_export.session(out)
    spec = weights.BRIDGE_FEATURES
    step = spec["interval_ms"] // spec["period_ms"]
    span = (spec["count"] - 1) * step
    past = np.zeros(span, dtype=np.float32)  # ring of the stage-1 outputs t-span .. t-1
    theta = np.zeros((1, 1))
    got = np.zeros((n, 2))
    for i in range(n):
        if i == 0:  # histories pre-filled with the first sample, as grf-infer does
            y0 = sess.run(["stage1"], {"stage1_input": rows[:1], "stage1_history": np.zeros((1, 19), np.float32),
                                       "bridge_drift_state": theta})[0]
            past[:] = y0[0, 0]
        hist = past[::step][None, :]
        s1, grf, theta = sess.run(None, {"stage1_input": rows[i:i + 1], "stage1_history": hist,
                                         "bridge_drift_state": theta})
        past = np.roll(past, -1)
        past[-1] = s1[0, 0]
        got[i] = s1[0, 0], grf[0, 0]
    np.testing.assert_allclose(got[:, 0], want[:, 0], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(got[:, 1], want[:, 1], rtol=1e-5, atol=1e-4)
    open_ = got[:, 1] != got[:, 0]
    assert 0.05 < open_.mean() < 0.95, "the test should pass through both states of the gate"


def test_onnx_check_fails_above_tolerance_and_keeps_the_target(tmp_path: Path) -> None:
    src = two_stage(tmp_path / "two.safetensors", drift=False)
    out = tmp_path / "two.onnx"
    out.write_bytes(b"a good old file")
    r = _cli("--weights", str(src), "--onnx", "--out", str(out), "--check", "--force",
             "--tolerance", "1e-12")
    assert r.returncode == 1
    assert "onnxruntime differs from grf-infer" in r.stderr or "differs from the original" in r.stderr
    assert out.read_bytes() == b"a good old file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two.onnx", "two.safetensors"]


def test_onnx_output_name_must_match_the_flag(tmp_path: Path) -> None:
    src = two_stage(tmp_path / "two.safetensors", drift=False)
    r = _cli("--weights", str(src), "--onnx", "--out", str(tmp_path / "M.safetensors"))
    assert r.returncode == 1 and "*.onnx" in r.stderr
    r = _cli("--weights", str(src), "--out", str(tmp_path / "M.onnx"))
    assert r.returncode == 1 and "--onnx" in r.stderr
    assert not (tmp_path / "M.onnx").exists() and not (tmp_path / "M.safetensors").exists()


def _torch_onnx(net: nn.Module, path: Path) -> Path:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (torch.zeros(1, 14),), str(path), dynamo=False, input_names=["x"],
                          output_names=["y"], dynamic_axes={"x": {0: "N"}, "y": {0: "N"}})
    return path


@pytest.mark.parametrize("act", [nn.ReLU, nn.SiLU, nn.Tanh])
def test_import_torch_onnx_mlp_equals_torch(tmp_path: Path, act: type[nn.Module]) -> None:
    torch.manual_seed(1)
    net = nn.Sequential(nn.Linear(14, 32), act(), nn.Linear(32, 32), act(), nn.Linear(32, 1)).eval()
    src = _torch_onnx(net, tmp_path / "user.onnx")
    out = tmp_path / "M.safetensors"
    r = _cli("--from-onnx", str(src), "--out", str(out), "--check", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["reference"].startswith("the original ONNX file") and s["stage1_max_rel_diff"] <= 1e-4
    x = np.random.default_rng(3).normal(size=(2000, 14))
    with torch.inference_mode():
        want = net(torch.as_tensor(x, dtype=torch.float32)).numpy()[:, 0]
    np.testing.assert_allclose(grf_rs.Estimator(str(out)).stage1_rows(x), want, rtol=0, atol=1e-4)


def _mlp_graph(path: Path, *, matmul: bool, extra: str | None = None) -> Path:
    """A 14-16-1 MLP built by hand: MatMul+Add or Gemm (transB 0, alpha, beta), Softsign."""
    rng = np.random.default_rng(2)
    w0, b0 = rng.normal(size=(14, 16)).astype(np.float32), rng.normal(size=16).astype(np.float32)
    w1, b1 = rng.normal(size=(16, 1)).astype(np.float32), rng.normal(size=1).astype(np.float32)
    inits = [numpy_helper.from_array(a, n) for a, n in ((w0, "w0"), (b0, "b0"), (w1, "w1"), (b1, "b1"))]
    if matmul:
        nodes = [helper.make_node("MatMul", ["x", "w0"], ["m0"], name="fc0"),
                 helper.make_node("Add", ["b0", "m0"], ["h0"], name="fc0_bias")]
    else:
        nodes = [helper.make_node("Gemm", ["x", "w0", "b0"], ["h0"], name="fc0", alpha=0.5, beta=2.0)]
    nodes.append(helper.make_node("Softsign", ["h0"], ["a0"], name="act0"))
    nodes.append(helper.make_node("Gemm", ["a0", "w1", "b1"], ["y" if extra is None else "z"], name="fc1"))
    if extra == "Relu":
        nodes.append(helper.make_node("Relu", ["z"], ["y"], name="final_relu"))
    elif extra == "LayerNormalization":
        inits += [numpy_helper.from_array(np.ones(1, np.float32), "g")]
        nodes.append(helper.make_node("LayerNormalization", ["z", "g"], ["y"], name="norm"))
    graph = helper.make_graph(nodes, "mlp", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 14])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["N", 1])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


@pytest.mark.parametrize("matmul", [True, False])
def test_import_hand_built_graph_checked_against_onnxruntime(tmp_path: Path, matmul: bool) -> None:
    src = _mlp_graph(tmp_path / "m.onnx", matmul=matmul)
    out = tmp_path / "M.safetensors"
    r = _cli("--from-onnx", str(src), "--out", str(out), "--check", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["stage1_activation"] == "softsign"
    x = np.random.default_rng(4).normal(size=(500, 14))
    want = onnx_export.session(src).run(None, {"x": x.astype(np.float32)})[0][:, 0]
    np.testing.assert_allclose(grf_rs.Estimator(str(out)).stage1_rows(x), want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("extra, named", [("Relu", "final_relu"), ("LayerNormalization", "norm")])
def test_import_refuses_naming_the_node(tmp_path: Path, extra: str, named: str) -> None:
    src = _mlp_graph(tmp_path / "m.onnx", matmul=False, extra=extra)
    out = tmp_path / "M.safetensors"
    r = _cli("--from-onnx", str(src), "--out", str(out))
    assert r.returncode == 1
    assert f"node '{named}' (op {extra})" in r.stderr, r.stderr
    assert not out.exists()


def test_import_refuses_torch_layernorm(tmp_path: Path) -> None:
    net = nn.Sequential(nn.Linear(14, 32), nn.ReLU(), nn.LayerNorm(32), nn.Linear(32, 1)).eval()
    with pytest.raises(UnsupportedModel, match="LayerNormalization"):
        onnx_import.load_onnx(_torch_onnx(net, tmp_path / "ln.onnx"))


def test_import_refuses_a_file_that_is_not_onnx(tmp_path: Path) -> None:
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x00not a protobuf at all")
    r = _cli("--from-onnx", str(bad), "--out", str(tmp_path / "M.safetensors"))
    assert r.returncode == 1 and "not a valid ONNX model" in r.stderr


def test_stage1_onnx_round_trips(tmp_path: Path) -> None:
    """A stage-1 network without normalisation exports as plain Gemm/swish and imports back."""
    torch.manual_seed(5)
    src = tmp_path / "s1.safetensors"
    weights.save_model(src, stage1=weights.Mlp([14, 16, 16, 1], "swish"))
    r = _cli("--weights", str(src), "--onnx", "--out", str(tmp_path / "s1.onnx"), "--check")
    assert r.returncode == 0, r.stderr
    back = tmp_path / "back.safetensors"
    r = _cli("--from-onnx", str(tmp_path / "s1.onnx"), "--out", str(back), "--check")
    assert r.returncode == 0, r.stderr
    x = np.random.default_rng(6).normal(size=(300, 14))
    np.testing.assert_allclose(grf_rs.Estimator(str(back)).stage1_rows(x),
                               grf_rs.Estimator(str(src)).stage1_rows(x), rtol=0, atol=1e-6)
