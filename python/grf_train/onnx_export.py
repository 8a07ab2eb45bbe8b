"""The two-stage estimator as one stateless ONNX graph, checked against onnxruntime.

The graph computes what ``grf_rs.Estimator.update`` computes on one tick, with the histories
held by the caller (a C++ controller keeps a ring of its past stage-1 outputs):

==========================  ============  =====================================================
name                        type, shape   meaning
==========================  ============  =====================================================
``stage1_input`` (in)       f32 [N, F]    stage-1 feature row of this tick, physical units, in
                                          the column order of the ``stage1.features`` metadata
``stage1_history`` (in)     f32 [N, C-1]  the stage-1 outputs at ``t-(C-1)I .. t-I`` (N),
                                          oldest first (``bridge.features``: C = count, I =
                                          interval); absent without a bridge
``bridge_drift_state`` (in) f64 [N, 1]    the bridge's thermal state before this tick (0 when
                                          cold); only with a ``bridge.drift``
``stage1`` (out)            f32 [N, 1]    stage-1 estimate, N (normalisation, the physics prior
                                          and the output floor included)
``grf`` (out)               f32 [N, 1]    the bridged estimate, N (stance gate and drift
                                          correction included); absent without a bridge
``bridge_drift_state_next`` f64 [N, 1]    the thermal state after this tick, to feed back
(out)                                     next tick; only with a ``bridge.drift``
==========================  ============  =====================================================

A file holding only a bridge takes ``bridge_input`` (f32 [N, C], the window oldest first) and
gives ``grf``. The layouts are stored as the model's metadata (``stage1.features``,
``bridge.features``, ``bridge.drift``, as in docs/weights-format.md).

The networks run in float32 like grf-infer; the prior and the drift correction in float64, as
grf-infer computes them. :func:`write_onnx` builds the graph from the weights file that the
runtime loaded back, so both run the same numbers, and compares onnxruntime with grf-infer.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from grf_train import weights
from grf_train.atomic import atomic_path
from grf_train.prior import MIN_DET

#: ONNX operator set the graph is written for (axes of ReduceMin as an attribute).
OPSET = 17
#: Default largest allowed ``|onnxruntime - grf-infer| / max(1, |grf-infer|)``.
TOLERANCE = 1e-4
#: Rows of random input the onnxruntime check compares on, per stage.
CHECK_ROWS = 4000


class OnnxCheckFailed(ValueError):
    """onnxruntime's outputs differ from grf-infer's above the tolerance."""


class _Graph:
    """Nodes and initializers of a graph under construction, with fresh tensor names."""

    def __init__(self) -> None:
        self.nodes: list[Any] = []
        self.inits: list[Any] = []
        self._n = 0

    def name(self, stem: str) -> str:
        self._n += 1
        return f"{stem}_{self._n}"

    def const(self, stem: str, value: Any, dtype: Any = np.float32) -> str:
        from onnx import numpy_helper

        name = self.name(stem)
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(self, op_type: str, inputs: list[str], stem: str | None = None, *,
           out: str | None = None, **attrs: Any) -> str:
        from onnx import helper

        out = out or self.name(stem or op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], name=f"{op_type}_{out}", **attrs))
        return out


def _activation(g: _Graph, x: str, name: str) -> str:
    if name == "swish":
        return g.op("Mul", [x, g.op("Sigmoid", [x])], "swish")
    if name == "identity":
        return x
    return g.op({"relu": "Relu", "tanh": "Tanh", "softsign": "Softsign"}[name], [x])


def _mlp(g: _Graph, x: str, net: weights.Mlp, stage: str, out: str | None = None) -> str:
    """The network with its normalisation: ``[N, in]`` -> ``[N, 1]`` float32."""
    h = x
    if net.has_in_norm():
        h = g.op("Sub", [h, g.const(f"{stage}_in_mean", net.in_mean.numpy())])
        h = g.op("Div", [h, g.const(f"{stage}_in_std", net.in_std.numpy())])
    for i, layer in enumerate(net.layers):
        if i > 0:
            h = _activation(g, h, net.activation)
        w = layer.weight.detach().numpy().astype(np.float32)
        b = layer.bias.detach().numpy().astype(np.float32)
        last = i == len(net.layers) - 1 and not net.has_out_norm()
        h = g.op("Gemm", [h, g.const(f"{stage}_w{i}", w), g.const(f"{stage}_b{i}", b)],
                 f"{stage}_layer{i}", out=out if last else None, transB=1)
    if net.has_out_norm():
        h = g.op("Mul", [h, g.const(f"{stage}_out_std", net.out_std.numpy())])
        h = g.op("Add", [h, g.const(f"{stage}_out_mean", net.out_mean.numpy())], out=out)
    return h


def _column(g: _Graph, x: str, col: int) -> str:
    """Column ``col`` of ``[N, F]`` as ``[N, 1]`` float64."""
    c = g.op("Gather", [x, g.const("col", [col], np.int64)], "column", axis=1)
    return g.op("Cast", [c], "column64", to=11)


def _static_map(g: _Graph, x: str, prior: Any) -> str:
    """The stage-1 prior ``fz = (b tau1 - a tau2) / det`` (grf_train.prior), ``[N, 1]`` float64."""
    q1, q2, t1, t2 = (_column(g, x, c) for c in prior.cols)
    spec = prior.spec
    d64 = np.float64

    def k(v: float) -> str:
        return g.const("k", [v], d64)

    q12 = g.op("Add", [q1, q2])
    s1, c1 = g.op("Sin", [q1]), g.op("Cos", [q1])
    s12, c12 = g.op("Sin", [q12]), g.op("Cos", [q12])
    l2c12 = g.op("Mul", [k(spec["l2"]), c12])
    l2s12 = g.op("Mul", [k(spec["l2"]), s12])
    b = g.op("Add", [l2c12, k(spec["foot_radius"])])
    a = g.op("Add", [g.op("Mul", [k(spec["l1"]), c1]), b])
    c = g.op("Add", [g.op("Mul", [k(spec["l1"]), s1]), l2s12])
    det = g.op("Sub", [g.op("Mul", [a, l2s12]), g.op("Mul", [b, c])])
    small = g.op("Less", [g.op("Abs", [det]), k(MIN_DET)])
    signed = g.op("Where", [g.op("Less", [det, k(0.0)]), k(-MIN_DET), k(MIN_DET)])
    det = g.op("Where", [small, signed, det])
    num = g.op("Sub", [g.op("Mul", [b, t1]), g.op("Mul", [a, t2])])
    return g.op("Div", [num, det], "prior")


def _stage1(g: _Graph, x: str, net: weights.Mlp, out: str) -> None:
    y = _mlp(g, x, net, "stage1",
             out=None if (net.prior is not None or net.output_min is not None) else out)
    if net.prior is not None:
        y64 = g.op("Add", [g.op("Cast", [y], to=11), _static_map(g, x, net.prior)])
        y = g.op("Cast", [y64], to=1, out=None if net.output_min is not None else out)
    if net.output_min is not None:
        m = g.const("output_min", [float(net.output_min)])
        g.op("Where", [g.op("Less", [y, m]), m, y], out=out)


def _bridge(g: _Graph, window: str, newest: str, net: weights.Mlp, drift_in: str | None,
            period_ms: int) -> None:
    """``grf`` (and the drift state) from the window ``[N, C]`` whose last column is ``newest``."""
    gated = net.stance_min is not None
    y = _mlp(g, window, net, "bridge", out=None if (gated or net.drift is not None) else "grf")
    if net.drift is not None and drift_in is not None:
        d = net.drift
        x64 = g.op("Cast", [newest], to=11)
        u = g.op("Div", [g.op("Cast", [g.op("Max", [newest, g.const("zero", [0.0])])], to=11),
                         g.const("ref_n", [d.ref_n], np.float64)])
        rise = g.op("Sub", [g.op("Mul", [u, u]), drift_in])
        theta = g.op("Add", [drift_in, g.op("Mul", [g.const("alpha", [d.alpha(period_ms * 1e-3)],
                                                             np.float64), rise])],
                     out="bridge_drift_state_next")
        lin = g.op("Add", [g.op("Mul", [g.const("gain", [d.gain], np.float64),
                                        g.op("Sub", [x64, g.const("centre", [d.centre_n],
                                                                  np.float64)])]),
                           g.const("offset", [d.offset_n], np.float64)])
        y64 = g.op("Add", [g.op("Cast", [y], to=11), g.op("Mul", [theta, lin])])
        y = g.op("Cast", [y64], to=1, out=None if gated else "grf")
    if gated:
        low = g.op("ReduceMin", [window], "window_min", axes=[1], keepdims=1)
        closed = g.op("Less", [low, g.const("stance_min", [float(net.stance_min)])])
        g.op("Where", [closed, newest, y], out="grf")


def build(model: Mapping[str, Any]) -> Any:
    """The ONNX ``ModelProto`` of a model dict as :func:`grf_train.weights.load_model` returns
    it (stage 1 and/or bridge, with prior, floor, stance gate and drift)."""
    import onnx
    from onnx import TensorProto, helper

    s1, br = model.get("stage1"), model.get("bridge")
    if s1 is None and br is None:
        raise ValueError("the model holds neither stage 1 nor a bridge")
    g = _Graph()
    inputs, outputs = [], []
    f32, f64 = TensorProto.FLOAT, TensorProto.DOUBLE
    bspec = dict(model.get("bridge_features") or weights.BRIDGE_FEATURES)
    if s1 is not None:
        inputs.append(helper.make_tensor_value_info("stage1_input", f32, ["N", s1.sizes[0]]))
        outputs.append(helper.make_tensor_value_info("stage1", f32, ["N", 1]))
        _stage1(g, "stage1_input", s1, "stage1")
    drift_in = None
    if br is not None:
        count = int(br.sizes[0])
        if s1 is not None:
            if count > 1:
                inputs.append(helper.make_tensor_value_info("stage1_history", f32, ["N", count - 1]))
                window = g.op("Concat", ["stage1_history", "stage1"], "bridge_window", axis=1)
            else:
                window = "stage1"
            newest = "stage1"
        else:
            inputs.append(helper.make_tensor_value_info("bridge_input", f32, ["N", count]))
            window = "bridge_input"
            newest = g.op("Slice", [window, g.const("start", [count - 1], np.int64),
                                    g.const("end", [count], np.int64),
                                    g.const("axis", [1], np.int64)], "newest")
        if br.drift is not None:
            drift_in = "bridge_drift_state"
            inputs.append(helper.make_tensor_value_info(drift_in, f64, ["N", 1]))
        outputs.append(helper.make_tensor_value_info("grf", f32, ["N", 1]))
        if br.drift is not None:
            outputs.append(helper.make_tensor_value_info("bridge_drift_state_next", f64, ["N", 1]))
        _bridge(g, window, newest, br, drift_in, int(bspec.get("period_ms", 1)))
    graph = helper.make_graph(g.nodes, "grf_two_stage", inputs, outputs, g.inits)
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="grf-train", doc_string=__doc__.split("\n\n")[0])
    proto.ir_version = 8
    meta = {"format": "grf-onnx/1"}
    if s1 is not None:
        meta["stage1.features"] = json.dumps(dict(model.get("stage1_features") or weights.STAGE1_FEATURES))
    if br is not None:
        meta["bridge.features"] = json.dumps(bspec)
        if br.drift is not None:
            meta["bridge.drift"] = json.dumps(br.drift.to_json())
    if model.get("info"):
        meta["info"] = json.dumps(model["info"], default=str)
    helper.set_model_props(proto, meta)
    onnx.checker.check_model(proto, full_check=True)
    return proto


def session(model: str | os.PathLike[str] | bytes) -> Any:
    """An onnxruntime CPU session on one thread (a path or serialised model bytes)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    src = model if isinstance(model, bytes) else str(model)
    return ort.InferenceSession(src, opts, providers=["CPUExecutionProvider"])


