"""Matplotlib figures (Agg backend, PNG): estimate vs measured over time, training curves."""

from __future__ import annotations

from pathlib import Path

import matplotlib

from grf_train.atomic import atomic_path

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def save_figure(fig: plt.Figure, path: str | Path, dpi: int = 110) -> str:
    """Write ``fig`` as PNG atomically (temporary file, then rename), close it; returns the path."""
    with atomic_path(path, suffix=".png") as tmp:
        try:
            fig.savefig(tmp, dpi=dpi)
        finally:
            plt.close(fig)
    return str(path)


#: Series longer than this (s) also get a full-resolution zoom on their worst stretch.
ZOOM_AFTER_S = 60.0
#: Length of that zoom (s).
ZOOM_S = 10.0
COLOURS = ["tab:orange", "tab:blue", "tab:green", "tab:red"]


def block_errors(t: np.ndarray, measured: np.ndarray, est: np.ndarray, block_s: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per block of ``block_s`` seconds: centre time (s), bias and RMS of ``est - measured``
    (N) over the block's finite rows; blocks without one are left out."""
    if len(t) == 0:
        return np.empty(0), np.empty(0), np.empty(0)
    edges = np.arange(t.min(), t.max() + block_s, block_s)  # by value: t may restart per run
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, max(len(edges) - 1, 0))
    err = est - measured
    ok = np.isfinite(err)
    n = np.bincount(idx[ok], minlength=len(edges))
    s1 = np.bincount(idx[ok], weights=err[ok], minlength=len(edges))
    s2 = np.bincount(idx[ok], weights=err[ok] ** 2, minlength=len(edges))
    has = n > 0
    centre = edges + block_s / 2
    return centre[has], s1[has] / n[has], np.sqrt(s2[has] / n[has])


def estimate_vs_measured(path: str | Path, t: np.ndarray, measured: np.ndarray,
                         estimates: dict[str, np.ndarray], title: str,
                         spans: list[tuple[float, float, str]] | None = None,
                         max_points: int = 20000, measured_label: str = "measured") -> str:
    """GRF over time (s): the measured curve and one or more estimates (N), as PNG.

    Below it, the last estimate's error per block of time (bias as a line, RMS dashed), so a
    drift or a bad stretch shows at a glance; a series longer than :data:`ZOOM_AFTER_S` also gets a
    full-resolution :data:`ZOOM_S` zoom on the block where the last estimate errs most.
    ``spans`` shades time ranges (e.g. the held-out part). Long series are decimated to
    ``max_points`` for drawing only.
    """
    t = np.asarray(t, dtype=np.float64)
    measured = np.asarray(measured, dtype=np.float64)
    span = float(t.max() - t.min()) if len(t) > 1 else 0.0
    zoom = span > ZOOM_AFTER_S
    heights = [3.0, 3.0, 1.8] if zoom else [3.0, 1.8]
    fig, axes = plt.subplots(len(heights), 1, figsize=(11, 1.5 * sum(heights)),
                             gridspec_kw={"height_ratios": heights})
    ax, ax_err = axes[0], axes[-1]
    step = max(1, len(t) // max_points)
    ax.plot(t[::step], measured[::step], color="black", lw=0.8, label=measured_label)
    for k, (name, est) in enumerate(estimates.items()):
        ax.plot(t[::step], np.asarray(est)[::step], lw=0.7, color=COLOURS[k % len(COLOURS)],
                label=name, alpha=0.85)
    for a, b, label in spans or []:
        ax.axvspan(a, b, color="grey", alpha=0.15, label=label)
    ax.set_ylabel("vertical GRF (N)")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    block_s = max(0.01, span / 150)
    worst = None
    if estimates:  # the last estimate is the output the figure is about
        name, est = list(estimates.items())[-1]
        c, bias, rms = block_errors(t, measured, np.asarray(est, dtype=np.float64), block_s)
        colour = COLOURS[(len(estimates) - 1) % len(COLOURS)]
        ax_err.plot(c, bias, lw=0.9, color=colour, label=f"{name}: bias")
        ax_err.plot(c, rms, lw=0.9, ls="--", color=colour, label=f"{name}: RMS")
        worst = float(c[int(np.argmax(rms))]) if len(c) else None
        ax_err.legend(loc="upper right", fontsize=7, ncol=2)
    ax_err.axhline(0.0, color="black", lw=0.6)
    ax_err.set_ylabel(f"error per {block_s:.3g} s (N)")
    if zoom:
        ax_zoom = axes[1]
        centre = worst if worst is not None else float(t.min()) + ZOOM_S / 2
        lo = min(max(float(t.min()), centre - ZOOM_S / 2), float(t.max()) - ZOOM_S)
        sel = (t >= lo) & (t <= lo + ZOOM_S)
        ax_zoom.plot(t[sel], measured[sel], color="black", lw=0.8)
        for k, est in enumerate(estimates.values()):
            ax_zoom.plot(t[sel], np.asarray(est)[sel], lw=0.7, color=COLOURS[k % len(COLOURS)],
                         alpha=0.85)
        ax_zoom.set_ylabel("vertical GRF (N)")
        ax_zoom.set_title(f"zoom: {ZOOM_S:g} s around the largest error of "
                          f"{list(estimates)[-1] if estimates else 'the estimate'}", fontsize=9)
        ax.axvspan(lo, lo + ZOOM_S, color="tab:red", alpha=0.12)
    for a in axes:
        a.grid(alpha=0.3)
    ax_err.set_xlabel("time (s)")
    fig.tight_layout()
    return save_figure(fig, path)


def training_curves(path: str | Path, histories: dict[str, list[dict]], title: str) -> str:
    """Training and validation MSE (N^2) per epoch, log scale, as PNG."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, epochs in histories.items():
        ep = [r["epoch"] for r in epochs]
        ax.semilogy(ep, [r["train_mse"] for r in epochs], lw=1, label=f"{name} train")
        if epochs and "val_mse" in epochs[0]:
            ax.semilogy(ep, [r["val_mse"] for r in epochs], lw=1, ls="--", label=f"{name} val")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (N^2)")
    ax.set_title(title)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return save_figure(fig, path)
