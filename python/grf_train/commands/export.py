"""``grf-train export``: write a model as ``grf-mlp/1`` safetensors for the Rust runtime.

Sources: the authors' TorchScript stage-1 model (``--torchscript``), a training checkpoint
(``--checkpoint``, format ``grf-ckpt/1`` from :mod:`grf_train.weights`), or an existing weights
file to re-pack (``--weights``, e.g. to combine a stage-1 file with a bridge file). The output is
written atomically and only replaced with ``--force``. With ``--check`` the written file is loaded
back through ``grf_rs.Estimator`` and compared against torch on random inputs (standard normal
features, so outputs can be far outside the training range: the relative difference
``|rust - torch| / max(1, |torch|)`` is the meaningful figure there).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from grf_train import weights

NAME = "export"
HELP = "write a model as safetensors for the Rust runtime"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--torchscript", type=Path, help="TorchScript stage-1 MLP (e.g. ../shared/peer/author-stage1-model1.pt)")
    src.add_argument("--checkpoint", type=Path, help="training checkpoint (grf-ckpt/1, torch.save dict)")
    src.add_argument("--weights", type=Path, help="existing grf-mlp/1 file (stage 1 and/or bridge)")
    parser.add_argument("--bridge", type=Path, help="take the bridge from this grf-mlp/1 file or checkpoint")
    parser.add_argument("--out", type=Path, required=True, help="output .safetensors path")
    parser.add_argument("--force", action="store_true", help="overwrite an existing output file")
    parser.add_argument("--activation", default="swish", help="activation of a TorchScript model (default swish)")
    parser.add_argument("--check", action="store_true", help="load the result with grf_rs and compare with torch")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _load_any(path: Path) -> dict[str, Any]:
    if path.suffix == ".safetensors":
        return weights.load_model(path)
    return weights.load_checkpoint(path)


def _check(out: Path, model: dict[str, Any]) -> dict[str, float]:
    """Max |rust - torch| on random inputs for each stage present."""
    import grf_rs
    import numpy as np
    import torch

    est = grf_rs.Estimator(str(out))
    rng = np.random.default_rng(0)
    result: dict[str, float] = {}
    if model.get("stage1") is not None:
        net = model["stage1"]
        x = rng.normal(size=(2000, net.sizes[0]))
        with torch.inference_mode():
            ref = net(torch.tensor(x, dtype=torch.float32)).numpy()[:, 0].astype(np.float64)
        diff = np.abs(est.stage1_rows(x) - ref)
        result["stage1_max_abs_diff"] = float(np.max(diff))
        result["stage1_max_rel_diff"] = float(np.max(diff / np.maximum(1.0, np.abs(ref))))
    if model.get("bridge") is not None:
        net = model["bridge"]
        from grf_train.engine import torch_bridge_series

        y = 40.0 + 5.0 * np.sin(np.arange(3000) * 0.01)
        ref = torch_bridge_series(net, model.get("bridge_features") or weights.BRIDGE_FEATURES, y)
        diff = np.abs(est.bridge_series(y) - ref)
        result["bridge_max_abs_diff"] = float(np.max(diff))
        result["bridge_max_rel_diff"] = float(np.max(diff / np.maximum(1.0, np.abs(ref))))
    return result


def run(args: argparse.Namespace) -> int:
    if args.out.exists() and not args.force:
        raise FileExistsError(f"{args.out} exists (use --force to overwrite)")
    if args.torchscript is not None:
        net = weights.convert_torchscript(args.torchscript, activation=args.activation)
        model: dict[str, Any] = {
            "stage1": net,
            "stage1_features": None,
            "bridge": None,
            "bridge_features": None,
            "info": {"source": str(args.torchscript), "converted_from": "torchscript"},
        }
    elif args.checkpoint is not None:
        model = weights.load_checkpoint(args.checkpoint)
    else:
        model = weights.load_model(args.weights)
    if args.bridge is not None:
        other = _load_any(args.bridge)
        if other.get("bridge") is None:
            raise ValueError(f"{args.bridge}: holds no bridge")
        model["bridge"], model["bridge_features"] = other["bridge"], other["bridge_features"]
        info = dict(model.get("info") or {})
        info["bridge_source"] = str(args.bridge)
        model["info"] = info
    path = weights.save_model(
        args.out,
        stage1=model.get("stage1"),
        bridge=model.get("bridge"),
        stage1_features=model.get("stage1_features"),
        bridge_features=model.get("bridge_features"),
        info=model.get("info"),
        force=args.force,
    )
    summary: dict[str, Any] = {
        "out": str(path),
        "stage1_sizes": model["stage1"].sizes if model.get("stage1") is not None else None,
        "bridge_sizes": model["bridge"].sizes if model.get("bridge") is not None else None,
        "bytes": path.stat().st_size,
    }
    if args.check:
        summary.update(_check(path, model))
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key}: {value}")
    return 0
