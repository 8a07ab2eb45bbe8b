"""Close-the-loop on simulated logs with undeclared effects (plus sensing nuisances).

The CI set runs a few representative cases; the full matrix (every vocabulary effect alone,
several pairs, out-of-vocabulary effects) runs with ``GRF_CLOSELOOP_FULL=1``.
"""

import os
from pathlib import Path

import pytest
from grf_train.closeloop.logio import read_measured
from grf_train.closeloop.pipeline import Options, run_joint
from support import testdata

FULL = os.environ.get("GRF_CLOSELOOP_FULL") == "1"
SECONDS = 30.0 if FULL else 24.0

REALISTIC = {
    "hip_coulomb": 0.3,
    "knee_coulomb": 0.3,
    "hip_viscous": 0.2,  # at 0.1 it is found within 20 % but its 0.07 N effect is near the noise floor
    "knee_viscous": 0.1,
    "guide_friction": 2.0,
    "state_delay": 0.01,
    "torque_scale": 0.9,
    "extra_base_mass": 0.4,
    "sensor_lag": 0.01,
}
CI_SINGLES = ["knee_coulomb", "extra_base_mass"]
PAIRS = [("torque_scale", "sensor_lag"), ("knee_coulomb", "extra_base_mass"), ("guide_friction", "state_delay")]
CI_PAIRS = PAIRS[:1]


# Out of the vocabulary: knee backlash (rapier; in stance the knee stays loaded one way, so the
# dead band hardly shows) and a knee torque ripple (the independent numpy simulator).
OUT_OF_VOCABULARY = [({"knee_backlash": 0.05}, None), ({"knee_ripple": 0.3}, "refsim")]


_cache: dict = {}


def analyse(tmp: Path, effects: dict, seed: int = 1, engine: str | None = None) -> dict:
    key = tuple(sorted(effects.items())) + (seed, engine)
    if key not in _cache:
        name = "_".join(f"{k}{v:g}" for k, v in effects.items()) or "nominal"
        log = testdata.make_log(tmp / f"{name}.csv", effects, SECONDS, seed, engine=engine)
        out = tmp / f"out_{name}"
        out.mkdir()
        cols = read_measured(log)
        _cache[key] = run_joint(cols, 0.001, out, Options(bootstrap=60, resim=False))
    return _cache[key]


def named(report: dict, name: str) -> dict | None:
    for e in report["effects"]:
        if e["name"] == name:
            return {"value": e["params"][name], "entry": e}
        for q in e.get("equivalent", []):
            if q["name"] == name:
                return {"value": q["params"][name], "entry": e}
    return None


@pytest.fixture(scope="module")
def tmp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("closeloop")


@pytest.mark.parametrize("name", list(REALISTIC) if FULL else CI_SINGLES)
def test_single_effect_is_found(tmp: Path, name: str) -> None:
    truth = REALISTIC[name]
    r = analyse(tmp, {name: truth})
    hit = named(r, name)
    assert hit is not None, (r["decision"], r["steps"])
    assert abs(hit["value"] - truth) <= 0.2 * abs(truth - (1.0 if name == "torque_scale" else 0.0)), r["decision"]
    assert r["rmse_after"] <= 0.5 * r["rmse_before"], (r["rmse_before"], r["rmse_after"])
    assert len(r["effects"]) <= 2, r["decision"]


@pytest.mark.parametrize("pair", PAIRS if FULL else CI_PAIRS)
def test_two_effects_are_both_found(tmp: Path, pair: tuple[str, str]) -> None:
    r = analyse(tmp, {n: REALISTIC[n] for n in pair})
    for n in pair:
        hit = named(r, n)
        assert hit is not None, (n, r["decision"], r["steps"])
        nominal = 1.0 if n == "torque_scale" else 0.0
        assert abs(hit["value"] - REALISTIC[n]) <= 0.25 * abs(REALISTIC[n] - nominal), r["decision"]
    assert r["rmse_after"] <= 0.5 * r["rmse_before"]


def test_no_effect_gives_none_significant(tmp: Path) -> None:
    r = analyse(tmp, {})
    assert r["decision"] == "none significant", (r["decision"], r["steps"])
    assert r["effects"] == []
    assert r["rmse_after"] == pytest.approx(r["rmse_before"])
    assert r["unexplained"].startswith("nothing material")


@pytest.mark.parametrize("case", OUT_OF_VOCABULARY, ids=["backlash", "ripple"])
def test_out_of_vocabulary_effect_is_not_misattributed_with_confidence(tmp: Path, case: tuple) -> None:
    effects, engine = case
    r = analyse(tmp, effects, engine=engine)
    assert all(e["confidence"] == "low" for e in r["effects"]), r["effects"]
    if r["effects"]:
        assert r["unexplained"].startswith("Remains"), r["unexplained"]


def test_indistinguishable_alternative_is_listed_not_hidden(tmp: Path) -> None:
    # With equal links and the foot under the hip, hip and knee Coulomb friction map into the
    # vertical GRF in a fixed ratio in stance: the report names both readings and the
    # confounded set (neither is identified), and the robot file gets only the selected one.
    r = analyse(tmp, {"hip_coulomb": REALISTIC["hip_coulomb"]})
    roles = {e["name"]: e["role"] for e in r["effects"]}
    assert set(roles) == {"hip_coulomb", "knee_coulomb"}, r["decision"]
    assert sorted(roles.values()) == ["alternative", "confounded"]
    hip = named(r, "hip_coulomb")
    assert abs(hip["value"] - 0.3) <= 0.06
    knee = next(e for e in r["effects"] if e["name"] == "knee_coulomb")["params"]["knee_coulomb"]
    assert knee == pytest.approx(0.15, rel=0.2)  # the stance ratio: half the hip's
    assert "indistinguishable" in r["decision"]
    ident = next(e["name"] for e in r["effects"] if e["role"] == "confounded")
    alt = ({"hip_coulomb", "knee_coulomb"} - {ident}).pop()
    assert r["updated_effects"][ident] > 0 and r["updated_effects"].get(alt, 0.0) == 0.0
    assert all(e["confidence"] == "low" for e in r["effects"])
