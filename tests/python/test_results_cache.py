"""The results script's reuse rule: an output is reused only when its stamp records the same
inputs."""

from __future__ import annotations

import json
from pathlib import Path

from grf_train.results import digest, fresh, reuse_or_run, simulator_build


def test_an_output_is_fresh_only_with_the_same_inputs(tmp_path: Path) -> None:
    out, stamp = tmp_path / "sim.csv", tmp_path / "sim.csv.inputs.json"
    inputs = {"argv": ["simulate", "--seed", "3"], "grf_rs": "abc"}
    assert not fresh(out, stamp, inputs, force=False)  # nothing there yet
    out.write_text("t,grf\n0,1\n")
    assert not fresh(out, stamp, inputs, force=False)  # an output without a stamp is redone
    stamp.write_text(json.dumps(inputs))
    assert fresh(out, stamp, inputs, force=False)
    assert not fresh(out, stamp, inputs, force=True)
    assert not fresh(out, stamp, {**inputs, "grf_rs": "abd"}, force=False)  # rebuilt simulator
    assert not fresh(out, stamp, {**inputs, "argv": ["simulate", "--seed", "4"]}, force=False)
    stamp.write_text('{"argv": [')  # cut off mid-write: redone, not an error
    assert not fresh(out, stamp, inputs, force=False)


def test_digest_follows_the_bytes(tmp_path: Path) -> None:
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_bytes(b"1,2,3\n")
    b.write_bytes(b"1,2,3\n")
    assert digest(a) == digest(b)
    b.write_bytes(b"1,2,4\n")
    assert digest(a) != digest(b)
    # The simulator's build is the digest of the extension Python actually loaded.
    import grf_rs._native as native  # type: ignore[import-not-found]

    assert simulator_build() == digest(Path(native.__file__))


def test_a_step_runs_once_per_inputs(tmp_path: Path) -> None:
    out = tmp_path / "sim.csv"
    argv = ["simulate", "--robot", "authors", "--trajectory", "cubic", "--samples", "2000",
            "--seed", "4", "--out", str(out)]
    reuse_or_run(out, {"argv": argv, "grf_rs": "a"}, argv, force=False, replace=True)
    made = out.read_bytes()
    out.write_bytes(made + b"# marker\n")  # tells a reused file from a new one
    reuse_or_run(out, {"argv": argv, "grf_rs": "a"}, argv, force=False, replace=True)
    assert out.read_bytes().endswith(b"# marker\n")  # same inputs: reused
    reuse_or_run(out, {"argv": argv, "grf_rs": "b"}, argv, force=False, replace=True)
    assert out.read_bytes() == made  # simulated again (simulate refuses to overwrite: replaced)
    assert json.loads((tmp_path / "sim.csv.inputs.json").read_text())["grf_rs"] == "b"


def test_a_stage1_step_that_simulates_runs_follows_the_build() -> None:
    from grf_train.results.steps import stage1_simulates

    base = ["train-stage1", "--data", "sim.csv", "--out", "s1"]
    assert not stage1_simulates(base)  # trains on the given log alone
    assert stage1_simulates([*base, "--quick"])  # its coverage runs are simulated
    assert not stage1_simulates([*base, "--quick", "--coverage-runs", "0"])
    assert stage1_simulates([*base, "--slow-runs", "20"])
    assert stage1_simulates([*base, "--randomize", "knee_coulomb=0..0.5"])
