"""The ``grf-mlp/1`` weights format (docs/weights-format.md) and the training checkpoint format.

Weights (what the Rust runtime ``grf-infer`` loads): one safetensors file holding stage 1, the
bridge, or both, with architecture, activation, normalisation and feature specification in the
``__metadata__``. Written atomically (temporary file in the same directory, then ``os.replace``);
an existing file is only replaced with ``force=True``.

Checkpoint (what training writes with ``torch.save`` and ``grf-train export --checkpoint`` reads):
a dict with these keys (any stage may be absent or ``None``)::

    {
      "format": "grf-ckpt/1",
      "stage1": Mlp.state_dict(),          # layers.{i}.weight/bias + in_mean/in_std/out_mean/out_std
      "stage1_arch": {"sizes": [14, 32, ..., 32, 1], "activation": "swish"},
      "stage1_features": STAGE1_FEATURES-like dict,
      "bridge": Mlp.state_dict(),
      "bridge_arch": {"sizes": [20, 8, ..., 8, 1], "activation": "swish"},
      "bridge_features": BRIDGE_FEATURES-like dict,
      "stage1_prior": {"kind": "static_map", ...} or None,   # grf_train.prior
      "stage1_output_min": 0.0 or None,     # floor of the stage-1 estimate, N
      "bridge_stance_min": 4.6 or None,     # the bridge's stance gate, N
      "bridge_drift": {"kind": "thermal", ...} or None,  # grf_train.drift (bridge.drift)
      "info": {...},                        # provenance, JSON-serialisable
      ...                                   # anything else (epoch, optimiser state) is ignored
    }

Use :func:`save_checkpoint` (finished networks), :func:`save_training_checkpoint` (a training
run, with what resumes it) and :func:`load_checkpoint` rather than building the dict by hand.

Feature helpers :func:`stage1_features` and :func:`bridge_features` build the network inputs from
whole logs exactly as the Rust estimator does online (histories pre-filled with the first sample).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from grf_train.atomic import atomic_path
from grf_train.prior import StaticMap

FORMAT = "grf-mlp/1"
CHECKPOINT_FORMAT = "grf-ckpt/1"
ACTIVATIONS = ("swish", "softsign", "tanh", "relu", "identity")
STAGES = ("stage1", "bridge")

#: The authors' stage-1 input: q1, q2, dq1, dq2 at t, t-20 ms, t-40 ms (signal-major), tau1, tau2 at t.
STAGE1_FEATURES: dict[str, Any] = {
    "signals": ["q1", "q2", "dq1", "dq2"],
    "lags_ms": [0, 20, 40],
    "torques": ["tau1", "tau2"],
    "period_ms": 1,
}
#: The paper's bridge input: the last 20 stage-1 outputs spaced 20 ms apart, oldest first.
BRIDGE_FEATURES: dict[str, Any] = {"count": 20, "interval_ms": 20, "period_ms": 1}


def activation_module(name: str) -> nn.Module:
    """The torch module for an activation name of the format."""
    table: dict[str, type[nn.Module]] = {
        "swish": nn.SiLU,
        "softsign": nn.Softsign,
        "tanh": nn.Tanh,
        "relu": nn.ReLU,
        "identity": nn.Identity,
    }
    if name not in table:
        raise ValueError(f"unknown activation {name!r} (expected one of {', '.join(ACTIVATIONS)})")
    return table[name]()


class Mlp(nn.Module):
    """The format's network: Linear layers with the activation between them, optional normalisation.

    ``forward(x) = denorm(L_{n-1}(act(... act(L_0(norm(x))))))`` with ``norm(x) = (x - in_mean) /
    in_std`` and ``denorm(y) = y * out_std + out_mean`` (identity by default).
    """

    def __init__(self, sizes: list[int], activation: str = "swish") -> None:
        super().__init__()
        if len(sizes) < 2 or sizes[-1] != 1 or any(int(s) < 1 for s in sizes):
            raise ValueError(f"sizes must be [in, hidden..., 1] with positive entries, got {sizes}")
        self.sizes = [int(s) for s in sizes]
        self.activation = activation
        self.act = activation_module(activation)
        self.layers = nn.ModuleList(
            nn.Linear(a, b) for a, b in zip(self.sizes[:-1], self.sizes[1:], strict=True)
        )
        self.register_buffer("in_mean", torch.zeros(self.sizes[0]))
        self.register_buffer("in_std", torch.ones(self.sizes[0]))
        self.register_buffer("out_mean", torch.zeros(1))
        self.register_buffer("out_std", torch.ones(1))
        #: Stage 1's physics prior (``grf_train.prior.StaticMap``), added to the output; None: none.
        self.prior: nn.Module | None = None
        #: Floor of the output (after the prior), N; None: none. NaN outputs pass through.
        self.output_min: float | None = None
        #: Bridge stance gate, N; None: none. Where any input (a stage-1 value) is below it,
        #: the output is the newest input (the last column) instead of the network's.
        self.stance_min: float | None = None
        #: Bridge drift correction (``grf_train.drift.ThermalDrift``, stored as ``bridge.drift``);
        #: None: none. It needs a run-time state, so :meth:`forward` does not apply it:
        #: ``grf_train.engine.bridge_series`` does, as grf-infer does.
        self.drift: Any = None

    def set_norm(
        self,
        in_mean: Any = None,
        in_std: Any = None,
        out_mean: Any = None,
        out_std: Any = None,
    ) -> None:
        """Set (some of) the normalisation statistics (array-likes; std entries must be > 0)."""
        for name, value in (
            ("in_mean", in_mean),
            ("in_std", in_std),
            ("out_mean", out_mean),
            ("out_std", out_std),
        ):
            if value is None:
                continue
            t = torch.as_tensor(np.asarray(value, dtype=np.float32).reshape(-1))
            buf = getattr(self, name)
            if t.shape != buf.shape:
                raise ValueError(f"{name}: expected shape {tuple(buf.shape)}, got {tuple(t.shape)}")
            if name.endswith("std") and not bool((t > 0).all()):
                raise ValueError(f"{name}: every entry must be > 0")
            buf.copy_(t)

    def has_in_norm(self) -> bool:
        """True when the input normalisation is not the identity."""
        return bool((self.in_mean != 0).any() or (self.in_std != 1).any())

    def has_out_norm(self) -> bool:
        """True when the output de-normalisation is not the identity."""
        return bool((self.out_mean != 0).any() or (self.out_std != 1).any())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Evaluate on ``[batch, in]`` (normalisation and prior included); returns ``[batch, 1]``."""
        raw = x
        x = (x - self.in_mean) / self.in_std
        for i, layer in enumerate(self.layers):
            if i > 0:
                x = self.act(x)
            x = layer(x)
        y = x * self.out_std + self.out_mean
        if self.prior is not None:
            y = (y.double() + self.prior(raw).unsqueeze(-1)).to(y.dtype)
        if self.output_min is not None:
            y = torch.where(y < self.output_min, torch.full_like(y, self.output_min), y)
        if self.stance_min is not None:
            closed = (raw < self.stance_min).any(dim=1, keepdim=True)
            y = torch.where(closed, raw[:, -1:].to(y.dtype), y)
        return y


