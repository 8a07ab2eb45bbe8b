"""The PD zig-zag measures and the armature counterfactual's robot file (grf_train.chatter)."""

from __future__ import annotations

from pathlib import Path

import grf_rs
import numpy as np
from grf_train.chatter import knee_nyquist_ratio, rows_to_flight, with_armature, zigzag_shares


def test_the_counterfactual_robot_gets_the_default_armature_and_a_stable_knee(
        tmp_path: Path) -> None:
    text = with_armature("authors")
    assert text is not None
    path = tmp_path / "robot.toml"
    path.write_text(text)
    robot = grf_rs.Robot.load(str(path))
    assert robot.name == "authors+armature"
    # Geometry and gains are the authors'; only the rotor inertia changed.
    authors = grf_rs.Robot.load("authors")
    assert (robot.l1, robot.l2, robot.kd, robot.total_mass) == (
        authors.l1, authors.l2, authors.kd, authors.total_mass)
    assert knee_nyquist_ratio("authors")[0] > 2 > knee_nyquist_ratio(str(path))[0]
    # The reflected rotor inertia (0.00034 kg m^2 x 9^2) dwarfs the calf's 0.00099 kg m^2.
    assert knee_nyquist_ratio(str(path))[1] > 20 * knee_nyquist_ratio("authors")[1]


def test_a_robot_that_has_an_armature_has_no_counterfactual() -> None:
    assert with_armature("default") is None


def test_zigzag_shares_count_sign_flips_of_the_torque_step_where_they_happen() -> None:
    n = 200
    contact = np.ones(n)
    contact[100:150] = 0.0  # flight
    tau2 = np.linspace(0.0, 1.0, n)  # smooth in contact
    tau2[100:150] = np.where(np.arange(50) % 2 == 0, 5.0, -5.0)  # zig-zag in flight
    s = zigzag_shares({"tau2": tau2, "contact": contact, "run": np.zeros(n)})
    assert s["flight"] > 95 and s["other"] < 5 and s["peak_flight_nm"] == 5.0
    assert rows_to_flight(contact)[99] == 1 and rows_to_flight(contact)[120] == 0
    assert rows_to_flight(contact)[160] == n + 1


def test_the_landing_share_is_the_flight_rows_part_of_the_squared_error() -> None:
    from grf_train.chatter import landing_share

    # 10 flight rows at RMSE 3 N and 90 stance rows at 0 N: all 100 rows at RMSE sqrt(0.9) N.
    s1 = {"val": {"rmse": 0.9 ** 0.5, "n": 100}, "val_flight_landing": {"rmse": 3.0, "n": 10}}
    assert abs(landing_share(s1) - 1.0) < 1e-12
    s1["val"]["rmse"] = 3.0  # the stance rows add the other 90 % of the squared error
    assert abs(landing_share(s1) - 0.1) < 1e-12
    assert landing_share({"val": {"rmse": 0.1, "n": 5}, "val_flight_landing": None}) == 0.0


def test_armature_note_counts_the_big_rows_at_stops_and_names_the_worst_run() -> None:
    from grf_train.chatter import armature_note

    def side(grf_max: float, big: int, at_stop: int, flight: float) -> dict:
        s1 = {"val": {"rmse": 30.0, "n": 100}, "val_flight_landing": {"rmse": 95.0, "n": 10},
              "val_settled_stance": {"rmse": 0.01, "n": 90}, "val_collector_rows": None}
        return {"ratio": 2.5, "inertia": 0.001, "grf_max": grf_max, "rows_200": big,
                "rows_200_stop": at_stop, "s1": s1, "test": {"rmse": 1.0},
                "zigzag": {"flight": flight, "last30": 40.0, "other": 3.0,
                           "peak_flight_nm": 20.0}}

    base = side(2115.0, 72, 65, 99.0)
    arm = {**side(2883.0, 92, 16, 1.0), "robot": "robot.toml", "armature": 0.0275,
           "inertia": 0.0285, "budget": "Where the error lives: here.",
           "worst": " One of the 11 held-out runs holds 86 % of it."}
    text = armature_note(base, arm)
    assert "| 2115 N; 72 (65) | 2883 N; 92 (16) |" in text
    assert "stops the zig-zag but not the impacts" in text
    assert "One of the 11 held-out runs holds 86 % of it. With the armature" in text
