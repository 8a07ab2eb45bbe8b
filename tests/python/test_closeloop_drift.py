"""Close-the-loop's time-varying effects (closeloop.drift) on logs with a known injected drift."""

from pathlib import Path

import numpy as np
import pytest
from grf_train.closeloop import drift as slow
from grf_train.closeloop.report import markdown

DT = 0.001


def stage1_like(seconds: float, seed: int) -> np.ndarray:
    """A stage-1-like estimate (N): stance around 45 N with 0.3-0.8 Hz squats and rests, and
    unloaded spells (the leg lifted, 0 N) in which a motor cools."""
    rng = np.random.default_rng(seed)
    n = int(seconds / DT)
    t = np.arange(n) * DT
    x = np.full(n, 45.0)
    i = 0
    while i < n:
        kind = rng.uniform()
        if kind < 0.15:  # unloaded spell
            length = int(rng.uniform(5.0, 15.0) / DT)
            x[i:i + length] = 0.0
        else:
            f = rng.uniform(0.3, 0.8)
            length = int(rng.integers(2, 5) / f / DT)
            seg = slice(i, min(i + length, n))
            x[seg] += rng.uniform(5, 12) * np.sin(2 * np.pi * f * (t[seg] - t[i]))
        i += length + int(rng.uniform(1.0, 3.0) / DT)
    return x


def log(seconds: float = 300.0, seed: int = 0, tau: float = 40.0, kappa: float = 0.0,
        zero: float = 0.0, zero_tau: float = 150.0) -> tuple[np.ndarray, np.ndarray]:
    """``(estimate, load cell)``: the load cell reads the true force ``0.4 x + 20`` where the
    foot is loaded, less a thermal torque-constant drift ``kappa theta`` of it (``theta`` the
    first-order state of the squared estimate over 45 N, time constant ``tau``), plus a zero
    drift ``zero (1 - exp(-t / zero_tau))`` and noise."""
    rng = np.random.default_rng(seed + 1)
    x = stage1_like(seconds, seed)
    theta = slow.first_order((x / 45.0) ** 2, tau, DT)
    loaded = x > 0
    g = np.where(loaded, (0.4 * x + 20.0) * (1.0 - kappa * theta), 0.0)
    t = np.arange(len(x)) * DT
    g = g + zero * -np.expm1(-t / zero_tau) + rng.normal(0, 0.2, len(x))
    return x + rng.normal(0, 0.1, len(x)), g


def analyse(x: np.ndarray, g: np.ndarray) -> dict:
    n = len(x)
    fit = np.arange(n) < int(0.6 * n)
    return slow.analyse({"estimate": x, "grf": g}, x, g, DT, fit, ~fit, bootstrap=40)


def test_injected_thermal_drift_is_recovered_within_20_percent() -> None:
    x, g = log(tau=40.0, kappa=0.08)
    r = analyse(x, g)
    assert r["effect"] == "thermal", r["verdict"]
    p = r["params"]
    assert p["tau_s"] == pytest.approx(40.0, rel=0.2)
    # g = 0.4 x (1 - kappa theta) + ...: the state's gain term is -0.4 kappa per unit state
    assert p["thermal_gain"] == pytest.approx(-0.4 * 0.08, rel=0.2)
    assert r["heldout_rmse_after"] < 0.5 * r["heldout_rmse_before"]
    assert r["physical"]["torque_per_amp_fall_per_state"] == pytest.approx(0.08, rel=0.2)
    assert r["vs_null"]["mse_reduction"] > 0  # beats the linear-in-time null model


def test_no_drift_is_reported_as_none() -> None:
    x, g = log(kappa=0.0)
    r = analyse(x, g)
    assert r["effect"] == "none", r["verdict"]
    assert r["verdict"].startswith("no drift named")


def test_load_cell_zero_drift_is_not_mistaken_for_thermal() -> None:
    x, g = log(kappa=0.0, zero=-2.0, zero_tau=150.0)
    r = analyse(x, g)
    assert r["effect"] == "load_cell_zero", r["verdict"]
    assert r["params"]["zero_offset"] == pytest.approx(-2.0, rel=0.3)


def test_section_writes_the_residual_time_plot_and_markdown(tmp_path: Path) -> None:
    x, g = log(seconds=120.0, tau=20.0, kappa=0.08)
    n = len(x)
    fit = np.arange(n) < int(0.6 * n)
    d = slow.section({"estimate": x, "grf": g}, x, g, DT, fit, ~fit, tmp_path, bootstrap=20)
    assert (tmp_path / d["plot"]).is_file()
    text = "\n".join(slow.markdown(d))
    assert "thermal" in text and "linear_time" in text and "load_cell_zero" in text
    report = {"kind": "estimate", "samples": n, "duration_s": n * DT, "robot": None,
              "split": {"fit_s": [0, 72], "heldout_s": [72, 120]}, "decision": "x", "effects": [],
              "rmse_before": 1.0, "rmse_after": 1.0, "r2_before": 0.0, "r2_after": 0.0,
              "unexplained": "", "drift": d, "timing": {}}
    assert "Drift over time" in markdown(report)


FRICTION = 1.0  # N: the static-friction offset of belt_log


def belt_log(seconds: float = 60.0, relax: float = 0.0, tau_b: float = 30.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(estimate, load cell)``: squats with rests, the estimate carrying a static-friction
    offset of the sign of the last motion (:data:`FRICTION` in force) that falls by ``relax`` of itself as the belt's
    tension relaxes, ``1 - exp(-t / tau_b)``."""
    from grf_train.closeloop.signal_level import direction_state

    rng = np.random.default_rng(seed)
    x = stage1_like(seconds, seed)
    x = np.where(x > 0, x, 45.0)  # stance throughout
    g = 0.4 * x + 20.0
    t = np.arange(len(x)) * DT
    kept = 1.0 - relax * -np.expm1(-t / tau_b)
    d = direction_state(x, DT, 0.1, 10.0)
    # the direction state as close-loop sees it, on the estimate that carries the offset
    d = direction_state(x + FRICTION * d * kept / 0.4, DT, 0.1, 10.0)
    est = x + FRICTION * d * kept / 0.4 + rng.normal(0, 0.1, len(x))
    return est, g + rng.normal(0, 0.2, len(x))


def test_belt_relaxation_is_fitted_with_its_time_constant_and_friction_change() -> None:
    est, g = belt_log(relax=0.5, tau_b=20.0)
    n = len(g)
    fit = np.arange(n) < int(0.7 * n)
    inner_fit, inner_val = fit & (np.arange(n) < int(0.5 * n)), fit & (np.arange(n) >= int(0.5 * n))
    m = slow.mechanical(est, g, DT, fit, inner_fit, inner_val, steps=60)
    terms, pred, key, inner = m["belt_relaxation"]
    assert key == "tau_b_s" and terms["tau"] in (10.0, 30.0)
    # the friction offset in force: -FRICTION (the estimate says more than the load cell in the
    # direction of the last motion), half of it relaxing away; the direction state close-loop
    # computes from the estimate misses some of the flips, which shrinks both terms a little
    assert -1.25 * FRICTION < terms["params"]["friction"] < -0.7 * FRICTION
    assert 0.2 * FRICTION < terms["params"]["friction_change"] < 0.8 * FRICTION
    assert terms["sigma"]["friction_change"] < 0.15 * FRICTION
    assert set(m) == set(slow.MECHANICAL)