def _linear_chain(obj: Any) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(weight, bias) pairs in order from an Mlp, any module of Linear layers, or a state dict."""
    if isinstance(obj, nn.Module):
        linears = [m for m in obj.modules() if isinstance(m, nn.Linear)]
        if not linears:
            raise ValueError("module has no nn.Linear layers")
        pairs = []
        for m in linears:
            if m.bias is None:
                raise ValueError("every Linear layer needs a bias")
            pairs.append((m.weight.detach(), m.bias.detach()))
        return pairs
    if isinstance(obj, Mapping):
        prefixes: list[str] = []
        for key in obj:
            if key.endswith(".weight"):
                prefixes.append(key[: -len(".weight")])
        if not prefixes:
            raise ValueError("state dict has no '*.weight' entries")
        pairs = []
        for p in prefixes:
            if f"{p}.bias" not in obj:
                raise ValueError(f"state dict has {p}.weight but no {p}.bias")
            pairs.append((torch.as_tensor(obj[f"{p}.weight"]), torch.as_tensor(obj[f"{p}.bias"])))
        return pairs
    raise TypeError(f"cannot take layers from {type(obj).__name__}")


def _check_chain(stage: str, pairs: list[tuple[torch.Tensor, torch.Tensor]]) -> None:
    prev = None
    for i, (w, b) in enumerate(pairs):
        if w.dim() != 2 or b.dim() != 1 or b.shape[0] != w.shape[0]:
            raise ValueError(f"{stage}.layers.{i}: weight {tuple(w.shape)} / bias {tuple(b.shape)} mismatch")
        if prev is not None and w.shape[1] != prev:
            raise ValueError(f"{stage}.layers.{i}: expects {w.shape[1]} inputs, previous layer gives {prev}")
        if not (torch.isfinite(w).all() and torch.isfinite(b).all()):
            raise ValueError(f"{stage}.layers.{i}: non-finite weights")
        prev = w.shape[0]
    if prev != 1:
        raise ValueError(f"{stage}: last layer must have 1 output, has {prev}")


def _atomic_write(path: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str], force: bool) -> None:
    if path.exists() and not force:
        raise FileExistsError(f"{path}: exists (pass force=True / --force to overwrite)")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=metadata)


def save_model(
    path: str | os.PathLike[str],
    stage1: Any = None,
    bridge: Any = None,
    *,
    stage1_features: Mapping[str, Any] | None = None,
    bridge_features: Mapping[str, Any] | None = None,
    stage1_activation: str | None = None,
    bridge_activation: str | None = None,
    stage1_norm: Mapping[str, Any] | None = None,
    bridge_norm: Mapping[str, Any] | None = None,
    stage1_prior: Mapping[str, Any] | None = None,
    info: Mapping[str, Any] | None = None,
    force: bool = False,
) -> Path:
    """Write a ``grf-mlp/1`` safetensors file; returns its path.

    ``stage1`` / ``bridge``: an :class:`Mlp` (activation and normalisation taken from it), any
    ``nn.Module`` whose ``nn.Linear`` layers in registration order form the chain, or a state dict
    (``<prefix>.weight`` / ``<prefix>.bias`` in order). At least one stage is required.
    ``*_activation`` overrides (default: the Mlp's, else ``swish``); ``*_norm`` is a dict with
    any of ``in_mean, in_std, out_mean, out_std`` (overrides the Mlp's). ``*_features`` default
    to :data:`STAGE1_FEATURES` / :data:`BRIDGE_FEATURES`. ``stage1_prior`` (default: the stage-1
    Mlp's ``prior``) is stored as ``stage1.prior``, the stage-1 Mlp's ``output_min`` as
    ``stage1.output_min``. ``info`` is stored as JSON.
    Raises ``FileExistsError`` if ``path`` exists and ``force`` is false, ``ValueError`` on an
    inconsistent network.
    """
    path = Path(path)
    if stage1 is None and bridge is None:
        raise ValueError("save_model: give stage1, bridge or both")
    tensors: dict[str, torch.Tensor] = {}
    metadata: dict[str, str] = {"format": FORMAT}
    specs = {
        "stage1": (stage1, stage1_activation, stage1_norm, stage1_features, STAGE1_FEATURES),
        "bridge": (bridge, bridge_activation, bridge_norm, bridge_features, BRIDGE_FEATURES),
    }
    for stage, (net, act, norm, feats, default_feats) in specs.items():
        if net is None:
            continue
        pairs = _linear_chain(net)
        _check_chain(stage, pairs)
        activation = act or (net.activation if isinstance(net, Mlp) else "swish")
        activation_module(activation)  # validates the name
        for i, (w, b) in enumerate(pairs):
            tensors[f"{stage}.layers.{i}.weight"] = w.detach().to(torch.float32).contiguous().clone()
            tensors[f"{stage}.layers.{i}.bias"] = b.detach().to(torch.float32).contiguous().clone()
        norm_values: dict[str, Any] = {}
        if isinstance(net, Mlp):
            if net.has_in_norm():
                norm_values["in_mean"], norm_values["in_std"] = net.in_mean, net.in_std
            if net.has_out_norm():
                norm_values["out_mean"], norm_values["out_std"] = net.out_mean, net.out_std
        norm_values.update({k: v for k, v in (norm or {}).items() if v is not None})
        n_in = pairs[0][0].shape[1]
        for key, size in (("in_mean", n_in), ("in_std", n_in), ("out_mean", 1), ("out_std", 1)):
            if key not in norm_values:
                continue
            t = torch.as_tensor(np.asarray(norm_values[key], dtype=np.float32).reshape(-1))
            if t.shape[0] != size:
                raise ValueError(f"{stage}.norm.{key}: expected {size} values, got {t.shape[0]}")
            if not bool(torch.isfinite(t).all()) or (key.endswith("std") and not bool((t > 0).all())):
                raise ValueError(f"{stage}.norm.{key}: must be finite (std > 0)")
            tensors[f"{stage}.norm.{key}"] = t.contiguous().clone()
        for a, b in (("in_mean", "in_std"), ("out_mean", "out_std")):
            if (f"{stage}.norm.{a}" in tensors) != (f"{stage}.norm.{b}" in tensors):
                raise ValueError(f"{stage}.norm: {a} and {b} go together")
        metadata[f"{stage}.activation"] = activation
        metadata[f"{stage}.features"] = json.dumps(dict(feats if feats is not None else default_feats))
        prior = getattr(net, "prior", None) if isinstance(net, Mlp) else None
        if stage == "stage1" and (stage1_prior is not None or prior is not None):
            spec = stage1_prior if stage1_prior is not None else prior.spec
            checked = StaticMap(spec, feats if feats is not None else default_feats).spec
            metadata["stage1.prior"] = json.dumps(checked)
        floor = getattr(net, "output_min", None) if isinstance(net, Mlp) else None
        if stage == "stage1" and floor is not None:
            if not np.isfinite(floor):
                raise ValueError(f"stage1.output_min: {floor} is not a finite force (N)")
            metadata["stage1.output_min"] = json.dumps(float(floor))
        gate = getattr(net, "stance_min", None) if isinstance(net, Mlp) else None
        if stage == "bridge" and gate is not None:
            if not np.isfinite(gate):
                raise ValueError(f"bridge.stance_min: {gate} is not a finite force (N)")
            metadata["bridge.stance_min"] = json.dumps(float(gate))
        drift = getattr(net, "drift", None) if isinstance(net, Mlp) else None
        if stage == "bridge" and drift is not None:
            metadata["bridge.drift"] = json.dumps(drift.check().to_json())
    if info is not None:
        metadata["info"] = json.dumps(info, default=str)
    _atomic_write(path, tensors, metadata, force)
    return path


def read_metadata(path: str | os.PathLike[str]) -> dict[str, str]:
    """The ``__metadata__`` of a safetensors file (without loading the tensors)."""
    with open(path, "rb") as fh:
        head = fh.read(8)
        if len(head) != 8:
            raise ValueError(f"{path}: truncated safetensors header")
        n = int.from_bytes(head, "little")
        if n > 100_000_000:
            raise ValueError(f"{path}: not a safetensors file (header length field {n})")
        raw = fh.read(n)
    try:
        header = json.loads(raw) if len(raw) == n else None
    except (UnicodeDecodeError, json.JSONDecodeError):
        header = None
    if not isinstance(header, dict):
        raise ValueError(f"{path}: not a safetensors file (its {n}-byte header is not a JSON object)")
    return dict(header.get("__metadata__") or {})


def load_model(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a ``grf-mlp/1`` file back: ``{"stage1": Mlp|None, "bridge": Mlp|None,
    "stage1_features": dict|None, "bridge_features": dict|None, "stage1_prior": dict|None,
    "stage1_output_min": float|None, "bridge_stance_min": float|None, "bridge_drift": dict|None,
    "info": dict|None}`` (the stage-1 Mlp carries its prior and floor, the bridge Mlp its stance
    gate and drift correction)."""
    meta = read_metadata(path)
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    try:
        tensors = load_file(str(path))
    except Exception as exc:  # safetensors' own error type
        raise ValueError(f"{path}: unreadable tensors ({first_line(exc)})") from exc
    out: dict[str, Any] = {"info": json.loads(meta["info"]) if "info" in meta else None}
    for stage in STAGES:
        n_layers = 0
        while f"{stage}.layers.{n_layers}.weight" in tensors:
            n_layers += 1
        if n_layers == 0:
            out[stage] = None
            out[f"{stage}_features"] = None
            continue
        ws = [tensors[f"{stage}.layers.{i}.weight"] for i in range(n_layers)]
        sizes = [int(ws[0].shape[1])] + [int(w.shape[0]) for w in ws]
        net = Mlp(sizes, meta.get(f"{stage}.activation", "swish"))
        with torch.no_grad():
            for i, layer in enumerate(net.layers):
                layer.weight.copy_(ws[i])
                layer.bias.copy_(tensors[f"{stage}.layers.{i}.bias"])
        net.set_norm(
            **{k: tensors.get(f"{stage}.norm.{k}") for k in ("in_mean", "in_std", "out_mean", "out_std")}
        )
        net.eval()
        out[stage] = net
        out[f"{stage}_features"] = json.loads(meta[f"{stage}.features"]) if f"{stage}.features" in meta else None
    out["stage1_prior"] = None
    if "stage1.prior" in meta and out["stage1"] is not None:
        out["stage1_prior"] = json.loads(meta["stage1.prior"])
        out["stage1"].prior = StaticMap(out["stage1_prior"], out["stage1_features"] or STAGE1_FEATURES)
    out["stage1_output_min"] = None
    if "stage1.output_min" in meta and out["stage1"] is not None:
        out["stage1_output_min"] = float(json.loads(meta["stage1.output_min"]))
        out["stage1"].output_min = out["stage1_output_min"]
    out["bridge_stance_min"] = None
    if "bridge.stance_min" in meta and out["bridge"] is not None:
        out["bridge_stance_min"] = float(json.loads(meta["bridge.stance_min"]))
        out["bridge"].stance_min = out["bridge_stance_min"]
    out["bridge_drift"] = None
    if "bridge.drift" in meta and out["bridge"] is not None:
        from grf_train.drift import ThermalDrift

        out["bridge"].drift = ThermalDrift.from_json(meta["bridge.drift"])
        out["bridge_drift"] = out["bridge"].drift.to_json()
    return out


def convert_torchscript(
    pt_path: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    activation: str | None = None,
    force: bool = False,
) -> Mlp:
    """Load a TorchScript stage-1 MLP as an :class:`Mlp`, its layers and activation read from
    its forward graph (:func:`grf_train.torch_import.from_torchscript`; an archive of parameters
    only, such as the authors' ``author-stage1-model1.pt`` with ``fc1..fc9``, takes
    ``activation`` or its documented one); also write it as ``grf-mlp/1`` to ``out`` when given."""
    from grf_train.torch_import import from_torchscript

    net = from_torchscript(pt_path, activation).net
    if out is not None:
        save_model(
            out,
            stage1=net,
            info={"source": str(pt_path), "converted_from": "torchscript", "note": "An & Lee, PeerJ CS 2023"},
            force=force,
        )
    return net


def save_checkpoint(
    path: str | os.PathLike[str],
    stage1: Mlp | None = None,
    bridge: Mlp | None = None,
    *,
    stage1_features: Mapping[str, Any] | None = None,
    bridge_features: Mapping[str, Any] | None = None,
    info: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a training checkpoint (``grf-ckpt/1``, see the module doc) atomically."""
    path = Path(path)
    ckpt: dict[str, Any] = {"format": CHECKPOINT_FORMAT, "info": dict(info or {})}
    for stage, net, feats, default in (
        ("stage1", stage1, stage1_features, STAGE1_FEATURES),
        ("bridge", bridge, bridge_features, BRIDGE_FEATURES),
    ):
        if net is None:
            continue
        ckpt[stage] = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
        ckpt[f"{stage}_arch"] = {"sizes": list(net.sizes), "activation": net.activation}
        ckpt[f"{stage}_features"] = dict(feats if feats is not None else default)
    if bridge is not None and getattr(bridge, "stance_min", None) is not None:
        ckpt["bridge_stance_min"] = float(bridge.stance_min)
    if bridge is not None and getattr(bridge, "drift", None) is not None:
        ckpt["bridge_drift"] = bridge.drift.check().to_json()
    ckpt.update(dict(extra or {}))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(ckpt, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save_training_checkpoint(
    path: str | os.PathLike[str],
    stage: str,
    state: Mapping[str, torch.Tensor],
    arch: Mapping[str, Any],
    *,
    features: Mapping[str, Any] | None = None,
    prior: Mapping[str, Any] | None = None,
    output_min: float | None = None,
    info: Mapping[str, Any] | None = None,
    resume: Mapping[str, Any] | None = None,
) -> Path:
    """Write the checkpoint of a training run (``grf-ckpt/1``, see the module doc) atomically.

    ``stage`` (``stage1`` or ``bridge``) holds ``state``, the state dict of the best network so
    far (a :class:`grf_train.models.MLP` or :class:`Mlp`, whose keys agree), with ``arch``
    (``{"sizes": [...], "activation": ...}``), its features, prior spec and output floor (N);
    ``resume`` is what continues the run (optimiser, schedule and generator states, history),
    stored beside them and ignored by :func:`load_checkpoint`.
    """
    if stage not in STAGES:
        raise ValueError(f"stage must be one of {', '.join(STAGES)}, got {stage!r}")
    ckpt: dict[str, Any] = {"format": CHECKPOINT_FORMAT, stage: state,
                            f"{stage}_arch": dict(arch), f"{stage}_features": features,
                            f"{stage}_prior": prior, f"{stage}_output_min": output_min,
                            "info": dict(info or {})}
    ckpt.update(dict(resume or {}))
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(ckpt, tmp)
    return path


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a ``grf-ckpt/1`` checkpoint: same keys as :func:`load_model` (Mlp modules rebuilt)."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises pickle, zip and safetensors errors alike
        raise ValueError(f"{path}: not a grf-ckpt/1 checkpoint ({first_line(exc)})") from exc
    if not isinstance(ckpt, dict):
        raise ValueError(f"{path}: not a checkpoint dict")
    out: dict[str, Any] = {"info": ckpt.get("info")}
    found = False
    for stage in STAGES:
        sd = ckpt.get(stage)
        if sd is None:
            out[stage] = None
            out[f"{stage}_features"] = None
            continue
        arch = ckpt.get(f"{stage}_arch")
        if not isinstance(arch, dict) or "sizes" not in arch:
            raise ValueError(f"{path}: {stage} present but {stage}_arch (sizes, activation) missing")
        net = Mlp(list(arch["sizes"]), arch.get("activation", "swish"))
        try:
            net.load_state_dict(sd)
        except (RuntimeError, TypeError) as exc:
            raise ValueError(f"{path}: {stage} does not match {stage}_arch "
                             f"{list(arch['sizes'])} ({first_line(exc)})") from exc
        net.eval()
        out[stage] = net
        out[f"{stage}_features"] = ckpt.get(f"{stage}_features")
        found = True
    out["stage1_prior"] = ckpt.get("stage1_prior")
    if out["stage1_prior"] is not None and out["stage1"] is not None:
        out["stage1"].prior = StaticMap(out["stage1_prior"], out["stage1_features"] or STAGE1_FEATURES)
    out["stage1_output_min"] = ckpt.get("stage1_output_min")
    if out["stage1_output_min"] is not None and out["stage1"] is not None:
        out["stage1"].output_min = float(out["stage1_output_min"])
    out["bridge_stance_min"] = ckpt.get("bridge_stance_min")
    if out["bridge_stance_min"] is not None and out["bridge"] is not None:
        out["bridge"].stance_min = float(out["bridge_stance_min"])
    out["bridge_drift"] = ckpt.get("bridge_drift")
    if out["bridge_drift"] is not None and out["bridge"] is not None:
        from grf_train.drift import ThermalDrift

        out["bridge"].drift = ThermalDrift.from_json(out["bridge_drift"])
    if not found:
        raise ValueError(f"{path}: checkpoint holds neither stage1 nor bridge")
    return out


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (torch's run to a paragraph)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _lag_index(n: int, lag: int) -> np.ndarray:
    return np.maximum(np.arange(n) - lag, 0)


def stage1_features(columns: Mapping[str, Any], spec: Mapping[str, Any] | None = None) -> np.ndarray:
    """Stage-1 inputs ``[n, F]`` (float64) from log columns, as the Rust estimator builds them.

    Signal-major: each signal at each lag, then the torques at t. Before a lag's sample exists the
    first sample is used (the Rust histories are pre-filled with the first sample).
    """
    spec = dict(spec or STAGE1_FEATURES)
    period = int(spec.get("period_ms", 1))
    cols = []
    n = None
    for name in list(spec["signals"]):
        x = np.asarray(columns[name], dtype=np.float64)
        n = x.shape[0]
        for lag_ms in spec["lags_ms"]:
            if int(lag_ms) % period:
                raise ValueError(f"lag {lag_ms} ms is not a multiple of period {period} ms")
            cols.append(x[_lag_index(n, int(lag_ms) // period)])
    for name in list(spec.get("torques", [])):
        cols.append(np.asarray(columns[name], dtype=np.float64))
    if not cols:
        raise ValueError("feature spec selects no columns")
    return np.stack(cols, axis=1)


def bridge_features(y: Any, spec: Mapping[str, Any] | None = None) -> np.ndarray:
    """Bridge inputs ``[n, count]`` from a stage-1 series: ``y(t-(count-1)I), ..., y(t)``, oldest
    first, the first sample standing in for times before the series starts."""
    spec = dict(spec or BRIDGE_FEATURES)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    period = int(spec.get("period_ms", 1))
    interval, count = int(spec["interval_ms"]), int(spec["count"])
    if interval % period:
        raise ValueError(f"interval {interval} ms is not a multiple of period {period} ms")
    step = interval // period
    n = y.shape[0]
    return np.stack([y[_lag_index(n, (count - 1 - k) * step)] for k in range(count)], axis=1)
