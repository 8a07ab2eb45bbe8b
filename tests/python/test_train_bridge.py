"""The bridge recipe's linear skip: exact folding into a plain MLP, training, and the Rust engine."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from grf_train import weights
from grf_train.bridge import (
    BridgeRecipe,
    add_linear_skip,
    apply_line,
    evaluate_windows,
    fit_line,
    train_bridge,
    windows,
)
from grf_train.models import MLP, ensemble, to_format


def _random_mlp(n_in: int, activation: str, seed: int) -> MLP:
    torch.manual_seed(seed)
    m = MLP(n_in, [6, 5, 4], activation)
    m.set_normalisation(torch.randn(100, n_in) * 4 + 40, torch.randn(100) * 2 + 37)
    return m


@pytest.mark.parametrize("activation", ["swish", "relu", "identity"])
def test_linear_skip_is_folded_exactly(activation: str) -> None:
    base = _random_mlp(5, activation, 0)
    line = (0.31, 24.5)
    folded = add_linear_skip(base, line, centre=37.0)
    assert folded.hidden == [8, 7, 6] and folded.activation_name == activation
    x = torch.rand(2000, 5, dtype=torch.float32) * 30 + 25
    with torch.no_grad():
        want = base(x).double() + line[0] * x[:, -1].double() + line[1]
        got = folded(x).double()
        plain = base(x).double()
    assert float((got - want).abs().max()) < 1e-4
    # a wrong line would show: the skip really contributes
    assert float((plain - want).abs().max()) > 1.0


def test_linear_skip_on_an_ensemble_and_refused_activations() -> None:
    members = [_random_mlp(4, "swish", s) for s in range(3)]
    ens = ensemble(members)
    folded = add_linear_skip(ens, (0.5, 10.0), centre=30.0)
    x = torch.rand(500, 4) * 20 + 30
    with torch.no_grad():
        want = torch.stack([m(x) for m in members]).mean(0) + 0.5 * x[:, -1] + 10.0
        assert float((folded(x) - want).abs().max()) < 1e-4
    with pytest.raises(ValueError, match="cannot pass exactly"):
        add_linear_skip(_random_mlp(4, "tanh", 0), (1.0, 0.0))
    with pytest.raises(ValueError, match="cannot pass exactly"):
        train_bridge(np.zeros((10, 4)), np.zeros(10), np.zeros((0, 4)), np.zeros(0),
                     BridgeRecipe(count=4, activation="softsign"))


def _series(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    x = 44.0 + 8.0 * np.sin(2 * np.pi * 0.7 * t) + 2.0 * np.sin(2 * np.pi * 1.9 * t + 1.0)
    y = 0.35 * x + 22.0 + 0.8 * np.tanh(np.gradient(x, t) / 20.0) + 0.05 * rng.standard_normal(n)
    return x, y


def test_fit_line_recovers_a_line() -> None:
    w = np.random.default_rng(1).uniform(30, 50, (400, 3))
    a, b = fit_line(w, 0.4 * w[:, -1] + 21.0)
    assert abs(a - 0.4) < 1e-9 and abs(b - 21.0) < 1e-7
    assert np.allclose(apply_line((a, b), w[:2]), 0.4 * w[:2, -1] + 21.0)


def test_skip_recipe_trains_and_runs_in_the_engine(tmp_path: Path) -> None:
    x, y = _series(6000)
    count, interval = 5, 20
    w, t, _ = windows(x, y, [(0, len(x))], count, interval)
    r = BridgeRecipe(count=count, interval_ms=interval, hidden=(8, 8), epochs=4, ensemble=2,
                     batch=128, drift="none")
    model, hists, _ = train_bridge(w, t, w[:0], t[:0], r)
    assert len(hists) == 2 and model.hidden == [18, 18]  # 2 x 8 + the skip's pair
    s, pred = evaluate_windows(model, w, t)
    line = fit_line(w, t)
    line_mse = float(np.mean((apply_line(line, w) - t) ** 2))
    assert s["mse"] < line_mse  # the residual network adds to the fitted line
    none, _, _ = train_bridge(w, t, w[:0], t[:0], BridgeRecipe(**{**r.to_dict(),
                                                                   "hidden": (8, 8),
                                                                   "skip": "none"}))
    assert none.hidden == [16, 16]
    spec = {"count": count, "interval_ms": interval, "period_ms": 1}
    path = weights.save_model(tmp_path / "b.safetensors", bridge=to_format(model),
                              bridge_features=spec, force=True)
    grf_rs = pytest.importorskip("grf_rs")
    if not hasattr(grf_rs, "Estimator"):
        pytest.skip("grf_rs built without Estimator")
    est = grf_rs.Estimator(str(path))
    rust = est.bridge_series(x)
    span = (count - 1) * interval
    assert np.max(np.abs(rust[span:] - pred)) < 1e-4


def test_default_shaped_ensemble_runs_in_the_engine_as_in_torch(tmp_path: Path) -> None:
    """Eight members of 6 x 8 swish plus the skip's pair: the shape grf-infer evaluates one
    member per SIMD lane (``grf_infer::lanes``) must give torch's numbers."""
    grf_rs = pytest.importorskip("grf_rs")
    if not hasattr(grf_rs, "Estimator"):
        pytest.skip("grf_rs built without Estimator")
    count, interval = 40, 5
    members = []
    for seed in range(8):
        torch.manual_seed(seed)
        m = MLP(count, [8] * 6, "swish")
        m.set_normalisation(torch.randn(200, count) * 5 + 44, torch.randn(200) * 3 + 38)
        members.append(m)
    model = add_linear_skip(ensemble(members), (0.35, 22.0), centre=37.0)
    assert model.hidden == [66] * 6
    x, y = _series(3000)
    w, t, _ = windows(x, y, [(0, len(x))], count, interval)
    _, pred = evaluate_windows(model, w, t)
    spec = {"count": count, "interval_ms": interval, "period_ms": 1}
    path = weights.save_model(tmp_path / "b.safetensors", bridge=to_format(model),
                              bridge_features=spec, force=True)
    rust = grf_rs.Estimator(str(path)).bridge_series(x)
    span = (count - 1) * interval
    assert np.max(np.abs(rust[span:] - pred)) < 1e-4
    # the members matter: one member's output weights zeroed moves the estimate
    with torch.no_grad():
        members[3].layers[-1].weight.zero_()
    _, moved = evaluate_windows(add_linear_skip(ensemble(members), (0.35, 22.0), centre=37.0),
                                w, t)
    assert np.max(np.abs(moved - pred)) > 1e-3


