"""Reading an ONNX MLP as the engine's network, exactly or not at all.

The graph must be one chain from its one input ``[N, in]`` to its one output ``[N, 1]`` of

* ``Gemm`` (``transA = 0``; ``transB``, ``alpha`` and ``beta`` folded into the weights), or
  ``MatMul`` by a constant matrix followed by ``Add`` of a constant bias (a ``MatMul`` alone
  is a layer without bias);
* the engine's activations between two layers: ``Relu``, ``Tanh``, ``Softsign``, and swish as
  ``Sigmoid`` then ``Mul`` by the same tensor (what torch writes for ``nn.SiLU``);
* ``Identity`` and ``Dropout`` (inference), passed through.

Weights come from initializers or ``Constant`` nodes. Any other node (LayerNormalization, Relu
after the last layer, a branch, ...) is refused with :class:`UnsupportedModel` naming the node
and its op. The reference ``grf-train export --from-onnx --check`` compares the written file
with is the ONNX file itself, run by onnxruntime.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from grf_train.torch_import import Imported, UnsupportedModel, _chain_to_mlp, _Op

#: ONNX activation ops by the format's activation name.
ACTIVATION_OPS = {"Relu": "relu", "Tanh": "tanh", "Softsign": "softsign"}
#: Ops passed through unchanged at inference.
PASS_OPS = ("Identity", "Dropout")


def _where(node: Any) -> str:
    return f"node {node.name or '(unnamed)'!r} (op {node.op_type})"


def _constants(graph: Any) -> dict[str, np.ndarray]:
    from onnx import numpy_helper

    out = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    for node in graph.node:
        if node.op_type == "Constant":
            for attr in node.attribute:
                if attr.name == "value":
                    out[node.output[0]] = numpy_helper.to_array(attr.t)
    return out


def _attrs(node: Any) -> dict[str, Any]:
    from onnx import helper

    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _const(consts: dict[str, np.ndarray], name: str, node: Any, what: str) -> np.ndarray:
    if name not in consts:
        raise UnsupportedModel(f"{_where(node)}: its {what} {name!r} is computed in the graph, "
                               "not a constant (the engine's layers have fixed weights)")
    return np.asarray(consts[name], dtype=np.float64)


def _linear(weight: np.ndarray, bias: np.ndarray, where: str) -> _Op:
    return _Op("linear", where, torch.as_tensor(weight, dtype=torch.float32),
               torch.as_tensor(bias, dtype=torch.float32))


def read_chain(model: Any, source: str) -> list[_Op]:
    """The layers of an ONNX ``ModelProto`` in order, or :class:`UnsupportedModel`."""
    graph = model.graph
    consts = _constants(graph)
    inputs = [i for i in graph.input if i.name not in consts]
    if len(inputs) != 1 or len(graph.output) != 1:
        raise UnsupportedModel(f"{source}: the graph has {len(inputs)} inputs and "
                               f"{len(graph.output)} outputs, an MLP has one of each "
                               f"(inputs {[i.name for i in inputs]})")
    nodes = [n for n in graph.node if n.op_type != "Constant"]
    consumers: dict[str, list[Any]] = {}
    for n in nodes:
        for name in n.input:
            consumers.setdefault(name, []).append(n)
    current, done, ops = inputs[0].name, set(), []
    target = graph.output[0].name
    while current != target:
        users = [n for n in consumers.get(current, []) if id(n) not in done]
        if not users:
            raise UnsupportedModel(f"{source}: tensor {current!r} reaches no node and is not "
                                   "the output")
        node = users[0]
        if node.op_type == "Sigmoid" and len(users) == 2 and users[1].op_type == "Mul":
            mul = users[1]
        elif node.op_type == "Mul" and len(users) == 2 and users[1].op_type == "Sigmoid":
            node, mul = users[1], users[0]
        elif len(users) > 1:
            raise UnsupportedModel(f"{source}: tensor {current!r} feeds {len(users)} nodes "
                                   f"({', '.join(_where(u) for u in users)}): a branch is not an MLP")
        else:
            mul = None
        op = node.op_type
        done.add(id(node))
        if op == "Gemm":
            a = _attrs(node)
            if a.get("transA", 0):
                raise UnsupportedModel(f"{_where(node)}: transA = 1 is not supported")
            if list(node.input[:1]) != [current]:
                raise UnsupportedModel(f"{_where(node)}: the layer input must be its first input")
            w = _const(consts, node.input[1], node, "weight")
            w = w if a.get("transB", 0) else w.T
            b = (_const(consts, node.input[2], node, "bias") if len(node.input) > 2 and node.input[2]
                 else np.zeros(w.shape[0]))
            b = np.broadcast_to(b.reshape(-1) if b.size > 1 else b.reshape(()), (w.shape[0],))
            ops.append(_linear(w * a.get("alpha", 1.0), b * a.get("beta", 1.0), _where(node)))
        elif op == "MatMul":
            if list(node.input[:1]) != [current]:
                raise UnsupportedModel(f"{_where(node)}: the layer input must be its first input")
            w = _const(consts, node.input[1], node, "weight").T
            bias = np.zeros(w.shape[0])
            nxt = [n for n in consumers.get(node.output[0], []) if n.op_type == "Add"]
            if len(consumers.get(node.output[0], [])) == 1 and nxt:
                add = nxt[0]
                other = [name for name in add.input if name != node.output[0]]
                if len(other) == 1 and other[0] in consts:
                    bias = np.broadcast_to(_const(consts, other[0], add, "bias").reshape(-1),
                                           (w.shape[0],))
                    done.add(id(add))
                    node = add
            ops.append(_linear(w, bias, _where(node)))
        elif mul is not None:
            if sorted(mul.input) != sorted([current, node.output[0]]):
                raise UnsupportedModel(f"{_where(mul)}: not x * Sigmoid(x) (swish)")
            done.add(id(mul))
            ops.append(_Op("swish", f"{_where(node)} * {_where(mul)} (swish)"))
            node = mul
        elif op in ACTIVATION_OPS:
            ops.append(_Op(ACTIVATION_OPS[op], _where(node)))
        elif op in PASS_OPS:
            pass
        else:
            raise UnsupportedModel(f"{source}: {_where(node)} is not supported (the engine runs "
                                   "Gemm / MatMul+Add layers with Relu, Tanh, Softsign or swish "
                                   "between them)")
        if len(node.output) < 1:
            raise UnsupportedModel(f"{source}: {_where(node)} has no output")
        current = node.output[0]
    left = [n for n in nodes if id(n) not in done]
    if left:
        raise UnsupportedModel(f"{source}: {_where(left[0])} is not on the path from the input "
                               "to the output")
    return ops


def reference(path: str | os.PathLike[str]) -> Any:
    """The ONNX file as a function of a ``[batch, in]`` tensor, run by onnxruntime."""
    from grf_train.onnx_export import session

    sess = session(path)
    name = sess.get_inputs()[0].name
    dtype = np.float64 if sess.get_inputs()[0].type == "tensor(double)" else np.float32

    def run(x: torch.Tensor) -> torch.Tensor:
        y = sess.run(None, {name: x.detach().cpu().numpy().astype(dtype)})[0]
        return torch.as_tensor(np.asarray(y, dtype=np.float64))

    return run


def load_onnx(path: str | os.PathLike[str]) -> Imported:
    """An ONNX MLP file as the engine's network, its reference the file run by onnxruntime."""
    import onnx

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such ONNX file")
    try:
        model = onnx.load(str(path))
        onnx.checker.check_model(model)
    except Exception as exc:  # onnx raises protobuf decode and validation errors alike
        raise ValueError(f"{path}: not a valid ONNX model ({str(exc).strip().splitlines()[0]})") from exc
    net = _chain_to_mlp(read_chain(model, str(path)), str(path))
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    info = {"source": str(path), "converted_from": "onnx", "source_sha256": digest,
            "onnx_producer": f"{model.producer_name} {model.producer_version}".strip()}
    return Imported(net, reference(path), "the original ONNX file, run by onnxruntime", info)
