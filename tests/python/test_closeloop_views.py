"""Close-the-loop's physical views (Rust dynamics via grf_rs) against two simulators."""

import numpy as np
import pytest
from grf_train.closeloop.robot import load_params
from grf_train.closeloop.views import compute_views
from support import refsim, testdata


def _check(cols: dict) -> None:
    p = load_params("default")
    v = compute_views(p, cols, 0.001)
    m = v.stance
    assert m.mean() > 0.5  # stance in motion: rests and reversals are left out
    rj = np.sqrt(np.mean((v.grf - v.joint)[m] ** 2))
    rm = np.sqrt(np.mean((v.grf - v.momentum)[m] ** 2))
    spread = np.std(v.grf[m])
    assert spread > 1.0  # the motion is dynamic
    assert rj < 0.1 * spread and rm < 0.1 * spread, (rj, rm, spread)
    # At rest the base-mass signature is g; in motion it is g plus the base's acceleration.
    sig = v.sig_momentum["extra_base_mass"]
    assert np.median(sig[m]) == pytest.approx(p.gravity, rel=0.02)
    assert np.std(sig[m]) > 0.05


def test_views_match_the_rapier_simulation() -> None:
    _check(testdata.simulate({}, 8.0, seed=3))


def test_views_match_the_independent_simulation() -> None:
    p = load_params("default")
    h = refsim.sine_grid_reference(6.0, 0.001, 3)
    _check(refsim.simulate_stance(p, h, substeps=2))


def test_torque_scale_signature_is_the_torques_grf() -> None:
    p = load_params("default")
    cols = testdata.simulate({}, 4.0, seed=2)
    v = compute_views(p, cols, 0.001)
    m = v.stance
    # Scaling all torques by (1 + s) changes the joint view by s times this signature: at rest
    # the torques carry the weight less the links' own gravity share (which is below the links'
    # weight, 6.4 N).
    w = p.total_mass * p.gravity
    legs = (p.thigh.mass + p.calf.mass) * p.gravity
    assert w - legs < np.median(v.sig_joint["torque_scale"][m]) < w
    assert np.all(v.sig_momentum["torque_scale"] == 0)


def test_joint_stops_and_saturation_are_left_out() -> None:
    # Random sines drive the knee onto its stop and the motors into saturation; neither the
    # stop's torque nor the lost torque is in the log, so those samples must not be in stance.
    p = load_params("default")
    cols = testdata.simulate(testdata.NUISANCE, 30.0, seed=5, trajectory="random")
    cols = {k: v for k, v in cols.items() if k in testdata.COLUMNS}
    lo, _ = p.knee_limits
    assert cols["q2"].min() < lo + 0.05  # the log does reach the stop
    v = compute_views(p, cols, 0.001)
    m = v.stance
    assert m.mean() > 0.5
    assert not np.any(m & (cols["q2"] < lo + 0.05))
    rj = np.sqrt(np.mean((v.grf - v.joint)[m] ** 2))
    assert rj < 0.1, rj
