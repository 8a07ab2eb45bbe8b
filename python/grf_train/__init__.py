"""grf_train: training, export, evaluation, sweeps and close-the-loop over ``grf_rs``."""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

__all__ = ["__version__", "export_module"]


def export_module(module: Any, path: Any, features: Any = None, **kwargs: Any) -> dict[str, Any]:
    """Export a torch model as ``grf-mlp/1`` weights, exactly or not at all: see
    :func:`grf_train.exporting.export_module` (imported on first use, so that ``import
    grf_train`` stays light)."""
    from grf_train.exporting import export_module as impl

    return impl(module, path, features, **kwargs)
