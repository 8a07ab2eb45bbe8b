"""The bridge's thermal drift correction: the reference recursion, the file round trip, parity
with grf-infer, and the ``--from-row`` scoring of evaluate and train-bridge."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from grf_train import cli, weights
from grf_train.bridge import (
    BridgeRecipe,
    drift_ref,
    drift_state,
    evaluate_windows,
    train_bridge,
    windows,
)
from grf_train.drift import ThermalDrift, thermal_state
from grf_train.engine import torch_bridge_series
from grf_train.models import to_format


def drifting_series(n: int = 40_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Stage-1-like squats (N) and a measured force whose gain against them falls with a
    thermal state (tau 4 s): the drift a window of stage-1 outputs cannot see."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 1000.0
    x = 45.0 + 8.0 * np.sin(2 * np.pi * 0.5 * t) * (np.sin(2 * np.pi * 0.05 * t) > -0.3)
    theta = thermal_state(x, 4.0, 45.0)
    y = 0.35 * x + 22.0 - theta * (0.08 * (x - 45.0) + 1.5) + rng.normal(0, 0.05, n)
    return x, y


def test_state_is_a_cold_first_order_lag_holding_over_bad_samples() -> None:
    x = np.full(5000, 90.0)
    th = thermal_state(x, 1.0, 45.0)  # u = (90 / 45)^2 = 4
    assert th[0] == pytest.approx(4.0 * -np.expm1(-1e-3))
    assert th[999] == pytest.approx(4.0 * (1 - np.exp(-1.0)), rel=1e-6)
    x[100:200] = np.nan
    held = thermal_state(x, 1.0, 45.0)
    assert np.all(held[100:200] == held[99]) and held[200] > held[99]
    assert thermal_state(np.full(10, -5.0), 1.0, 45.0).max() == 0.0  # a pull does not heat


def test_spec_round_trips_and_bad_specs_are_refused() -> None:
    d = ThermalDrift(tau_s=30.0, ref_n=45.0, gain=-0.05, offset_n=-1.0, centre_n=43.0)
    assert ThermalDrift.from_json(json.dumps(d.to_json())) == d
    for bad, what in (({**d.to_json(), "tau_s": 0.0}, "tau_s"),
                      ({**d.to_json(), "kind": "linear"}, "kind"),
                      ({**d.to_json(), "extra": 1}, "keys"),
                      ({**d.to_json(), "gain": float("nan")}, "gain")):
        with pytest.raises(ValueError, match=what):
            ThermalDrift.from_json(bad)


def test_recipe_recovers_the_drift_and_the_file_carries_it_to_grf_infer(tmp_path: Path) -> None:
    x, y = drifting_series()
    recipe = BridgeRecipe(count=5, interval_ms=5, hidden=(8, 8), epochs=3, ensemble=1,
                          batch=512, drift_tau_s=4.0, stance_min=None)
    ref = drift_ref(x)
    theta = drift_state(x, recipe, ref)
    w, t, rows = windows(x, y, [(0, len(x))], recipe.count, recipe.interval_ms)
    model, _, _ = train_bridge(w, t, w[:0], t[:0], recipe, theta=(theta[rows], theta[:0]),
                               ref_n=ref)
    d = model.drift
    assert d is not None and d.tau_s == 4.0 and d.ref_n == ref
    # the injected state is (x / 45)^2 driven; ref differs a little, so compare the effect
    assert d.gain * (45.0 / ref) ** 2 == pytest.approx(-0.08, rel=0.1)
    s, _ = evaluate_windows(model, w, t, None, theta[rows])
    plain, _, _ = train_bridge(w, t, w[:0], t[:0], BridgeRecipe(**{**recipe.to_dict(),
                                                                   "hidden": (8, 8),
                                                                   "drift": "none"}))
    assert s["mse"] < 0.5 * evaluate_windows(plain, w, t)[0]["mse"]
    with pytest.raises(ValueError, match="thermal state"):
        evaluate_windows(model, w, t)
    net = to_format(model)
    net.drift = d
    spec = {"count": recipe.count, "interval_ms": recipe.interval_ms, "period_ms": 1}
    path = weights.save_model(tmp_path / "b.safetensors", bridge=net, bridge_features=spec)
    assert json.loads(weights.read_metadata(path)["bridge.drift"])["kind"] == "thermal"
    back = weights.load_model(path)
    assert back["bridge"].drift == d
    reference = torch_bridge_series(back["bridge"], spec, x)
    span = (recipe.count - 1) * recipe.interval_ms
    np.testing.assert_allclose(reference[span:], evaluate_windows(model, w, t, None,
                                                                  theta[rows])[1], atol=1e-4)
    ckpt = weights.save_checkpoint(tmp_path / "b.pt", bridge=back["bridge"], bridge_features=spec)
    assert weights.load_checkpoint(ckpt)["bridge"].drift == d
    grf_rs = pytest.importorskip("grf_rs")
    rust = np.asarray(grf_rs.Estimator(str(path)).bridge_series(x))
    assert np.max(np.abs(rust - reference)) <= 1e-5  # parity with the Python reference, N
    # a file without the key (every older file) loads with no drift
    net.drift = None
    old = weights.save_model(tmp_path / "old.safetensors", bridge=net, bridge_features=spec)
    assert "bridge.drift" not in weights.read_metadata(old)
    assert weights.load_model(old)["bridge"].drift is None


def test_from_row_scores_only_the_later_rows(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    x, y = drifting_series(n=30_000)
    data = tmp_path / "session.csv"
    np.savetxt(data, np.c_[x, y], delimiter=",", fmt="%.6f")
    out = tmp_path / "b"
    rc = cli.main(["train-bridge", "--data", str(data), "--out", str(out), "--epochs", "2",
                   "--ensemble", "1", "--jobs", "1", "--no-random", "--count", "5",
                   "--hidden", "8x2", "--drift-tau", "4", "--from-row", "24000", "--json"])
    assert rc == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["cuts"]["test_start"] == 24_000 and m["from_row"] == 24_000
    assert m["contiguous"]["test"]["n"] == 6000  # windows reach back over the cut
    assert m["final"]["drift"]["kind"] == "thermal"
    model = out / "bridge.safetensors"
    rc = cli.main(["evaluate", "--model", str(model), "--data", str(data), "--from-row", "24000",
                   "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["n"] == 6000 and res["from_row"] == 24_000
    assert {"mse", "rmse", "r2", "n"} <= set(res)
    rc = cli.main(["evaluate", "--model", str(model), "--data", str(data), "--json"])
    assert rc == 0
    whole = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert whole["n"] == 30_000 - 20  # the 5 x 5 ms window
    assert cli.main(["evaluate", "--model", str(model), "--data", str(data),
                     "--from-row", "30000"]) == 1
    assert "none would be scored" in capsys.readouterr().err
