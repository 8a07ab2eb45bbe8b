"""``grf-train export``: write a model as ``grf-mlp/1`` safetensors for the Rust runtime.

Sources, each read for its layers *and* activations (:mod:`grf_train.torch_import`):

* ``--torchscript M.pt``: a TorchScript archive, from its ``forward`` graph (an archive of
  parameters only needs ``--activation``, unless it is the authors' documented model);
* ``--exported M.pt2``: a ``torch.export`` program (``torch.export.save``), from its graph;
* ``--state-dict SD.pt|SD.safetensors --activation A [--sizes 14,32,1]``: Linear layers in key
  order with the given activation (a state dict holds no graph);
* ``--checkpoint C.pt``: a training checkpoint (``grf-ckpt/1``);
* ``--weights W.safetensors``: an existing ``grf-mlp/1`` file to re-pack (e.g. with ``--bridge``);
* ``--from-onnx M.onnx``: an ONNX MLP (Gemm or MatMul+Add layers, the engine's activations;
  :mod:`grf_train.onnx_import`), checked against the file run by onnxruntime.

With ``--onnx`` the output is the two-stage estimator as one ONNX graph (``--out M.onnx``;
:mod:`grf_train.onnx_export`) instead of safetensors, and ``--check`` also compares it, run by
onnxruntime, with grf-infer on the same weights.

A layer the engine cannot run (LayerNorm, GELU, a residual add, ...) is refused by name. The file
is loaded back through the runtime before it is kept (so a wrong input width, lag or feature
JSON is refused and nothing is written), and with ``--check`` compared with the original model
on a few thousand random rows: above ``--tolerance`` of ``|engine - original| / max(1,
|original|)`` the command fails and nothing is written. An existing ``--out`` is replaced only
with ``--force``, and only by a file that passed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from grf_train import exporting, weights

NAME = "export"
HELP = "write a model as safetensors for the Rust runtime"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--torchscript", type=Path, help="TorchScript stage-1 MLP (e.g. ../shared/peer/author-stage1-model1.pt)")
    src.add_argument("--exported", type=Path, help="torch.export program (.pt2, torch.export.save)")
    src.add_argument("--state-dict", type=Path, help="state dict (torch.save .pt or plain .safetensors); needs --activation")
    src.add_argument("--checkpoint", type=Path, help="training checkpoint (grf-ckpt/1, torch.save dict)")
    src.add_argument("--weights", type=Path, help="existing grf-mlp/1 file (stage 1 and/or bridge)")
    src.add_argument("--from-onnx", type=Path, help="ONNX MLP (Gemm or MatMul+Add layers with Relu, "
                     "Tanh, Softsign or swish between them)")
    parser.add_argument("--bridge", type=Path, help="take the bridge from this grf-mlp/1 file or checkpoint")
    parser.add_argument("--out", type=Path, required=True, help="output .safetensors path (.onnx with --onnx)")
    parser.add_argument("--onnx", action="store_true",
                        help="write the two-stage estimator as one ONNX graph (stage 1 with its "
                        "normalisation, prior and floor, then the bridge) instead of safetensors")
    parser.add_argument("--force", action="store_true", help="replace an existing output file (after the new one passes)")
    parser.add_argument("--activation", choices=weights.ACTIVATIONS,
                        help="activation of a state dict or of a parameters-only TorchScript archive "
                        "(with a graph it must agree with the graph)")
    parser.add_argument("--sizes", help="layer sizes of a state dict, e.g. 14,32,32,1 (checked against its tensors)")
    parser.add_argument("--features", help="stage-1 feature specification, JSON text or a JSON file "
                        f"(default {json.dumps(weights.STAGE1_FEATURES)})")
    parser.add_argument("--check", action="store_true",
                        help="compare the written file, run through grf-infer, with the original model "
                        "(with --onnx also onnxruntime on the ONNX file with grf-infer)")
    parser.add_argument("--tolerance", type=float, default=exporting.TOLERANCE,
                        help="--check fails above this |engine - original| / max(1, |original|) "
                        f"(default {exporting.TOLERANCE:g})")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _load_any(path: Path) -> dict[str, Any]:
    if path.suffix == ".safetensors":
        return weights.load_model(path)
    return weights.load_checkpoint(path)


def _sizes(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        sizes = [int(s) for s in text.replace(" ", "").split(",") if s]
    except ValueError:
        raise ValueError(f"--sizes {text!r}: expected integers separated by commas, e.g. 14,32,32,1") from None
    if len(sizes) < 2 or any(s < 1 for s in sizes):
        raise ValueError(f"--sizes {text!r}: need at least two positive sizes")
    return sizes


def _model(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any], str]:
    """(model dict, references per stage, what the references are)."""
    from grf_train import torch_import

    if args.activation is not None and (args.checkpoint or args.weights or args.exported
                                        or args.from_onnx):
        raise ValueError("--activation applies to --state-dict and --torchscript only (the other "
                         "sources name their activation)")
    if args.sizes is not None and not args.state_dict:
        raise ValueError("--sizes applies to --state-dict only")
    imported = None
    if args.torchscript is not None:
        imported = torch_import.from_torchscript(args.torchscript, args.activation)
    elif args.exported is not None:
        imported = torch_import.load_exported(args.exported)
    elif args.from_onnx is not None:
        from grf_train import onnx_import

        imported = onnx_import.load_onnx(args.from_onnx)
    elif args.state_dict is not None:
        if args.activation is None:
            raise ValueError(f"{args.state_dict}: a state dict holds no activation: give --activation")
        imported = torch_import.load_state_dict_file(args.state_dict, args.activation, _sizes(args.sizes))
    if imported is not None:
        model: dict[str, Any] = {"stage1": imported.net, "stage1_features": None, "bridge": None,
                                 "bridge_features": None, "info": imported.info}
        refs: dict[str, Any] = {"stage1": imported.reference}
        kind = imported.reference_kind
    else:
        model = weights.load_checkpoint(args.checkpoint) if args.checkpoint else weights.load_model(args.weights)
        refs = {k: model[k] for k in ("stage1", "bridge") if model.get(k) is not None}
        kind = "the networks as stored in the source file"
    if args.features is not None:
        if model.get("stage1") is None:
            raise ValueError("--features: the source holds no stage 1")
        model["stage1_features"] = exporting.parse_features(args.features)
    if args.bridge is not None:
        other = _load_any(args.bridge)
        if other.get("bridge") is None:
            raise ValueError(f"{args.bridge}: holds no bridge")
        model["bridge"], model["bridge_features"] = other["bridge"], other["bridge_features"]
        refs["bridge"] = other["bridge"]
        info = dict(model.get("info") or {})
        info["bridge_source"] = str(args.bridge)
        model["info"] = info
    return model, refs, kind


def run(args: argparse.Namespace) -> int:
    if args.out.exists() and not args.force:
        raise FileExistsError(f"{args.out} exists (use --force to overwrite)")
    if args.onnx != (args.out.suffix == ".onnx"):
        raise ValueError(f"--out {args.out}: " + ("--onnx writes an ONNX file, name it *.onnx"
                                                  if args.onnx else
                                                  "give --onnx to write ONNX (without it the "
                                                  "output is safetensors, *.safetensors)"))
    model, refs, kind = _model(args)
    if args.onnx:
        from grf_train import onnx_export

        summary = onnx_export.write_onnx(args.out, model, refs, force=args.force, check=args.check,
                                         tolerance=args.tolerance)
    else:
        summary = exporting.write_checked(args.out, model, refs, force=args.force,
                                          tolerance=args.tolerance if args.check else None)
    if args.check:
        summary["reference"] = kind
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key}: {value}")
    return 0