def _moves_and_rests(seconds: int, drift_per_s: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """1 kHz stage-1 series: 2 s sine moves between 1.5 s rests at varying levels, and a
    measured force ``0.4 x + 20`` that drifts by ``drift_per_s``."""
    rng = np.random.default_rng(seed)
    xs = []
    while sum(len(s) for s in xs) < seconds * 1000:
        level = 45 + rng.uniform(-3, 3)
        xs.append(level + 8 * np.sin(np.linspace(0, 4 * np.pi, 2000)))
        xs.append(np.full(1500, level))
    x = np.concatenate(xs)[: seconds * 1000]
    t = np.arange(len(x)) / 1000.0
    y = 0.4 * x + 20 + drift_per_s * t + rng.normal(0, 0.02, len(x))
    return x, y


def test_rest_drift_finds_a_drift_and_no_drift_where_none_is() -> None:
    from grf_train.bridge import rest_drift

    x, y = _moves_and_rests(120, -0.02, 0)
    d = rest_drift(x, y)
    assert len(d["times_s"]) >= 20
    assert d["slope_n_per_s"] == pytest.approx(-0.02, rel=0.15)
    assert d["spearman"] < -0.9 and d["p_value"] < 1e-3
    flat = rest_drift(*_moves_and_rests(120, 0.0, 1))
    assert abs(flat["slope_n_per_s"]) < 0.002 and flat["p_value"] > 1e-3
    with pytest.raises(ValueError, match="rests"):
        rest_drift(np.sin(np.arange(5000) / 50.0), np.zeros(5000))


def test_seed_spread_scores_singles_groups_and_their_average() -> None:
    from grf_train.bridge import seed_spread

    x, y = _moves_and_rests(40, 0.0, 2)
    y = y + 0.5 * np.sin(np.arange(len(x)) / 37.0)  # something for the networks to miss
    recipe = BridgeRecipe(count=5, interval_ms=5, hidden=(4, 4), epochs=2, batch=512,
                          drop_head=0.0)
    sp = seed_spread(x, y, recipe, members=4, group=2)
    assert len(sp["single"]) == 4 and len(sp["groups"]) == 2
    assert len(set(np.round(sp["single"], 9))) == 4  # the seeds differ
    # the average of networks never scores worse than their mean score (Jensen)
    assert sp["all"] <= float(np.mean(sp["single"])) + 1e-12
    assert all(g <= max(sp["single"]) for g in sp["groups"])
    # without a group size, the groups are the recipe's ensemble size
    by_recipe = seed_spread(x, y, replace(recipe, ensemble=2), members=4)
    assert by_recipe["group"] == 2 and by_recipe["groups"] == sp["groups"]


def test_stance_gate_trains_on_stance_windows_and_both_engines_pass_stage1_through(
        tmp_path: Path) -> None:
    x, y = _series(6000)
    x[3000:3100] = 0.0  # 100 ms of flight: stage 1 floored at 0 N, the load cell at 0 N
    y[3000:3100] = 0.0
    count, interval = 5, 20
    span = (count - 1) * interval
    w, t, _ = windows(x, y, [(0, len(x))], count, interval)
    r = BridgeRecipe(count=count, interval_ms=interval, hidden=(8, 8), epochs=3, ensemble=1,
                     batch=128, stance_min=5.0, drift="none")
    model, _, _ = train_bridge(w, t, w[:0], t[:0], r)
    closed = w.min(axis=1) < r.stance_min
    assert closed.sum() == 100 + span  # the flight and the windows reaching back into it
    s, pred = evaluate_windows(model, w, t, r.stance_min)
    np.testing.assert_array_equal(pred[closed], w[closed, -1])
    free = evaluate_windows(model, w, t)[1]
    assert np.abs(free[closed]).min() > 1.0, "ungated, the bridge does not say 0 in flight"
    np.testing.assert_array_equal(pred[~closed], free[~closed])
    with pytest.raises(ValueError, match="no training window is in stance"):
        train_bridge(w, t, w[:0], t[:0], BridgeRecipe(**{**r.to_dict(), "hidden": (8, 8),
                                                         "stance_min": 1e6}))
    # The file carries the gate; torch and grf-infer both apply it.
    net = to_format(model)
    net.stance_min = r.stance_min
    spec = {"count": count, "interval_ms": interval, "period_ms": 1}
    path = weights.save_model(tmp_path / "b.safetensors", bridge=net, bridge_features=spec)
    back = weights.load_model(path)
    assert back["bridge_stance_min"] == 5.0 and back["bridge"].stance_min == 5.0
    with torch.no_grad():
        torch_pred = back["bridge"](torch.tensor(w, dtype=torch.float32)).numpy().ravel()
    np.testing.assert_allclose(torch_pred, pred, atol=1e-4)
    grf_rs = pytest.importorskip("grf_rs")
    rust = grf_rs.Estimator(str(path)).bridge_series(x)
    np.testing.assert_allclose(rust[span:], pred, atol=1e-4)
    ckpt = weights.save_checkpoint(tmp_path / "b.pt", bridge=back["bridge"], bridge_features=spec)
    assert weights.load_checkpoint(ckpt)["bridge"].stance_min == 5.0


def test_the_automatic_stance_gate_scales_with_the_stage1_level() -> None:
    from grf_train.bridge import STANCE_AUTO_FRACTION, stance_gate

    assert BridgeRecipe().stance_min == "auto"
    assert stance_gate("auto", np.array([40.0, 46.0, 60.0])) == pytest.approx(
        STANCE_AUTO_FRACTION * 46.0)
    assert stance_gate("auto", np.array([4.0, 4.6, 6.0])) == pytest.approx(0.46)  # a light robot
    assert stance_gate("auto", np.array([-1.0, 0.0, 0.5])) is None  # no stance level: no gate
    assert stance_gate(5.0, np.zeros(3)) == 5.0 and stance_gate(None, np.ones(3)) is None
    with pytest.raises(ValueError, match="'auto' or None"):
        stance_gate("often", np.ones(3))

