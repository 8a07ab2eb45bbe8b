"""Reading a user's torch model as the engine's network, exactly or not at all.

The engine runs one kind of network (:class:`grf_train.weights.Mlp`): Linear layers with one
activation (swish, tanh, relu, softsign or none) between every two of them and none after the
last. This module reads the layers *and the activations* from the model itself, so nothing is
assumed:

* a TorchScript archive or ``ScriptModule``: its inlined ``forward`` graph;
* an ``nn.Module`` in this process: the graph ``torch.export`` traces from it;
* an ``ExportedProgram`` (``torch.export.export``, or ``torch.export.load`` of a ``.pt2``);
* a ``state_dict`` (a ``torch.save`` dict or a plain safetensors file): it holds no graph, so
  the activation is given by the caller and the Linear layers are taken in key order.

Anything else on the path from input to output (LayerNorm, BatchNorm, GELU, a residual add, an
activation after the last layer, two different activations) is refused with a
:class:`UnsupportedModel` naming the layer. Dropout is accepted as the identity (inference).

Each reader returns an :class:`Imported`: the rebuilt ``Mlp``, and ``reference``, the original
model's own forward on a ``[batch, in]`` tensor, which ``grf-train export --check`` compares the
written file against.
"""

from __future__ import annotations

import hashlib
import re
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from grf_train.weights import Mlp, first_line

#: Graph ops of an activation, by the format's activation name.
ACTIVATION_OPS: dict[str, str] = {"relu": "relu", "relu_": "relu", "silu": "swish", "silu_": "swish",
                                  "tanh": "tanh", "tanh_": "tanh", "softsign": "softsign"}
#: Graph ops passed through unchanged at inference.
PASS_OPS = ("dropout", "dropout_", "feature_dropout", "alpha_dropout", "contiguous", "clone",
            "detach", "alias")
#: The torch layer behind an unsupported graph op, for the error message.
LAYER_OF_OP: dict[str, str] = {
    "layer_norm": "LayerNorm", "native_layer_norm": "LayerNorm", "batch_norm": "BatchNorm",
    "_native_batch_norm_legit_no_training": "BatchNorm", "group_norm": "GroupNorm",
    "instance_norm": "InstanceNorm", "gelu": "GELU", "sigmoid": "Sigmoid", "elu": "ELU",
    "leaky_relu": "LeakyReLU", "hardtanh": "Hardtanh", "relu6": "ReLU6", "softplus": "Softplus",
    "mish": "Mish", "hardswish": "Hardswish", "selu": "SELU", "celu": "CELU", "prelu": "PReLU",
    "conv1d": "Conv1d", "lstm": "LSTM", "gru": "GRU", "add": "an addition (residual?)",
    "mul": "a multiplication", "sub": "a subtraction", "div": "a division",
}
#: Layers :func:`from_sequential` accepts, by class.
MODULE_ACTIVATIONS: dict[type[nn.Module], str] = {nn.ReLU: "relu", nn.SiLU: "swish", nn.Tanh: "tanh",
                                                  nn.Softsign: "softsign"}
#: TorchScript archives that hold parameters only (no ``forward``), whose forward is documented:
#: sha256 -> (activation, where it is documented).
KNOWN_ARCHIVES: dict[str, tuple[str, str]] = {
    "bd2f830e833fb5bdfdbb3387181a37011842e62791d47a54350eb87659ca0afd": (
        "swish", "An & Lee stage-1 model 1 (shared/peer/README.md: x = fc1(x); x = fc_i(silu(x)))"),
}


class UnsupportedModel(ValueError):
    """A model the engine cannot run exactly; the message names the layer."""


@dataclass
class Imported:
    """A model read as the engine's network.

    ``net``: the rebuilt network; ``reference``: the original model's forward on ``[batch, in]``
    float32 inputs, returning ``[batch, 1]`` (or ``[batch]``); ``reference_kind``: what the
    reference is (the original model, or a rebuild when the source holds no forward);
    ``info``: provenance for the weights file.
    """

    net: Mlp
    reference: Callable[[torch.Tensor], torch.Tensor]
    reference_kind: str
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Op:
    kind: str  # "linear" or an activation name of the format
    where: str  # the layer, for messages
    weight: torch.Tensor | None = None
    bias: torch.Tensor | None = None


