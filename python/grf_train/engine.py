"""Running trained models for evaluation: through the Rust engine (``grf_rs.Estimator``) when the
binding offers the needed entry point, else through torch on the same weights file.

The functions report which engine produced the numbers (``"grf-infer"`` or ``"torch"``), so
results never silently mix the two.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from grf_train import weights

try:  # the Rust extension; optional while it is being built
    import grf_rs  # type: ignore[import-not-found]
except ImportError:  # pragma: no cover - depends on the environment
    grf_rs = None


def _estimator(path: str | Path) -> Any | None:
    if grf_rs is None or not hasattr(grf_rs, "Estimator"):
        return None
    return grf_rs.Estimator(str(path))


def _first_method(obj: Any, names: tuple[str, ...]) -> Any | None:
    for name in names:
        fn = getattr(obj, name, None)
        if callable(fn):
            return fn
    return None


def _torch_eval(net: weights.Mlp, x: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        out = net(torch.as_tensor(np.asarray(x, dtype=np.float32))).reshape(-1)
    return out.double().numpy()


def stage1_rows(model: str | Path, features: np.ndarray) -> tuple[np.ndarray, str]:
    """Stage-1 output (N) for ready-made feature rows ``[n, 14]`` (e.g. the RaiSim CSV)."""
    est = _estimator(model)
    if est is not None:
        fn = _first_method(est, ("stage1_rows", "stage1_batch", "eval_stage1"))
        if fn is not None:
            return np.asarray(fn(np.ascontiguousarray(features, dtype=np.float64)),
                              dtype=np.float64).reshape(-1), "grf-infer"
    net = weights.load_model(model)["stage1"]
    if net is None:
        raise ValueError(f"{model}: holds no stage-1 network")
    return _torch_eval(net, features), "torch"


def bridge_series(model: str | Path, stage1: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """Bridge output (N) over a stage-1 series at 1 kHz: ``(bridged, valid, engine)``.

    ``valid`` is False until the bridge history is full ((count - 1) * interval rows).
    """
    loaded = weights.load_model(model)
    net, spec = loaded["bridge"], loaded["bridge_features"]
    if net is None or spec is None:
        raise ValueError(f"{model}: holds no bridge network")
    span = (int(spec["count"]) - 1) * int(spec["interval_ms"]) // int(spec.get("period_ms", 1))
    valid = np.arange(len(stage1)) >= span
    est = _estimator(model)
    if est is not None:
        fn = _first_method(est, ("bridge_series", "bridge_log", "eval_bridge"))
        if fn is not None:
            out = np.asarray(fn(np.ascontiguousarray(stage1, dtype=np.float64)),
                             dtype=np.float64).reshape(-1)
            return out, valid, "grf-infer"
    return torch_bridge_series(net, spec, stage1), valid, "torch"


def torch_bridge_series(net: weights.Mlp, spec: dict, stage1: np.ndarray) -> np.ndarray:
    """The Python reference of ``BridgeNet::series``: the network on the windows of the f32
    stage-1 series (histories pre-filled with the first value), plus the drift correction
    (``net.drift``, its thermal state from a cold start at the first row) where the stance gate
    is open. N, one value per row."""
    x = np.asarray(stage1, dtype=np.float32).astype(np.float64)
    w = weights.bridge_features(x, spec)
    out = _torch_eval(net, w)
    drift = getattr(net, "drift", None)
    if drift is not None:
        delta = drift.correction(drift.state(x), x)
        gate = getattr(net, "stance_min", None)
        open_ = np.ones(len(x), dtype=bool) if gate is None else ~(w < gate).any(axis=1)
        out = out + np.where(open_, delta, 0.0)
    return out


def estimate_log(model: str | Path, path: str | Path, cols: dict[str, np.ndarray]
                 ) -> tuple[dict[str, np.ndarray], str]:
    """Both stages over a measured log: ``({"stage1", "bridged", "valid"}, engine)``.

    Through ``grf_rs.Estimator.estimate_log(path)`` when available (runs restart the
    estimator's histories only in the torch path, which builds features per run).
    """
    est = _estimator(model)
    if est is not None and hasattr(est, "estimate_log"):
        out = est.estimate_log(str(path))
        return {k: np.asarray(out[k]) for k in ("stage1", "bridged", "valid")}, "grf-infer"
    loaded = weights.load_model(model)
    net = loaded["stage1"]
    if net is None:
        raise ValueError(f"{model}: holds no stage-1 network")
    s1 = _torch_eval(net, weights.stage1_features(cols, loaded["stage1_features"]))
    spec = loaded["stage1_features"] or weights.STAGE1_FEATURES
    hist = max(int(v) for v in spec["lags_ms"]) // int(spec.get("period_ms", 1))
    valid = np.arange(len(s1)) >= hist
    bridged = np.full(len(s1), np.nan)
    if loaded["bridge"] is not None:
        b, bvalid, _ = bridge_series(model, s1)
        bridged = b
        valid = valid & bvalid
    return {"stage1": s1, "bridged": bridged, "valid": valid}, "torch"


def _grf_infer_binary() -> str | None:
    import os
    import shutil

    root = Path(__file__).resolve().parents[2]
    for cand in (os.environ.get("GRF_INFER_BIN"), shutil.which("grf-infer"),
                 root / ".venv" / "bin" / "grf-infer", root / "target" / "release" / "grf-infer"):
        if cand and Path(cand).exists():
            return str(cand)
    return None


def time_estimate(model: str | Path, repeats: int = 20_000) -> tuple[float, str]:
    """Median time of one stage-1 estimate of ``model`` in ns, and how it was measured.

    In order of preference: the ``grf-infer bench --model M --json`` binary (``stage1_ns``;
    found via ``$GRF_INFER_BIN``, ``PATH``, ``.venv/bin`` or ``target/release``),
    ``grf_rs.Estimator.update`` timed from Python (includes the Python call, so an upper
    bound), torch at batch size 1 (``torch.set_num_threads(1)``, ``inference_mode``).
    """
    import json
    import subprocess
    import time

    exe = _grf_infer_binary()
    if exe is not None:
        try:
            res = subprocess.run([exe, "bench", "--model", str(model), "--json",
                                  "--batches", "500"],
                                 capture_output=True, text=True, timeout=300, check=True)
            data = json.loads(res.stdout.strip().splitlines()[-1])
            return float(data["stage1_ns"]), "grf-infer bench"
        except (subprocess.SubprocessError, OSError, ValueError, KeyError, IndexError):
            pass
    est = _estimator(model)
    if est is not None and hasattr(est, "update"):
        rng = np.random.default_rng(0)
        states = rng.normal(size=(1000, 6)).tolist()
        per_call = []
        for _ in range(max(1, repeats // 1000)):
            t0 = time.perf_counter_ns()
            for s in states:
                est.update(*s)
            per_call.append((time.perf_counter_ns() - t0) / len(states))
        return float(np.median(per_call)), "grf_rs.Estimator.update from Python"
    net = weights.load_model(model)["stage1"]
    if net is None:
        raise ValueError(f"{model}: holds no stage-1 network")
    torch.set_num_threads(1)
    x = torch.zeros(1, net.sizes[0])
    samples = []
    with torch.inference_mode():
        for _ in range(max(1, repeats // 100)):
            t0 = time.perf_counter_ns()
            for _ in range(100):
                net(x)
            samples.append((time.perf_counter_ns() - t0) / 100)
    return float(np.median(samples)), "torch eager (grf-infer not available)"