def _diff(got: np.ndarray, want: np.ndarray) -> tuple[float, float]:
    """Max ``|got - want|`` and max ``|got - want| / max(1, |want|)`` (non-finite: inf)."""
    d = np.abs(np.asarray(got, dtype=np.float64).reshape(-1) - np.asarray(want, dtype=np.float64).reshape(-1))
    d[~np.isfinite(d)] = np.inf
    return float(np.max(d)), float(np.max(d / np.maximum(1.0, np.abs(np.asarray(want).reshape(-1)))))


def _bridge_feeds(y: np.ndarray, spec: Mapping[str, Any], drift: Any, fused: bool
                  ) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """Feeds of the bridge part for the stage-1 series ``y`` (and the drift state after each
    tick, as grf-infer advances it from a cold start)."""
    w = weights.bridge_features(y, spec).astype(np.float32)
    feeds = {"stage1_history": w[:, :-1], "stage1": w[:, -1:]} if fused else {"bridge_input": w}
    if not fused or w.shape[1] == 1:
        feeds.pop("stage1_history", None)
    theta = None
    if drift is not None:
        theta = drift.state(y)
        feeds["bridge_drift_state"] = np.concatenate([[0.0], theta[:-1]]).reshape(-1, 1)
    return feeds, theta


def compare_onnx(onnx_path: str | os.PathLike[str], weights_path: str | os.PathLike[str],
                 rows: int = CHECK_ROWS) -> dict[str, float]:
    """onnxruntime on the ONNX file against grf-infer on the weights file it was built from.

    ``stage1`` and ``two_stage`` (the whole graph): on ``rows`` standard-normal feature rows, the
    bridge's history being grf-infer's stage-1 outputs of the rows before; ``bridge``: the
    bridge part alone on a ``rows``-tick random walk of stage-1 outputs around 40 N (where the
    stance gate is open). Returns ``onnx_{stage}_max_abs_diff`` / ``onnx_{stage}_max_rel_diff``
    (relative: ``/ max(1, |grf-infer|)``) and, with a drift, ``onnx_drift_state_max_abs_diff``.
    """
    import grf_rs
    import onnx
    from onnx.utils import Extractor

    from grf_train.exporting import _inputs

    est = grf_rs.Estimator(str(weights_path))
    loaded = weights.load_model(weights_path)
    s1, br = loaded["stage1"], loaded["bridge"]
    spec = loaded["bridge_features"] or weights.BRIDGE_FEATURES
    drift = getattr(br, "drift", None)
    proto = onnx.load(str(onnx_path))
    out: dict[str, float] = {}
    names = ["grf", "bridge_drift_state_next"] if drift is not None else ["grf"]

    def record(stage: str, res: list[np.ndarray], want: np.ndarray, theta: np.ndarray | None) -> None:
        out[f"onnx_{stage}_max_abs_diff"], out[f"onnx_{stage}_max_rel_diff"] = _diff(res[0], want)
        if theta is not None:
            key = "onnx_drift_state_max_abs_diff"
            out[key] = max(out.get(key, 0.0), _diff(res[1], theta)[0])

    if s1 is not None:
        x = _inputs(rows, int(s1.sizes[0]))
        y = np.asarray(est.stage1_rows(x), dtype=np.float64)
        feeds: dict[str, np.ndarray] = {"stage1_input": x.astype(np.float32)}
        theta = None
        if br is not None:
            bfeeds, theta = _bridge_feeds(y, spec, drift, fused=True)
            feeds.update({k: v for k, v in bfeeds.items() if k != "stage1"})
        res = session(proto.SerializeToString()).run(None, feeds)
        out["onnx_stage1_max_abs_diff"], out["onnx_stage1_max_rel_diff"] = _diff(res[0], y)
        if br is not None:
            record("two_stage", res[1:], np.asarray(est.bridge_series(y)), theta)
    if br is not None:
        rng = np.random.default_rng(1)
        walk = (40.0 + np.cumsum(rng.normal(scale=0.5, size=rows))).astype(np.float32).astype(np.float64)
        bfeeds, theta = _bridge_feeds(walk, spec, drift, fused=s1 is not None)
        part = proto
        if s1 is not None:
            part = Extractor(proto).extract_model(list(bfeeds), names)
        res = session(part.SerializeToString()).run(names, bfeeds)
        record("bridge", res, np.asarray(est.bridge_series(walk)), theta)
    return out


