"""Re-simulation of a logged motion with the rapier simulator (``grf_rs.simulate_reference``)."""

import grf_rs
import numpy as np
import pytest
from grf_train.closeloop.robot import load_params
from grf_train.closeloop.update import hip_reference, resimulate
from support import testdata


def test_simulate_reference_follows_a_sampled_reference() -> None:
    robot = grf_rs.Robot.load("default")
    t = np.arange(3000) * 0.001
    h = 0.36 + 0.03 * np.sin(2 * np.pi * 1.0 * t) * (t > 0.5)
    a = grf_rs.simulate_reference(robot, h)
    b = grf_rs.simulate_reference(robot, h, np.gradient(h, 0.001), 0)
    assert list(a) == list(grf_rs.SIM_COLUMNS)
    assert len(a["grf"]) == 3000
    np.testing.assert_array_equal(a["h_d"], h)
    np.testing.assert_allclose(a["grf"], b["grf"], atol=0.5)
    hh = np.asarray(grf_rs.hip_height(robot, a["q1"], a["q2"]))
    err = hh - h  # the PD sags under the weight by a few mm; the sine itself is tracked
    assert np.max(np.abs(err - err[0])) < 0.005
    assert np.corrcoef(hh[500:], h[500:])[0, 1] > 0.99
    heavy = grf_rs.simulate_reference(robot, h, effects={"extra_base_mass": 0.5})
    assert np.mean(heavy["grf_true"]) - np.mean(a["grf_true"]) == pytest.approx(0.5 * 9.81, rel=0.05)
    with pytest.raises(ValueError, match="h_d"):
        grf_rs.simulate_reference(robot, np.full(10, 5.0))
    with pytest.raises(ValueError, match="dh_d"):
        grf_rs.simulate_reference(robot, h, np.zeros(5))


def test_resimulation_from_the_eight_columns_reproduces_the_log() -> None:
    """Without ``h_d`` the reference is recovered from the hip torque; replaying it in rapier
    gives back the logged GRF, and the wrong robot does not."""
    robot = grf_rs.Robot.load("default")
    sine = {"kind": "sine", "h0": 0.36, "amplitude": 0.03, "frequency": 1.3, "duration": 6.0}
    cols = grf_rs.simulate(robot, [sine], seed=5, effects={**testdata.NUISANCE, "extra_base_mass": 0.4})
    cols = {k: np.asarray(v, float) for k, v in cols.items()}
    eight = {k: cols[k] for k in testdata.COLUMNS}
    p = load_params("default")
    h = hip_reference(p, eight)
    assert np.max(np.abs(h - cols["h_d"])[100:]) < 2e-3
    truth = load_params("default")
    truth.__dict__["_rs"] = truth.rs().with_effects({"extra_base_mass": 0.4})
    right = resimulate(truth, eight, 0.001, 0)
    wrong = resimulate(p, eight, 0.001, 0)
    s = slice(500, None)
    e_right = np.sqrt(np.mean((right["grf"][s] - cols["grf"][s]) ** 2))
    e_wrong = np.sqrt(np.mean((wrong["grf"][s] - cols["grf"][s]) ** 2))
    assert e_right < 1.0 and e_wrong > 3.0 * e_right, (e_right, e_wrong)