def _chain_to_mlp(ops: list[_Op], source: str) -> Mlp:
    """The Mlp of ``Linear (act Linear)*`` with one activation throughout, or a refusal."""
    if not ops or ops[0].kind != "linear":
        first = ops[0].where if ops else "nothing"
        raise UnsupportedModel(f"{source}: the first layer must be Linear, found {first} "
                               "(the engine's network starts with a Linear layer)")
    if ops[-1].kind != "linear":
        raise UnsupportedModel(f"{source}: {ops[-1].where} after the last Linear layer is not "
                               "supported (the engine's output layer is linear)")
    linears = [op for op in ops if op.kind == "linear"]
    between: list[list[_Op]] = [[]]
    for op in ops[1:]:
        if op.kind == "linear":
            between.append([])
        else:
            between[-1].append(op)
    between = between[:-1] if not between[-1] else between
    acts: set[str] = set()
    for gap in between:
        if len(gap) > 1:
            raise UnsupportedModel(f"{source}: {gap[0].where} then {gap[1].where} between two "
                                   "Linear layers (the engine applies one activation)")
        acts.add(gap[0].kind if gap else "identity")
    if len(acts) > 1:
        raise UnsupportedModel(f"{source}: mixed activations {sorted(acts)} (the engine applies "
                               "the same activation between every two Linear layers)")
    activation = acts.pop() if acts else "identity"
    sizes = [int(linears[0].weight.shape[1])] + [int(op.weight.shape[0]) for op in linears]
    for i, (a, b) in enumerate(zip(linears[:-1], linears[1:], strict=True)):
        if int(b.weight.shape[1]) != int(a.weight.shape[0]):
            raise UnsupportedModel(f"{source}: {b.where} takes {b.weight.shape[1]} inputs, "
                                   f"{a.where} gives {a.weight.shape[0]} (layer {i + 1})")
    if sizes[-1] != 1:
        raise UnsupportedModel(f"{source}: the last Linear layer ({linears[-1].where}) has "
                               f"{sizes[-1]} outputs; the estimator's network has 1 (N)")
    net = Mlp(sizes, activation)
    with torch.no_grad():
        for layer, op in zip(net.layers, linears, strict=True):
            layer.weight.copy_(op.weight.detach().to(torch.float32))
            if op.bias is None:
                layer.bias.zero_()
            else:
                layer.bias.copy_(op.bias.detach().to(torch.float32).reshape(-1))
    net.eval()
    return net


def _op_name(kind: str) -> str:
    """``aten::relu`` / ``aten.relu.default`` -> ``relu``."""
    name = kind.split("::")[-1]
    parts = name.split(".")
    return parts[1] if len(parts) >= 2 and parts[0] == "aten" else parts[0]


def _refuse(source: str, op: str, where: str) -> UnsupportedModel:
    layer = LAYER_OF_OP.get(op)
    what = where if layer is None or layer in where else f"{where}, {layer}"
    return UnsupportedModel(f"{source}: {what} is not supported by grf-infer (op {op}; it runs "
                            "Linear layers with ReLU, SiLU/swish, Tanh, Softsign or no "
                            "activation between them)")


# --- TorchScript ---------------------------------------------------------------------------

def _ts_where(node: Any) -> str | None:
    """``layer `0.1` (GELU)`` from an inlined node's module hierarchy ``0(Sequential).1(GELU)``."""
    try:
        hier = node.getModuleHierarchy()
    except (AttributeError, RuntimeError):
        return None
    parts = [(name, typ) for name, typ in re.findall(r"([^.()]+)\(([^()]*)\)", hier or "")
             if not name.startswith("UNKNOWN")]
    if not parts:
        return None
    return f"layer `{'.'.join(p for p, _ in parts)}` ({parts[-1][1]})"