def write_onnx(
    out: str | os.PathLike[str],
    model: Mapping[str, Any],
    references: Mapping[str, Any] | None = None,
    *,
    force: bool = False,
    check: bool = True,
    tolerance: float = TOLERANCE,
    rows: int = CHECK_ROWS,
) -> dict[str, Any]:
    """Write ``model`` (a :func:`grf_train.weights.load_model` dict) as ONNX to ``out``.

    The weights are first written as ``grf-mlp/1`` to a temporary file and loaded back through
    the runtime (refusing what it refuses); with ``check`` that file is compared with
    ``references`` (the original model, :func:`grf_train.exporting.write_checked`) and the ONNX
    file, run by onnxruntime, with grf-infer on ``rows`` inputs per stage: above ``tolerance``
    of ``|difference| / max(1, |reference|)`` :class:`OnnxCheckFailed` (or
    :class:`grf_train.exporting.CheckFailed`) is raised and nothing is written. An existing
    ``out`` is replaced only with ``force``, and only by a file that passed.
    """
    import tempfile

    import onnx

    from grf_train import exporting

    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"{out}: an ONNX file is named *.onnx (without --onnx, --out "
                         "*.safetensors writes the runtime's format)")
    if out.exists() and not force:
        raise FileExistsError(f"{out} exists (use --force to overwrite)")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number, got {tolerance}")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.", dir=out.parent) as tmpdir:
        st = Path(tmpdir) / "model.safetensors"
        summary = exporting.write_checked(st, model, references, force=True,
                                          tolerance=tolerance if check else None, rows=rows)
        proto = build(weights.load_model(st))
        with atomic_path(out, suffix=".onnx") as tmp:
            onnx.save(proto, str(tmp))
            try:
                session(tmp)
            except Exception as exc:  # onnxruntime's own error types
                raise ValueError(f"{out}: not written, onnxruntime refuses it: "
                                 f"{weights.first_line(exc)}") from exc
            if check:
                figures = compare_onnx(tmp, st, rows)
                summary.update(figures)
                summary["onnx_tolerance"] = tolerance
                bad = {k: v for k, v in figures.items() if k.endswith("rel_diff") and not v <= tolerance}
                if bad:
                    worst = ", ".join(f"{k} {v:.3g}" for k, v in bad.items())
                    raise OnnxCheckFailed(
                        f"{out}: check failed, onnxruntime differs from grf-infer by {worst} > "
                        f"tolerance {tolerance:g} (|onnxruntime - grf-infer| / max(1, |grf-infer|) "
                        f"on {rows} rows); nothing was written")
            if out.exists() and not force:
                raise FileExistsError(f"{out} exists (use --force to overwrite)")
            size = tmp.stat().st_size
    summary["out"] = str(out)
    summary["format"] = "onnx"
    summary["bytes"] = size
    summary["onnx_inputs"] = [i.name for i in proto.graph.input]
    summary["onnx_outputs"] = [o.name for o in proto.graph.output]
    return summary
