"""Close-the-loop on pairs of logs of one robot: a stance log (cubic moves) and a lifted log
(carriage held, joint multi-sines), both from the independent numpy simulator with the same
undeclared effects and realistic encoder and load-cell noise; and what a stance log alone can
and cannot tell (confounded hip and knee friction, with the separating experiment proposed).
Small logs keep the suite fast; the acceptance form uses 60 s and 30 s logs. The CI set runs
three pairs (clean, hip and knee Coulomb together, a state delay); every case runs with
``GRF_CLOSELOOP_FULL=1``."""

import os
from pathlib import Path

import numpy as np
import pytest
import tomllib
from grf_train.closeloop.experiments import sample_joint_multisine
from grf_train.closeloop.logio import read_measured
from grf_train.closeloop.pipeline import Options, run_joint
from support import testdata

FULL = os.environ.get("GRF_CLOSELOOP_FULL") == "1"
STANCE_S = 24.0
LIFTED_S = 15.0

CASES = {
    "clean": {},
    "hip_coulomb": {"hip_coulomb": 0.3},
    "knee_coulomb": {"knee_coulomb": 0.3},
    "both_coulomb": {"hip_coulomb": 0.2, "knee_coulomb": 0.3},
    "state_delay": {"state_delay": 0.004},
    "knee_viscous": {"knee_viscous": 0.1},
}
CI_CASES = ["clean", "both_coulomb", "state_delay"]


def logs(tmp: Path, effects: dict, lifted: bool = True) -> list[dict]:
    paths = [testdata.make_log(tmp / "stance.csv", effects, STANCE_S, seed=3, engine="refsim", trajectory="cubic")]
    if lifted:
        paths.append(testdata.make_log(tmp / "lifted.csv", effects, LIFTED_S, seed=4, engine="refsim", trajectory="lifted"))
    return [read_measured(p) for p in paths]


def analyse(tmp: Path, effects: dict, lifted: bool = True) -> dict:
    cols = logs(tmp, effects, lifted)
    opts = Options(resim=False, bootstrap=80, log_names=["stance.csv", "lifted.csv"][: len(cols)])
    return run_joint(cols if lifted else cols[0], 0.001, tmp / "out", opts)


def identified(r: dict) -> dict[str, float]:
    return {e["name"]: e["params"][e["name"]] for e in r["effects"] if e["role"] == "identified"}


@pytest.mark.parametrize("case", list(CASES) if FULL else CI_CASES)
def test_stance_and_lifted_pair_names_each_effect(tmp_path: Path, case: str) -> None:
    effects = CASES[case]
    r = analyse(tmp_path, effects)
    got = identified(r)
    if not effects:
        assert r["decision"] == "none significant", r["decision"]
        return
    assert set(got) == set(effects), r["decision"]
    for name, value in effects.items():
        assert got[name] == pytest.approx(value, rel=0.2), r["decision"]
    assert r["rmse_after"] <= 0.5 * r["rmse_before"], (r["rmse_before"], r["rmse_after"])
    # both logs and their views are scored, and the robot file carries every identified effect
    assert {lg["name"] for lg in r["logs"]} == {"stance.csv", "lifted.csv"}
    lifted = next(lg for lg in r["logs"] if lg["name"] == "lifted.csv")
    assert set(lifted["views"]) == {"hip_torque", "knee_torque"}
    for name, value in got.items():
        assert r["updated_effects"][name] == pytest.approx(value, rel=1e-6, abs=1e-3)


def test_stance_alone_never_claims_one_of_two_confounded_frictions(tmp_path: Path) -> None:
    r = analyse(tmp_path, {"hip_coulomb": 0.3}, lifted=False)
    assert not {"hip_coulomb", "knee_coulomb"} & set(identified(r)), r["decision"]
    sets = r["identifiability"]["confounded"]
    assert sets and set(sets[0]["effects"]) == {"hip_coulomb", "knee_coulomb"}
    comb = sets[0]["combination"]
    # the stance ratio: the data determines about c_h / 2 + c_k, here 0.15 N m
    assert comb["coefficients"]["knee_coulomb"] == pytest.approx(1.0)
    assert 0.4 < comb["coefficients"]["hip_coulomb"] < 0.65
    assert comb["value"] == pytest.approx(0.15, rel=0.2)
    assert sets[0]["bootstrap_corr"]["hip_coulomb+knee_coulomb"] < -0.8
    # the separating experiment: a lifted sweep written to a file, with the command line
    exp = next(e for e in r["experiments"] if "hip_coulomb" in e["for"])
    spec = tomllib.loads(Path(exp["trajectory"]).read_text())
    assert spec["kind"] == "joint_multisine" and "--lifted" in exp["record"] and "--trajectory" in exp["record"]
    q1, q2 = sample_joint_multisine(spec, 0.001)
    assert q1[0] == pytest.approx(spec["rest"][0]) and q2[0] == pytest.approx(spec["rest"][1])
    assert np.ptp(q1) > 0.3 and np.ptp(q2) > 0.3