def _ts_chain(module: torch.jit.ScriptModule, source: str) -> list[_Op]:
    graph = module.graph.copy()
    torch._C._jit_pass_inline(graph)
    inputs = list(graph.inputs())
    if len(inputs) != 2:
        raise UnsupportedModel(f"{source}: forward takes {len(inputs) - 1} inputs; the "
                               "estimator's network takes one [batch, features] tensor")
    objects: dict[str, Any] = {inputs[0].debugName(): module}
    owner: dict[str, str] = {inputs[0].debugName(): "the model"}
    current = inputs[1].debugName()
    chain_values = {current}
    ops: list[_Op] = []
    for node in graph.nodes():
        kind = node.kind()
        ins = [v.debugName() for v in node.inputs()]
        outs = [v.debugName() for v in node.outputs()]
        if kind == "prim::GetAttr":
            parent = objects.get(ins[0])
            name = node.s("name")
            if parent is not None and outs:
                objects[outs[0]] = getattr(parent, name, None)
                owner[outs[0]] = f"{owner.get(ins[0], '?')}.{name}".replace("the model.", "")
                typ = str(node.output().type())
                if ".modules." in typ:
                    owner[outs[0]] = f"layer `{owner[outs[0]]}` ({typ.rsplit('.', 1)[-1]})"
            continue
        if kind == "prim::Constant":
            continue
        uses = [v for v in ins if v in chain_values]
        if not uses:
            continue
        where = _ts_where(node) or next((owner[v] for v in ins if v in owner and
                                         owner[v].startswith("layer")), None)
        where = where or f"graph node {outs[0] if outs else kind}"
        op = _op_name(kind)
        if uses != [current] or ins[0] != current:
            raise _refuse(source, op, where)
        if op == "linear":
            w, b = objects.get(ins[1]), objects.get(ins[2]) if len(ins) > 2 else None
            if not isinstance(w, torch.Tensor):
                raise UnsupportedModel(f"{source}: linear at {where} with a weight that is not a "
                                       "parameter of the model")
            ops.append(_Op("linear", where, w, b if isinstance(b, torch.Tensor) else None))
        elif op in ACTIVATION_OPS:
            ops.append(_Op(ACTIVATION_OPS[op], where))
        elif op not in PASS_OPS:
            raise _refuse(source, op, where)
        current = outs[0]
        chain_values.add(current)
    out = [v.debugName() for v in graph.outputs()]
    if out != [current]:
        raise UnsupportedModel(f"{source}: forward does not return its last layer's output "
                               "alone (a tuple, or a value computed off the layer chain)")
    return ops


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def from_torchscript(path: str | Path, activation: str | None = None) -> Imported:
    """Read a TorchScript archive. Its ``forward`` graph gives the layers and activations
    (``activation``, if given, must agree); an archive of parameters only (no ``forward``) needs
    ``activation`` unless it is one of :data:`KNOWN_ARCHIVES`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such TorchScript file")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # torch.jit is deprecated, still the format
        try:
            scripted = torch.jit.load(str(path), map_location="cpu")
        except RuntimeError as exc:
            raise ValueError(f"{path}: not a TorchScript archive ({first_line(exc)})") from exc
    scripted.eval()
    try:
        scripted.graph  # noqa: B018 - raises without a forward method
        has_forward = True
    except RuntimeError:
        has_forward = False
    if has_forward:
        imported = from_script_module(scripted, str(path))
        if activation is not None and activation != imported.net.activation:
            raise UnsupportedModel(f"{path}: --activation {activation} given, but the model's "
                                   f"forward applies {imported.net.activation}")
        return imported
    known = KNOWN_ARCHIVES.get(_sha256(path))
    if activation is None and known is None:
        raise UnsupportedModel(f"{path}: the archive holds parameters only (no forward), so "
                               "its activation cannot be read from it: give --activation")
    act, note = (activation, "given by the caller") if activation is not None else known
    imported = from_state_dict(scripted.state_dict(), act, source=str(path), order="insertion")
    imported.info = {"source": str(path), "converted_from": "torchscript (parameters only)",
                     "activation_from": note}
    imported.reference_kind = f"rebuilt from the parameters (activation {note})"
    return imported


def from_script_module(module: torch.jit.ScriptModule, source: str = "ScriptModule") -> Imported:
    """Read a ``ScriptModule`` (scripted or traced) from its inlined forward graph."""
    module.eval()
    net = _chain_to_mlp(_ts_chain(module, source), source)
    return Imported(net, module, "the original TorchScript forward",
                    {"source": source, "converted_from": "torchscript"})


# --- torch.export --------------------------------------------------------------------------

def _fx_where(node: Any) -> str:
    stack = node.meta.get("nn_module_stack") or {}
    if stack:
        path, cls = list(stack.values())[-1]
        cls_name = cls.rsplit(".", 1)[-1] if isinstance(cls, str) else getattr(cls, "__name__", "?")
        return f"layer `{path}` ({cls_name})" if path else f"the model ({cls_name})"
    return f"graph node {node.name}"


def _ep_chain(ep: Any, source: str) -> list[_Op]:
    sig = ep.graph_signature
    params = dict(getattr(sig, "inputs_to_parameters", {}) or {})
    params.update(getattr(sig, "inputs_to_buffers", {}) or {})
    state = ep.state_dict
    consts = getattr(ep, "constants", {}) or {}
    user_inputs = list(sig.user_inputs)
    if len(user_inputs) != 1:
        raise UnsupportedModel(f"{source}: the program takes {len(user_inputs)} inputs; the "
                               "estimator's network takes one [batch, features] tensor")
    tensors: dict[str, torch.Tensor] = {}
    current = user_inputs[0]
    chain = {current}
    ops: list[_Op] = []
    out_names: list[str] = []
    for node in ep.graph.nodes:
        if node.op == "placeholder":
            if node.name in params:
                key = params[node.name]
                tensors[node.name] = state[key] if key in state else consts[key]
            continue
        if node.op == "output":
            out_names = [getattr(a, "name", str(a)) for a in node.args[0]]
            continue
        if node.op != "call_function":
            raise UnsupportedModel(f"{source}: graph node {node.name} ({node.op}) is not supported")
        args = [getattr(a, "name", a) for a in node.args]
        names = [a for a in args if isinstance(a, str)]
        op = _op_name(str(node.target))
        uses = [a for a in names if a in chain]
        if not uses:
            # Off the chain: only a transposed parameter (decomposed linear) is understood.
            if op in ("t", "permute", "transpose") and names and names[0] in tensors:
                tensors[node.name] = tensors[names[0]].t()
            continue
        where = _fx_where(node)
        if op == "linear" and args[0] == current and len(uses) == 1:
            w = tensors.get(args[1])
            b = tensors.get(args[2]) if len(args) > 2 and args[2] is not None else None
            if w is None:
                raise UnsupportedModel(f"{source}: linear at {where} with a weight that is not a "
                                       "parameter of the model")
            ops.append(_Op("linear", where, w, b))
        elif op == "addmm" and args[1] == current and len(uses) == 1 and args[2] in tensors:
            ops.append(_Op("linear", where, tensors[args[2]].t(), tensors.get(args[0])))
        elif op in ACTIVATION_OPS and args[0] == current and len(uses) == 1:
            ops.append(_Op(ACTIVATION_OPS[op], where))
        elif op in PASS_OPS and args[0] == current and len(uses) == 1:
            pass
        else:
            raise _refuse(source, op, where)
        current = node.name
        chain.add(current)
    if out_names != [current]:
        raise UnsupportedModel(f"{source}: the program does not return its last layer's output "
                               "alone (a tuple, or a value computed off the layer chain)")
    return ops


def from_exported(ep: Any, source: str = "ExportedProgram") -> Imported:
    """Read a ``torch.export.ExportedProgram`` from its graph."""
    net = _chain_to_mlp(_ep_chain(ep, source), source)
    return Imported(net, _program_forward(ep), "the original ExportedProgram",
                    {"source": source, "converted_from": "torch.export"})


def _program_forward(ep: Any) -> Callable[[torch.Tensor], torch.Tensor]:
    """The program's forward on any batch size: a program traced with a fixed batch is run in
    chunks of that size (the last one padded)."""
    module = ep.module()
    batch = None
    for node in ep.graph.nodes:
        if node.op == "placeholder" and node.name == ep.graph_signature.user_inputs[0]:
            val = node.meta.get("val")
            if val is not None and isinstance(val.shape[0], int):
                batch = int(val.shape[0])
    if batch is None:
        return module

    def forward(x: torch.Tensor) -> torch.Tensor:
        outs = []
        for i in range(0, x.shape[0], batch):
            part = x[i:i + batch]
            n = part.shape[0]
            if n < batch:
                part = torch.cat([part, part[-1:].expand(batch - n, -1)])
            outs.append(module(part)[:n])
        return torch.cat(outs)

    return forward


def load_exported(path: str | Path) -> Imported:
    """Read an ExportedProgram saved with ``torch.export.save`` (``.pt2``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such ExportedProgram file")
    try:
        ep = torch.export.load(str(path))
    except Exception as exc:  # torch raises zip, pickle and runtime errors alike
        raise ValueError(f"{path}: not a torch.export program ({first_line(exc)})") from exc
    return from_exported(ep, str(path))


def _input_width(module: nn.Module) -> int | None:
    for m in module.modules():
        if isinstance(m, nn.Linear):
            return int(m.in_features)
    return None


def from_module(module: Any, n_inputs: int | None = None, source: str | None = None) -> Imported:
    """Read an in-process model: an ``nn.Module`` (traced with ``torch.export``), a
    ``ScriptModule`` or an ``ExportedProgram``. ``n_inputs``: the input width to trace with
    (default: the first Linear layer's)."""
    if isinstance(module, torch.export.ExportedProgram):
        return from_exported(module, source or "ExportedProgram")
    if isinstance(module, torch.jit.ScriptModule):
        return from_script_module(module, source or "ScriptModule")
    if isinstance(module, Mlp):
        return Imported(module.eval(), module, "the Mlp itself", {"converted_from": "grf_train Mlp"})
    if not isinstance(module, nn.Module):
        raise TypeError(f"expected an nn.Module, ScriptModule or ExportedProgram, got "
                        f"{type(module).__name__}")
    source = source or type(module).__name__
    width = n_inputs or _input_width(module)
    if width is None:
        raise UnsupportedModel(f"{source}: no nn.Linear layer found")
    module.eval()
    param = next(module.parameters(), None)
    example = torch.zeros(2, width, dtype=param.dtype if param is not None else torch.float32)
    try:
        ep = torch.export.export(module, (example,))
    except Exception as exc:  # torch.export raises many kinds of tracing errors
        raise ValueError(f"{source}: torch.export cannot trace it on a [2, {width}] input "
                         f"({first_line(exc)})") from exc
    imported = from_exported(ep, source)
    imported.reference = module
    imported.reference_kind = "the original nn.Module"
    imported.info = {"source": source, "converted_from": "nn.Module (torch.export)"}
    return imported


# --- state dicts ---------------------------------------------------------------------------

def _natural_key(s: str) -> list[Any]:
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", s)]


def from_state_dict(sd: Mapping[str, Any], activation: str, sizes: list[int] | None = None,
                    source: str = "state dict", order: str = "insertion") -> Imported:
    """Read a state dict of Linear layers (``prefix.weight`` [out, in], ``prefix.bias`` [out])
    with ``activation`` between them. ``order``: ``"insertion"`` (torch's registration order,
    for ``torch.save`` dicts) or ``"natural"`` (``fc2`` before ``fc10``, for safetensors files,
    which keep no order). ``sizes``, if given, must match the layers found. Any other entry is
    refused, naming it (a 1-D ``weight`` is a normalisation layer)."""
    from grf_train.weights import ACTIVATIONS

    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r} (expected one of {', '.join(ACTIVATIONS)})")
    keys = list(sd.keys()) if order == "insertion" else sorted(sd.keys(), key=_natural_key)
    prefixes: list[str] = []
    for key in keys:
        value = sd[key]
        if not isinstance(value, torch.Tensor):
            raise UnsupportedModel(f"{source}: entry `{key}` is not a tensor")
        prefix, _, leaf = key.rpartition(".")
        if leaf == "weight" and value.dim() == 2:
            prefixes.append(prefix)
        elif leaf == "weight":
            kind = "a normalisation layer (LayerNorm/BatchNorm)" if value.dim() == 1 else \
                "a convolution or embedding"
            raise UnsupportedModel(f"{source}: layer `{prefix}` (weight {tuple(value.shape)}) is "
                                   f"{kind}, which grf-infer does not run")
        elif leaf in ("running_mean", "running_var", "num_batches_tracked"):
            raise UnsupportedModel(f"{source}: layer `{prefix}` is BatchNorm (has {leaf}), "
                                   "which grf-infer does not run")
        elif leaf != "bias":
            raise UnsupportedModel(f"{source}: entry `{key}` is not a Linear layer's weight or bias")
    for key in keys:
        prefix, _, leaf = key.rpartition(".")
        if leaf == "bias" and prefix not in prefixes:
            raise UnsupportedModel(f"{source}: `{key}` has no matching `{prefix}.weight`")
    if not prefixes:
        raise UnsupportedModel(f"{source}: no Linear layer weights (`*.weight` [out, in])")
    ops: list[_Op] = []
    for i, p in enumerate(prefixes):
        if i > 0 and activation != "identity":
            ops.append(_Op(activation, f"the given activation after `{prefixes[i - 1]}`"))
        b = sd.get(f"{p}.bias")
        w = sd[f"{p}.weight"]
        if b is not None and tuple(b.shape) != (w.shape[0],):
            raise UnsupportedModel(f"{source}: `{p}.bias` has shape {tuple(b.shape)}, "
                                   f"`{p}.weight` {tuple(w.shape)}")
        ops.append(_Op("linear", f"layer `{p}`", w, b))
    net = _chain_to_mlp(ops, source)
    if sizes is not None and [int(s) for s in sizes] != net.sizes:
        raise UnsupportedModel(f"{source}: the layers found have sizes {net.sizes}, the given "
                               f"architecture is {list(sizes)}")
    reference = _sequential_reference(ops, activation)
    return Imported(net, reference, f"the state dict run as an nn.Sequential of Linear and "
                    f"{activation}", {"source": source, "converted_from": "state dict",
                                      "activation_from": "given by the caller"})


