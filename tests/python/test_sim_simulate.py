"""grf_rs.simulate and ``grf-train simulate`` through the real extension (rapier, Rust)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

grf_rs = pytest.importorskip("grf_rs")

COLUMNS = ["t", "q1", "q2", "dq1", "dq2", "tau1", "tau2", "grf",
           "contact", "grf_x", "z_base", "run", "h_d", "grf_true"]
ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "grf_train.cli"]


@pytest.fixture(scope="module")
def robot() -> object:
    return grf_rs.Robot.load("default")


def test_simulate_returns_exact_float64_columns(robot: object) -> None:
    cols = grf_rs.simulate(robot, "random", 6000, 3)
    assert list(cols) == COLUMNS
    for v in cols.values():
        assert isinstance(v, np.ndarray) and v.dtype == np.float64 and v.shape == (6000,)
    # At rest at the start the load cell reads the weight.
    w = robot.total_mass * 9.81
    assert abs(cols["grf"][100] - w) < 0.01 * w
    assert np.all(np.diff(cols["t"]) > 0)


def test_same_seed_same_bytes_other_seed_differs(robot: object) -> None:
    a = grf_rs.simulate(robot, "mix", 5000, 7, effects={"encoder_noise": 1e-4})
    b = grf_rs.simulate(robot, "mix", 5000, 7, effects={"encoder_noise": 1e-4})
    c = grf_rs.simulate(robot, "mix", 5000, 8, effects={"encoder_noise": 1e-4})
    assert all(a[k].tobytes() == b[k].tobytes() for k in COLUMNS)
    assert a["q1"].tobytes() != c["q1"].tobytes()


def test_run_slices_match_the_whole(robot: object) -> None:
    plan = grf_rs.simulation_plan(robot, "sine-grid", 20000, 1)
    assert sum(plan) == 20000 and len(plan) > 2
    whole = grf_rs.simulate(robot, "sine-grid", 20000, 1)
    parts = [grf_rs.simulate(robot, "sine-grid", 20000, 1, runs=(a, a + 1))
             for a in range(len(plan))]
    for k in COLUMNS:
        assert np.concatenate([p[k] for p in parts]).tobytes() == whole[k].tobytes()
    with pytest.raises(ValueError, match="runs"):
        grf_rs.simulate(robot, "sine-grid", 20000, 1, runs=(0, len(plan) + 1))


def test_progress_reports_every_row_once_and_its_exception_stops(robot: object) -> None:
    seen: list[int] = []
    whole = grf_rs.simulate(robot, "random", 30000, 2, progress=seen.append)
    assert sum(seen) == 30000 and all(n > 0 for n in seen)
    assert whole["grf"].size == 30000

    def refuse(rows: int) -> None:
        raise RuntimeError(f"stop after {rows} rows")

    with pytest.raises(RuntimeError, match="stop after"):
        grf_rs.simulate(robot, "random", 400000, 2, progress=refuse)


def test_simulate_writes_out_itself_and_checks_it_first(robot: object, tmp_path: Path) -> None:
    out = tmp_path / "direct.npz"
    cols = grf_rs.simulate(robot, "random", 4000, 9, out=str(out))
    back = grf_rs.read_log(str(out), required=[])
    assert list(back) == COLUMNS
    assert all(back[k].tobytes() == cols[k].tobytes() for k in COLUMNS)
    with pytest.raises(FileExistsError):
        grf_rs.simulate(robot, "random", 4000, 9, out=str(out))
    with pytest.raises(ValueError, match="unknown log format"):
        grf_rs.simulate(robot, "random", 4000, 9, out=str(tmp_path / "x.parquet"))
    again = grf_rs.simulate(robot, "random", 4000, 9, out=str(out), overwrite=True)
    assert again["grf"].tobytes() == cols["grf"].tobytes()
    # The .npz written run by run while simulating is the file write_log makes of the columns.
    grf_rs.write_log(str(tmp_path / "whole.npz"), cols)
    assert out.read_bytes() == (tmp_path / "whole.npz").read_bytes()
    # A folder that cannot be made is refused before simulating; no temporary file is left.
    with pytest.raises(OSError):
        grf_rs.simulate(robot, "random", 4000, 9, out=str(out / "inside.npz"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["direct.npz", "whole.npz"]


def test_cli_checks_the_output_before_simulating(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    from grf_train.commands import simulate as cmd

    def no_work(*args: object, **kwargs: object) -> dict:
        raise AssertionError("simulated before checking --out")

    monkeypatch.setattr(cmd, "simulate_columns", no_work)
    parser = argparse.ArgumentParser()
    cmd.add_arguments(parser)
    (tmp_path / "there.npz").write_bytes(b"kept")
    (tmp_path / "folder.csv").mkdir()
    for out, error, words in ((tmp_path / "big.parquet", ValueError, "unknown log format"),
                              (tmp_path / "big", ValueError, "no extension"),
                              (tmp_path / "there.npz", FileExistsError, "--overwrite"),
                              (tmp_path / "folder.csv", IsADirectoryError, "directory"),
                              (tmp_path / "there.npz" / "in.npz", OSError, "cannot make the folder")):
        args = parser.parse_args(["--samples", "1303309", "--out", str(out)])
        with pytest.raises(error, match=words):
            cmd.run(args)
    assert (tmp_path / "there.npz").read_bytes() == b"kept"

    # A folder that refuses new files (a read-only file system refuses root too).
    def refuse(*args: object, **kwargs: object) -> tuple[int, str]:
        raise PermissionError(30, "Read-only file system")

    monkeypatch.setattr(cmd.tempfile, "mkstemp", refuse)
    args = parser.parse_args(["--samples", "1303309", "--out", str(tmp_path / "new" / "big.npz")])
    with pytest.raises(PermissionError, match="cannot write to the folder"):
        cmd.run(args)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.csv", "new", "there.npz"]


def test_trajectory_dicts_and_effects(robot: object) -> None:
    traj = [{"kind": "hold", "h": 0.3, "duration": 1.0},
            {"kind": "sine", "h0": 0.3, "amplitude": 0.05, "frequency": 1.0, "duration": 1.0}]
    nominal = grf_rs.simulate(robot, traj, None, 0)
    assert nominal["grf"].size == 2000 and set(nominal["run"]) == {0.0, 1.0}
    heavy = grf_rs.simulate(robot, traj, None, 0, effects={"extra_base_mass": 1.0})
    d = heavy["grf"][500:1000].mean() - nominal["grf"][500:1000].mean()
    assert abs(d - 9.81) < 0.05
    # The robot's own effects are not changed by the effects argument.
    assert robot.effects["extra_base_mass"] == 0.0


def test_errors_name_the_problem(robot: object) -> None:
    with pytest.raises(ValueError, match="knee_friction"):
        grf_rs.simulate(robot, "random", 100, 1, effects={"knee_friction": 1.0})
    with pytest.raises(ValueError, match="spiral"):
        grf_rs.simulate(robot, "spiral", 100, 1)
    with pytest.raises(ValueError, match="amplitude"):
        grf_rs.simulate(robot, [{"kind": "sine", "h0": 0.3, "frequency": 1.0, "duration": 1.0}])
    with pytest.raises(ValueError, match="unreachable|reachable"):
        grf_rs.simulate(robot, [{"kind": "hold", "h": 0.9, "duration": 1.0}])
    with pytest.raises(ValueError, match="samples"):
        grf_rs.simulate(robot, [{"kind": "hold", "h": 0.3, "duration": 0.1}], 1000, 0)


def test_trajectory_set_dicts_round_trip(robot: object) -> None:
    sets = grf_rs.trajectory_set(robot, "cubic", 1000)
    assert sets[0]["kind"] == "sequence"
    cols = grf_rs.simulate(robot, sets[:1], None, 0)
    assert cols["h_d"].min() == pytest.approx(0.18) and cols["h_d"].max() == pytest.approx(0.30)


def test_sine_phase_and_the_sets_start_at_rest(robot: object) -> None:
    sine = {"kind": "sine", "h0": 0.3, "amplitude": 0.05, "frequency": 1.0, "duration": 1.0}
    hold = {"kind": "hold", "h": 0.3, "duration": 0.5}
    plain = grf_rs.simulate(robot, [{"kind": "sequence", "parts": [hold, sine]}], None, 0)
    zero = grf_rs.simulate(robot, [{"kind": "sequence", "parts": [hold, {**sine, "phase": 0.0}]}],
                           None, 0)
    assert plain["grf"].tobytes() == zero["grf"].tobytes()  # phase is optional, default 0
    # The sine grid's runs start at rest at their top: h0 + A cos(2 pi f t).
    runs = grf_rs.trajectory_set(robot, "sine-grid", 20000)
    s = runs[0]["parts"][1]
    assert s["phase"] == pytest.approx(np.pi / 2) == grf_rs.REST_START
    assert runs[0]["parts"][0]["h"] == pytest.approx(s["h0"] + s["amplitude"])
    with pytest.raises(ValueError, match="phase"):
        grf_rs.simulate(robot, [{**sine, "phase": "up"}])


@pytest.mark.parametrize("ext", ["csv", "npz"])
def test_cli_writes_the_log(tmp_path: Path, ext: str) -> None:
    out = tmp_path / "logs" / "day1" / f"sim.{ext}"  # folders that do not exist yet
    res = subprocess.run(CLI + ["simulate", "--robot", "default", "--trajectory", "random",
                                "--samples", "3000", "--seed", "11", "--effect",
                                "knee_coulomb=0.4", "--out", str(out)],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "3000 rows" in res.stdout and "runs" in res.stdout and "GRF" in res.stdout
    cols = grf_rs.read_log(str(out))
    assert list(cols)[:8] == COLUMNS[:8] and cols["grf"].size == 3000
    direct = grf_rs.simulate(grf_rs.Robot.load("default"), "random", 3000, 11,
                             effects={"knee_coulomb": 0.4})
    np.testing.assert_allclose(cols["grf"], direct["grf"], rtol=1e-12, atol=1e-9)
    # Refuses to overwrite without --overwrite.
    again = subprocess.run(CLI + ["simulate", "--samples", "100", "--out", str(out)],
                           capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert again.returncode != 0 and str(out) in again.stderr and "--overwrite" in again.stderr


def test_cli_rejects_bad_effects(tmp_path: Path) -> None:
    res = subprocess.run(CLI + ["simulate", "--samples", "100", "--effect", "knee_coulomb",
                                "--out", str(tmp_path / "x.csv")],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode != 0 and "NAME=VALUE" in res.stderr


def test_cli_help() -> None:
    res = subprocess.run(CLI + ["simulate", "--help"], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert res.returncode == 0 and "--trajectory" in res.stdout and "--effect" in res.stdout


def test_summary_names_the_runs_that_reach_a_joint_stop() -> None:
    from grf_train.commands.simulate import stop_note, stop_summary

    knee_lo = -np.radians(160.0)  # the authors' knee limit
    n = 10
    cols = {"q1": np.full(2 * n, 1.0), "q2": np.full(2 * n, -2.0),
            "run": np.repeat([0.0, 1.0], n)}
    assert stop_summary(cols, "authors") == {"stop_rows": 0, "runs_at_stop": []}
    cols["q2"][n + 3:n + 6] = knee_lo + 0.01  # run 1 rests on the knee stop for 3 rows
    cols["q2"][2] = knee_lo + 0.05  # near, but not within 0.02 rad
    s = stop_summary(cols, "authors")
    assert s == {"stop_rows": 3, "runs_at_stop": [1]}
    note = stop_note({**s, "runs": 2})
    assert note.startswith("note: 1 of 2 runs reach a joint stop (runs 1; 3 rows")


def _lowest_height(runs: list[dict]) -> float:
    def low(t: dict) -> float:
        if t["kind"] == "sequence":
            return min(low(p) for p in t["parts"])
        if t["kind"] == "sine":
            return t["h0"] - abs(t["amplitude"])
        if t["kind"] == "cubic":
            return min(t["from"], t["to"])
        return t["h"]
    return min(low(t) for t in runs)


def test_joint_margin_plans_the_motions_off_the_stops(tmp_path: Path) -> None:
    authors = grf_rs.Robot.load("authors")
    plain = grf_rs.trajectory_set(authors, "sine-grid", 400_000, 3)
    assert grf_rs.trajectory_set(authors, "sine-grid", 400_000, 3, joint_margin=0.0) == plain
    within = grf_rs.trajectory_set(authors, "sine-grid", 400_000, 3, joint_margin=0.17)
    # Knee at most -(160 deg - 0.17 rad): both links 0.23 m, so h >= 0.46 cos(|q2| / 2).
    h_min = 0.46 * np.cos((np.radians(160.0) - 0.17) / 2)
    assert _lowest_height(plain) < h_min <= _lowest_height(within)
    # Through the command's simulation (plan and batches): the commanded heights follow.
    from grf_train.commands.simulate import simulate_columns

    h_d = {m: simulate_columns(authors, "sine-grid", 10_000, 3, {}, progress=False,
                               joint_margin=m)["h_d"] for m in (0.0, 0.17)}
    assert h_d[0.0].min() < h_min <= h_d[0.17].min() + 1e-12
    with pytest.raises(ValueError, match="joint_margin"):
        grf_rs.trajectory_set(authors, "sine-grid", 1000, 0, joint_margin=-0.1)
    with pytest.raises(ValueError, match="plans a named set"):
        grf_rs.simulation_plan(authors, within, 400_000, 3, joint_margin=0.17)
    res = subprocess.run(CLI + ["simulate", "--robot", "authors", "--samples", "100",
                                "--joint-margin", "4", "--out", str(tmp_path / "x.csv")],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode != 0 and "joint_margin" in res.stderr and "no range" in res.stderr
    assert not (tmp_path / "x.csv").exists()


def test_lifted_leg_keeps_the_foot_in_the_air_and_shows_each_joints_friction(robot: object) -> None:
    from grf_train.closeloop.experiments import lifted_sweep, sample_joint_multisine
    from grf_train.closeloop.robot import load_params
    from grf_train.closeloop.torque_views import compute_torque_views

    p = load_params("default")
    q1, q2 = sample_joint_multisine(lifted_sweep(p, 6.0, 1), 0.001)
    cols = {k: np.asarray(v, float) for k, v in
            grf_rs.simulate_lifted(robot, q1, q2, seed=1, effects={"knee_coulomb": 0.3}).items()}
    assert list(cols) == COLUMNS and cols["grf"].shape == (6000,)
    assert np.all(cols["contact"] == 0) and np.all(np.abs(cols["grf_true"]) < 1e-9)
    assert np.ptp(cols["z_base"]) < 1e-3  # the carriage is held
    assert np.max(np.abs(cols["q2"][1000:] - q2[1000:])) < 0.2
    # rapier's dry friction shows on the knee's own torque row, not on the hip's
    tv = compute_torque_views(p, cols, 0.001)
    r = tv.measured - tv.model
    hip, knee = np.sqrt(np.mean(r[0][tv.mask[0]] ** 2)), np.sqrt(np.mean(r[1][tv.mask[1]] ** 2))
    assert knee == pytest.approx(0.3, rel=0.2) and hip < 0.05, (hip, knee)


def test_cli_lifted_and_trajectory_files(tmp_path: Path) -> None:
    from grf_train.closeloop.experiments import fast_moves, to_toml
    from grf_train.closeloop.robot import load_params

    out = tmp_path / "lifted.csv"
    done = subprocess.run(CLI + ["simulate", "--lifted", "--samples", "3000", "--out", str(out), "--json"],
                          capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert '"flight_fraction": 1.0' in done.stdout
    fast = tmp_path / "fast.toml"
    fast.write_text(to_toml(fast_moves(load_params("default"))))
    done = subprocess.run(CLI + ["simulate", "--trajectory-file", str(fast), "--samples", "3000",
                                 "--out", str(tmp_path / "fast.csv")], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    done = subprocess.run(CLI + ["simulate", "--trajectory-file", str(fast), "--lifted", "--samples", "300",
                                 "--out", str(tmp_path / "x.csv")], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode != 0 and "joint_multisine" in done.stderr
