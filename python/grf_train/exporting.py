"""Writing a weights file that the runtime runs exactly as the original model, or nothing.

:func:`write_checked` is the one place ``grf-train export`` and :func:`export_module` write:
the file goes to a temporary path beside the target, is loaded back through the runtime
(``grf_rs.Estimator``, the same loader as ``grf-infer`` and ``leg-driver``), optionally compared
with the *original* model on :data:`CHECK_ROWS` inputs, and only then renamed over the target.
A file the runtime refuses, or one that fails the comparison, is never left behind, and an
existing target is untouched until the new file has passed.

The comparison figure is ``|engine - original| / max(1, |original|)`` per row (absolute for
outputs within 1 N, relative beyond), on standard-normal inputs: random inputs may lie far
outside the training range, where outputs are large.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from grf_train import weights
from grf_train.atomic import atomic_path

#: Default largest allowed ``|engine - original| / max(1, |original|)`` of ``--check``.
TOLERANCE = 1e-4
#: Rows of random input ``--check`` compares on.
CHECK_ROWS = 2000

Reference = Callable[[torch.Tensor], torch.Tensor]


class CheckFailed(ValueError):
    """The written file does not reproduce the original model within the tolerance."""


def parse_features(text: str | Mapping[str, Any] | None, what: str = "--features") -> dict[str, Any] | None:
    """A feature specification from a JSON string, a path to a JSON file or a mapping."""
    if text is None:
        return None
    if isinstance(text, Mapping):
        spec: Any = dict(text)
    else:
        raw = str(text)
        if not raw.lstrip().startswith("{") and Path(raw).is_file():
            raw = Path(raw).read_text()
        try:
            spec = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{what}: not valid JSON ({exc})") from None
    if not isinstance(spec, dict):
        raise ValueError(f"{what}: expected a JSON object such as "
                         f"{json.dumps(weights.STAGE1_FEATURES)}")
    return spec


def check_stage1_features(spec: Mapping[str, Any], n_inputs: int) -> None:
    """Refuse a stage-1 feature spec whose column count differs from the network's inputs (the
    runtime checks the rest when the file is loaded back)."""
    try:
        n = len(list(spec["signals"])) * len(list(spec["lags_ms"])) + len(list(spec.get("torques", [])))
    except (KeyError, TypeError) as exc:
        raise ValueError(f"stage-1 features: expected keys signals, lags_ms, torques, period_ms "
                         f"(got {json.dumps(dict(spec))}): {exc}") from None
    if n != n_inputs:
        raise ValueError(f"stage-1 features select {n} input columns "
                         f"({len(spec['signals'])} signals x {len(spec['lags_ms'])} lags + "
                         f"{len(spec.get('torques', []))} torques), the network takes {n_inputs}: "
                         "give the model's feature specification with --features")


def _inputs(n_rows: int, width: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n_rows, width))
    return x.astype(np.float32).astype(np.float64)


def _run_reference(ref: Reference, x: np.ndarray) -> np.ndarray:
    dtype = torch.float32
    if isinstance(ref, torch.nn.Module):
        p = next(iter(ref.parameters()), None)
        if p is not None and p.dtype.is_floating_point:
            dtype = p.dtype
    with torch.inference_mode():
        try:
            y = ref(torch.as_tensor(x, dtype=dtype))
        except Exception as exc:  # a user's forward may raise anything
            raise ValueError(f"the original model failed on a [{x.shape[0]}, {x.shape[1]}] "
                             f"input: {weights.first_line(exc)}") from exc
    y = torch.as_tensor(y).detach().to(torch.float64).reshape(x.shape[0], -1)
    if y.shape[1] != 1:
        raise ValueError(f"the original model returns {y.shape[1]} values per row, expected 1")
    return y[:, 0].numpy()


def compare(path: Path, references: Mapping[str, Reference], rows: int = CHECK_ROWS,
            bridge_features: Mapping[str, Any] | None = None) -> dict[str, float]:
    """Max ``|engine - original|`` and the relative figure, per stage, on ``rows`` random rows
    (the bridge: over a ``rows``-tick random walk of stage-1 outputs around 40 N)."""
    import grf_rs

    est = grf_rs.Estimator(str(path))
    out: dict[str, float] = {}
    for stage, ref in references.items():
        if stage == "stage1":
            x = _inputs(rows, est.stage1_sizes[0])
            got = np.asarray(est.stage1_rows(x), dtype=np.float64)
        else:
            rng = np.random.default_rng(1)
            y = 40.0 + np.cumsum(rng.normal(scale=0.5, size=rows))
            y = y.astype(np.float32).astype(np.float64)
            x = weights.bridge_features(y, bridge_features)
            got = np.asarray(est.bridge_series(y), dtype=np.float64)
        if stage == "bridge" and getattr(ref, "drift", None) is not None:
            # a bridge with a drift correction: the reference runs its run-time state too
            from grf_train.engine import torch_bridge_series

            want = torch_bridge_series(ref, dict(bridge_features or weights.BRIDGE_FEATURES), y)
        else:
            want = _run_reference(ref, x)
        diff = np.abs(got - want)
        diff[~np.isfinite(diff)] = np.inf
        out[f"{stage}_max_abs_diff"] = float(np.max(diff))
        out[f"{stage}_max_rel_diff"] = float(np.max(diff / np.maximum(1.0, np.abs(want))))
    return out


def write_checked(
    out: str | os.PathLike[str],
    model: Mapping[str, Any],
    references: Mapping[str, Reference] | None = None,
    *,
    force: bool = False,
    tolerance: float | None = TOLERANCE,
    rows: int = CHECK_ROWS,
) -> dict[str, Any]:
    """Write ``model`` (the dict :func:`grf_train.weights.load_model` returns) to ``out``.

    ``references`` maps ``"stage1"``/``"bridge"`` to the original model's forward; with
    ``tolerance`` (``None``: no comparison) each is compared with the written file through the
    runtime and :class:`CheckFailed` is raised above it. Raises ``FileExistsError`` when ``out``
    exists and not ``force``, ``ValueError`` when the runtime refuses the file. Returns a
    summary (sizes, bytes, comparison figures, ``tolerance``).
    """
    import grf_rs

    out = Path(out)
    if out.exists() and not force:
        raise FileExistsError(f"{out} exists (use --force to overwrite)")
    if tolerance is not None and not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number, got {tolerance}")
    s1, br = model.get("stage1"), model.get("bridge")
    if s1 is not None and model.get("stage1_features") is not None:
        check_stage1_features(model["stage1_features"], int(s1.sizes[0]))
    elif s1 is not None:
        check_stage1_features(weights.STAGE1_FEATURES, int(s1.sizes[0]))
    summary: dict[str, Any] = {
        "out": str(out),
        "stage1_sizes": s1.sizes if s1 is not None else None,
        "stage1_activation": s1.activation if s1 is not None else None,
        "bridge_sizes": br.sizes if br is not None else None,
    }
    with atomic_path(out, suffix=".safetensors") as tmp:
        weights.save_model(
            tmp,
            stage1=s1,
            bridge=br,
            stage1_features=model.get("stage1_features"),
            bridge_features=model.get("bridge_features"),
            info=model.get("info"),
            force=True,
        )
        try:
            grf_rs.Estimator(str(tmp))
        except ValueError as exc:
            raise ValueError(f"{out}: not written, the runtime refuses it: "
                             f"{str(exc).replace(str(tmp), 'the file')}") from None
        if tolerance is not None:
            figures = compare(tmp, references or {}, rows, model.get("bridge_features"))
            summary.update(figures)
            summary["tolerance"] = tolerance
            summary["check_rows"] = rows
            bad = {k: v for k, v in figures.items() if k.endswith("rel_diff") and not v <= tolerance}
            if bad:
                worst = ", ".join(f"{k} {v:.3g}" for k, v in bad.items())
                raise CheckFailed(f"{out}: check failed, the written file differs from the original "
                                  f"model by {worst} > tolerance {tolerance:g} "
                                  f"(|engine - original| / max(1, |original|) on {rows} random "
                                  "rows); nothing was written")
        if out.exists() and not force:
            raise FileExistsError(f"{out} exists (use --force to overwrite)")
        size = tmp.stat().st_size
    summary["bytes"] = size
    return summary


def export_module(
    module: Any,
    path: str | os.PathLike[str],
    features: str | Mapping[str, Any] | None = None,
    *,
    activation: str | None = None,
    sizes: list[int] | None = None,
    force: bool = False,
    check: bool = True,
    tolerance: float = TOLERANCE,
    info: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Export a stage-1 model from this Python process as ``grf-mlp/1``.

    ``module``: an ``nn.Module`` (traced with ``torch.export``), a ``ScriptModule``, an
    ``ExportedProgram``, or a state dict (then ``activation`` is required and ``sizes``
    optional). ``features``: its input specification (JSON text, a JSON file or a mapping;
    default :data:`grf_train.weights.STAGE1_FEATURES`), whose column count must be the model's
    input width. The layers and activations are read from the model; anything the engine cannot
    run raises :class:`grf_train.torch_import.UnsupportedModel` naming the layer. With ``check``
    the written file is compared with ``module`` itself (see :func:`write_checked`). Returns the
    summary of :func:`write_checked` plus ``reference`` (what was compared against).
    """
    from grf_train import torch_import

    spec = parse_features(features, "features")
    if isinstance(module, Mapping):
        if activation is None:
            raise ValueError("a state dict holds no activation: pass activation=")
        imported = torch_import.from_state_dict(module, activation, sizes)
    else:
        width = None
        if spec is not None:
            try:
                width = len(spec["signals"]) * len(spec["lags_ms"]) + len(spec.get("torques", []))
            except (KeyError, TypeError):
                width = None
        imported = torch_import.from_module(module, width)
        if activation is not None and activation != imported.net.activation:
            raise torch_import.UnsupportedModel(
                f"activation {activation!r} given, but the model applies {imported.net.activation!r}")
        if sizes is not None and list(sizes) != imported.net.sizes:
            raise torch_import.UnsupportedModel(
                f"sizes {list(sizes)} given, but the model's layers are {imported.net.sizes}")
    model = {"stage1": imported.net, "stage1_features": spec, "bridge": None, "bridge_features": None,
             "info": {**imported.info, **dict(info or {})}}
    summary = write_checked(path, model, {"stage1": imported.reference}, force=force,
                            tolerance=tolerance if check else None)
    summary["reference"] = imported.reference_kind
    return summary
