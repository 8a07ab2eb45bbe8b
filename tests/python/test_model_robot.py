"""Robot model bindings: built-in robots, TOML/URDF loading, effects, kinematics, dynamics."""

from pathlib import Path

import grf_rs
import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
URDF = SHARED / "peer" / "canine_leg_left.urdf"
RAISIM = SHARED / "peer" / "raisim-valid1.csv"


def test_builtin_robots() -> None:
    seed = grf_rs.Robot.seed()
    assert seed.total_mass == pytest.approx(3.6)
    assert grf_rs.Robot.load("default") == seed
    authors = grf_rs.Robot.authors()
    assert authors.total_mass == pytest.approx(2.009)
    assert authors.torque_limit == (20.0, 20.0)
    assert grf_rs.Robot.load("authors") == authors


def test_urdf_matches_authors() -> None:
    robot = grf_rs.Robot.from_urdf(str(URDF))
    assert robot.total_mass == pytest.approx(2.009, abs=1e-9)
    assert robot.l1 == pytest.approx(0.23) and robot.l2 == pytest.approx(0.23)
    assert robot.foot_radius == pytest.approx(0.015)
    assert grf_rs.Robot.load(str(URDF)).total_mass == pytest.approx(2.009, abs=1e-9)


def test_toml_round_trip_and_errors(tmp_path: Path) -> None:
    robot = grf_rs.Robot.seed().with_effects({"knee_coulomb": 0.4})
    path = tmp_path / "robot.toml"
    robot.save(str(path))
    back = grf_rs.Robot.from_toml(str(path))
    assert back == robot
    assert back.effects["knee_coulomb"] == 0.4
    assert grf_rs.Robot.load(str(path)) == robot
    bad = robot.to_toml().replace("mass = 0.349", "mass = -0.349", 1)
    with pytest.raises(ValueError, match=r"thigh\.mass"):
        grf_rs.Robot.from_toml_str(bad)
    with pytest.raises(ValueError, match="masss"):
        grf_rs.Robot.from_toml_str(robot.to_toml().replace("mass = 0.349", "masss = 0.349", 1))
    with pytest.raises(FileNotFoundError):
        grf_rs.Robot.from_toml(str(tmp_path / "missing.toml"))
    with pytest.raises(ValueError):
        grf_rs.Robot.load("nonsense")


def test_effects() -> None:
    robot = grf_rs.Robot.seed()
    assert robot.effects["torque_scale"] == 1.0
    assert set(robot.effects) == set(grf_rs.effect_names())
    heavy = robot.with_effects({"extra_base_mass": 0.5})
    assert heavy.total_mass == pytest.approx(4.1)
    assert robot.total_mass == pytest.approx(3.6), "the original is unchanged"
    assert heavy.active_effects == {"extra_base_mass": 0.5}
    with pytest.raises(ValueError, match="knee_friction"):
        robot.with_effects({"knee_friction": 1.0})
    with pytest.raises(ValueError, match="hip_coulomb"):
        robot.with_effects({"hip_coulomb": -1.0})
    with pytest.raises(ValueError, match="state_delay"):
        robot.with_effects({"state_delay": 0.0015})


def test_ik_scalar_and_array() -> None:
    robot = grf_rs.Robot.seed()
    q1, q2 = grf_rs.ik(robot, 0.3)
    assert q2 == pytest.approx(-2 * q1)
    assert np.cos(q1) * 0.46 == pytest.approx(0.3)
    h = np.linspace(0.12, 0.4, 50)
    q1a, q2a = grf_rs.ik(robot, h)
    np.testing.assert_allclose(grf_rs.hip_height(robot, q1a, q2a), h, atol=1e-12)
    with pytest.raises(ValueError, match="unreachable"):
        grf_rs.ik(robot, 0.5)


def test_views_on_authors_static_data() -> None:
    """On the authors' nearly static RaiSim set, both views give about the recorded GRF."""
    data = np.loadtxt(RAISIM, delimiter=",")
    robot = grf_rs.Robot.authors()
    q1, q2, dq1, dq2 = data[:, 0], data[:, 3], data[:, 6], data[:, 9]
    tau1, tau2, grf = data[:, 12], data[:, 13], data[:, 14]
    zeros = np.zeros_like(q1)
    joint = grf_rs.joint_view(robot, q1, q2, dq1, dq2, zeros, zeros, tau1, tau2)
    momentum = grf_rs.momentum_view(robot, q1, q2, dq1, dq2, zeros, zeros)
    assert joint["fz"].shape == q1.shape
    assert np.sqrt(np.mean((joint["fz"] - grf) ** 2)) < 0.5
    np.testing.assert_allclose(momentum, robot.weight, rtol=1e-3)
    static = grf_rs.torque_to_grf(robot, q1, q2, tau1, tau2)
    assert static["fz"].mean() > 15.0, "the torques carry the weight"