def _sequential_reference(ops: list[_Op], activation: str) -> nn.Module:
    from grf_train.weights import activation_module

    layers: list[nn.Module] = []
    for op in ops:
        if op.kind != "linear":
            layers.append(activation_module(activation))
            continue
        lin = nn.Linear(int(op.weight.shape[1]), int(op.weight.shape[0]), bias=op.bias is not None,
                        dtype=op.weight.dtype)
        with torch.no_grad():
            lin.weight.copy_(op.weight)
            if op.bias is not None:
                lin.bias.copy_(op.bias)
        layers.append(lin)
    return nn.Sequential(*layers).eval()


def load_state_dict_file(path: str | Path, activation: str, sizes: list[int] | None = None) -> Imported:
    """Read a state dict saved with ``torch.save`` (``.pt``/``.pth``) or as a plain safetensors
    file (any ``format`` or none)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such state-dict file")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        try:
            sd: Any = load_file(str(path))
        except Exception as exc:  # safetensors' own error type
            raise ValueError(f"{path}: not a safetensors file ({first_line(exc)})") from exc
        order = "natural"
    else:
        try:
            sd = torch.load(str(path), map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises pickle, zip and runtime errors alike
            raise ValueError(f"{path}: not a torch.save state dict ({first_line(exc)})") from exc
        order = "insertion"
    if not isinstance(sd, Mapping):
        raise ValueError(f"{path}: holds a {type(sd).__name__}, not a state dict")
    imported = from_state_dict(sd, activation, sizes, source=str(path), order=order)
    imported.info["source"] = str(path)
    return imported
