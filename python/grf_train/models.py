"""The torch networks of both stages, laid out as ``docs/weights-format.md`` stores them.

``MLP.layers.{i}`` are ``nn.Linear`` layers; the activation follows every layer but the last.
Input normalisation ``(x - in_mean) / in_std`` and output de-normalisation
``y * out_std + out_mean`` are buffers, so a model is one self-contained module (inputs and
outputs in physical units: rad, rad/s, N m in, N out).
"""

from __future__ import annotations

import torch
from torch import nn

from grf_train import weights

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "swish": nn.SiLU,
    "softsign": nn.Softsign,
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "identity": nn.Identity,
}

#: ``1 / sqrt(E[act(z)^2])`` for ``z ~ N(0, 1)`` (computed numerically): the weight gain under
#: which unit-variance Gaussian pre-activations give unit-variance pre-activations in the next
#: layer (``init="variance"``; a fixed point only: through 27 layers swish still grows).
VARIANCE_GAIN: dict[str, float] = {
    "swish": 1.677,
    "softsign": 2.338,
    "tanh": 1.593,
    "relu": 1.414,
    "identity": 1.0,
}


class MLP(nn.Module):
    """Dense network ``n_in -> hidden... -> 1`` with normalisation buffers.

    ``hidden`` lists the widths of the hidden layers, so the network has ``len(hidden) + 1``
    linear layers (the paper's stage 1: ``[32] * 8``, i.e. 9 linear layers of 32).
    """

    def __init__(self, n_in: int, hidden: list[int], activation: str = "swish",
                 init: str = "torch") -> None:
        """``init``: ``torch`` (``nn.Linear``'s default) or ``variance`` (weights
        ``N(0, gain^2 / fan_in)`` with ``gain = VARIANCE_GAIN[activation]`` on every layer, zero
        biases). The default shrinks the signal layer by layer, and a 27-layer net trained from
        it stays at the constant predictor; ``variance`` keeps it from vanishing (at width 16 the
        last pre-activations of a 27-layer stack have an RMS of about 1.1 for softsign and 30 for
        swish, against 0.17-0.18 with the default; the first layer's gain too: measured, that
        trained 27-layer nets better than a gain of 1 there)."""
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; one of {sorted(ACTIVATIONS)}")
        if n_in < 1 or any(h < 1 for h in hidden):
            raise ValueError(f"layer widths must be positive: {n_in}, {hidden}")
        widths = [n_in, *hidden, 1]
        self.activation_name = activation
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:],
                                                                    strict=True))
        self.act = ACTIVATIONS[activation]()
        if init == "variance":
            with torch.no_grad():
                for layer in self.layers:
                    layer.weight.normal_(0.0, VARIANCE_GAIN[activation] / layer.in_features ** 0.5)
                    layer.bias.zero_()
        elif init != "torch":
            raise ValueError(f"unknown init {init!r}: torch | variance")
        self.register_buffer("in_mean", torch.zeros(n_in))
        self.register_buffer("in_std", torch.ones(n_in))
        self.register_buffer("out_mean", torch.zeros(1))
        self.register_buffer("out_std", torch.ones(1))

    @property
    def n_in(self) -> int:
        """Number of inputs."""
        return self.layers[0].in_features

    @property
    def hidden(self) -> list[int]:
        """Hidden layer widths."""
        return [layer.out_features for layer in self.layers[:-1]]

    def set_normalisation(self, x: torch.Tensor, y: torch.Tensor) -> None:
        """Set input/output normalisation from training data (std floored at 1e-6)."""
        self.in_mean.copy_(x.mean(0))
        self.in_std.copy_(x.std(0).clamp_min(1e-6))
        self.out_mean.copy_(y.mean().reshape(1))
        self.out_std.copy_(y.std().clamp_min(1e-6).reshape(1))

    def forward_normalised(self, xn: torch.Tensor) -> torch.Tensor:
        """Network on normalised inputs, normalised output ``[batch]``."""
        h = xn
        for i, layer in enumerate(self.layers):
            if i > 0:
                h = self.act(h)
            h = layer(h)
        return h.squeeze(-1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Physical inputs ``[batch, n_in]`` -> GRF ``[batch]`` in N."""
        xn = (x - self.in_mean) / self.in_std
        return self.forward_normalised(xn) * self.out_std + self.out_mean


def fold_input_transform(model: MLP, matrix: torch.Tensor) -> MLP:
    """A model on raw inputs ``r`` equal to ``model`` applied to features ``x = r @ matrix.T``.

    Linear input designs (differences between samples, offsets from the current value) are
    folded into the first layer, so the exported file keeps the plain window input that the
    Rust runtime builds. ``matrix`` is ``[n_features, n_raw]``.
    """
    n_raw = matrix.shape[1]
    out = MLP(n_raw, model.hidden, model.activation_name)
    with torch.no_grad():
        # first layer on normalised features: W ((M r - mu) / s) + b
        w = model.layers[0].weight / model.in_std[None, :]
        b = model.layers[0].bias - w @ model.in_mean
        w_raw = w @ matrix.to(w.dtype)
        out.layers[0].weight.copy_(w_raw)
        out.layers[0].bias.copy_(b)
        for i in range(1, len(model.layers)):
            out.layers[i].load_state_dict(model.layers[i].state_dict())
        out.in_mean.zero_()
        out.in_std.fill_(1.0)
        out.out_mean.copy_(model.out_mean)
        out.out_std.copy_(model.out_std)
    return out


def ensemble(models: list[MLP]) -> MLP:
    """One wider MLP computing the mean of ``models`` exactly (block-diagonal layers).

    All members must share inputs, hidden widths and activation; their normalisations are
    folded into the first and last layers.
    """
    if not models:
        raise ValueError("ensemble of no models")
    first = models[0]
    k = len(models)
    hidden = [h * k for h in first.hidden]
    out = MLP(first.n_in, hidden, first.activation_name)
    with torch.no_grad():
        for layer in out.layers:
            layer.weight.zero_()
            layer.bias.zero_()
        last = len(first.layers) - 1
        for m_i, m in enumerate(models):
            if m.hidden != first.hidden or m.activation_name != first.activation_name:
                raise ValueError("ensemble members differ in architecture")
            for li, layer in enumerate(m.layers):
                w, b = layer.weight.clone(), layer.bias.clone()
                if li == 0:
                    w = w / m.in_std[None, :]
                    b = b - w @ m.in_mean
                if li == last:
                    w = w * m.out_std / k
                    b = (b * m.out_std + m.out_mean) / k
                r0 = m_i * w.shape[0] if li < last else 0
                c0 = m_i * w.shape[1] if li > 0 else 0
                target = out.layers[li]
                target.weight[r0:r0 + w.shape[0], c0:c0 + w.shape[1]] = w
                if li < last:
                    target.bias[r0:r0 + w.shape[0]] = b
                else:
                    target.bias += b
    return out


def describe(model: MLP) -> str:
    """Short architecture string, e.g. ``14-32x8-1 swish``."""
    hs = model.hidden
    if hs and all(h == hs[0] for h in hs):
        mid = f"{hs[0]}x{len(hs)}"
    else:
        mid = "-".join(str(h) for h in hs)
    return f"{model.n_in}-{mid}-1 {model.activation_name}"


def to_format(model: MLP) -> weights.Mlp:
    """The same network as the weights module's :class:`grf_train.weights.Mlp` (for saving)."""
    net = weights.Mlp([model.n_in, *model.hidden, 1], model.activation_name)
    with torch.no_grad():
        for dst, src in zip(net.layers, model.layers, strict=True):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
        net.set_norm(model.in_mean, model.in_std, model.out_mean, model.out_std)
    return net.eval()