def test_view_argument_errors() -> None:
    robot = grf_rs.Robot.seed()
    a = np.ones(5)
    with pytest.raises(ValueError, match="tau2"):
        grf_rs.torque_to_grf(robot, a, a, a, np.ones(4))
    out = grf_rs.torque_to_grf(robot, [1.0, 1.1], [-2.0, -2.2], [0, 0], [1, 1])
    assert out["fz"].dtype == np.float64


@pytest.mark.parametrize(
    ("name", "limit"), [("raisim-valid1.csv", 1e-4), ("raisim-valid2.csv", 0.01)]
)
def test_joint_view_reproduces_authors_raisim_grf(name: str, limit: float) -> None:
    """The authors' RaiSim GRF follows from their URDF robot through our dynamics.

    Accelerations come from finite differences of the logged rates; the joint view then matches
    the simulator's GRF to a few mN (the sign convention q1 = q_hip, q2 = q_knee is right).
    """
    data = np.loadtxt(SHARED / "peer" / name, delimiter=",")
    robot = grf_rs.Robot.authors()
    q1, q2, dq1, dq2 = data[:, 0], data[:, 3], data[:, 6], data[:, 9]
    tau1, tau2, grf = data[:, 12], data[:, 13], data[:, 14]
    ddq1, ddq2 = np.gradient(dq1, 1e-3), np.gradient(dq2, 1e-3)
    joint = grf_rs.joint_view(robot, q1, q2, dq1, dq2, ddq1, ddq2, tau1, tau2)
    momentum = grf_rs.momentum_view(robot, q1, q2, dq1, dq2, ddq1, ddq2)
    assert np.sqrt(np.mean((joint["fz"] - grf) ** 2)) < limit
    assert np.sqrt(np.mean((momentum - grf) ** 2)) < limit


def test_robot_pickles() -> None:
    import pickle

    robot = grf_rs.Robot.authors().with_effects({"hip_viscous": 0.02})
    assert pickle.loads(pickle.dumps(robot)) == robot


@pytest.mark.parametrize("spec", ["default", "authors", "examples/custom-robot/robot.toml"])
def test_to_dict_is_the_toml_tree_and_close_loop_reads_it(spec: str) -> None:
    """One home for robot resolution: Python reads the fields of the robot Rust resolved
    (``Robot.to_dict``), the same tree as its TOML, with no second parser of the file."""
    import tomllib
    from grf_train.closeloop.robot import load_params

    root = Path(__file__).resolve().parents[2]
    spec = str(root / spec) if spec.endswith(".toml") else spec
    robot = grf_rs.Robot.load(spec)
    tree = tomllib.loads(robot.to_toml())
    assert robot.to_dict() == tree
    p = load_params(spec)
    assert p.name == tree["name"] and p.thigh.com == tree["thigh"]["com"]
    assert p.knee_limits == (tree["knee"]["lower"], tree["knee"]["upper"])
    assert p.knee_armature == tree["knee"]["rotor_inertia"] * tree["knee"]["gear_ratio"] ** 2
    assert p.foot_friction == tree["foot_friction"] and p.effects == tree["effects"]
    assert p.rs() is not None and p.rs().to_toml() == robot.to_toml()


def test_close_loop_candidates_are_named_in_the_one_effect_vocabulary() -> None:
    # The effect vocabulary lives in leg_model::effects; close-loop's candidates use its names
    # (grf_offset, a measurement offset, is the one candidate the robot file has no field for).
    import grf_rs
    from grf_train.closeloop.attribution import EXTRA_EFFECTS, VOCABULARY

    known = set(grf_rs.effect_defaults())
    assert set(VOCABULARY) - set(EXTRA_EFFECTS) <= known, set(VOCABULARY) - known
    assert not set(EXTRA_EFFECTS) & known
