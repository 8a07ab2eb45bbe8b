"""A tiny sweep through the real engines: local processes and a Ray cluster on this machine."""

from __future__ import annotations

import contextlib
import csv
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from grf_train import cli

HEAD = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "sim2real" / "sim2real-head.csv"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def ray_head() -> Iterator[tuple[str, dict[str, str]]]:
    """A one-CPU Ray head node started as a user starts a cluster (`ray start --head`, with the
    token authentication Ray uses by default), stopped with its processes afterwards (only this
    node's: `ray stop` would stop every Ray instance of the user). Yields its address and the
    environment a driver needs (the token's path): a driver in its own process, since Ray keeps
    the first token it reads for the life of a process."""
    ray_cli = Path(sys.executable).with_name("ray")
    home = tempfile.mkdtemp(prefix="grf-ray-", dir="/tmp")  # short: Ray's sockets live here
    env = {**os.environ, "HOME": home}
    subprocess.run([str(ray_cli), "get-auth-token", "--generate"], env=env, check=True,
                   capture_output=True, timeout=120)
    token = str(Path(home, ".ray", "auth_token"))
    env["RAY_AUTH_TOKEN_PATH"] = token
    # The OS picks a free port, but another process may take it before Ray binds it: a head
    # that exits at start is retried on a new port.
    for attempt in range(3):
        port = _free_port()
        node = subprocess.Popen(
            [str(ray_cli), "start", "--head", "--block", f"--port={port}", "--num-cpus=1",
             "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={home}/ray"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 120
        while node.poll() is None:
            with contextlib.suppress(OSError):
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            assert time.monotonic() < deadline, "the Ray head did not open its port in 120 s"
            time.sleep(0.2)
        if node.poll() is None:
            break
        assert attempt < 2, "ray start --head exited on three ports"
    try:
        yield f"127.0.0.1:{port}", {**os.environ, "RAY_AUTH_TOKEN_PATH": token}
    finally:
        node.send_signal(signal.SIGTERM)  # --block stops the node's processes on SIGTERM
        try:
            node.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(node.pid, signal.SIGKILL)
            node.wait()
        shutil.rmtree(home, ignore_errors=True)


@pytest.mark.skipif(not HEAD.exists(), reason="shared Sim2Real data not present")
def test_tiny_table5_on_a_ray_cluster(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    with ray_head() as (address, env):
        p = subprocess.run([sys.executable, "-m", "grf_train.cli", "sweep", "table5", "--tiny",
                            "--engine", "ray", "--address", address, "--out", str(tmp_path)],
                           env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    rows = list(csv.DictReader((tmp_path / "table5.csv").open()))
    assert [(r["count"], r["interval_ms"]) for r in rows] == [("5", "1"), ("5", "5")]
    assert all(float(r["mse"]) > 0 for r in rows)
    md = (tmp_path / "table5.md").read_text()
    assert "| interval (ms) | count |" in md and "engine ray" in md


@pytest.mark.skipif(not HEAD.exists(), reason="shared Sim2Real data not present")
def test_tiny_table5_on_a_ray_instance_it_starts(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    rc = cli.main(["sweep", "table5", "--tiny", "--engine", "ray", "--workers", "1",
                   "--out", str(tmp_path)])
    assert rc == 0
    assert not ray.is_initialized()  # the instance it started is shut down
    rows = list(csv.DictReader((tmp_path / "table5.csv").open()))
    assert len(rows) == 2 and "engine ray" in (tmp_path / "table5.md").read_text()


@pytest.mark.parametrize(("argv", "says"), [
    (["--engine", "ray", "--address", "127.0.0.1:{port}"], "no Ray head node at 127.0.0.1:{port}"),
    (["--engine", "ray", "--address", "headnode"], "expected host:port"),
    (["--engine", "ray", "--address", "ray://headnode:port"], "expected host:port"),
    (["--address", "127.0.0.1:{port}"], "needs --engine ray"),
])
def test_a_bad_cluster_address_is_refused_before_anything_is_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], says: str) -> None:
    port = _free_port()  # nothing listens there
    out = tmp_path / "sweep"
    argv = [a.format(port=port) for a in argv]
    rc = cli.main(["sweep", "table5", "--tiny", *argv, "--out", str(out)])
    assert rc == 1
    err = capsys.readouterr().err
    assert says.format(port=port) in err, err
    assert "stopped:" not in err  # no trial had started: no resume advice
    assert not out.exists()


def test_tiny_table4_local(tmp_path: Path) -> None:
    from test_train_pipeline import synthetic_log

    log = synthetic_log(tmp_path / "sim.csv", runs=4, n=800)
    rc = cli.main(["sweep", "table4", "--tiny", "--data", str(log), "--workers", "1",
                   "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "table4.csv").open()))
    assert {r["activation"] for r in rows} == {"swish", "softsign"}
    assert all(float(r["time_us"]) > 0 and float(r["rmse_n"]) > 0 for r in rows)
    # every model is timed again after the sweep, one at a time
    assert all("rounds over the models" in r["timing"] for r in rows)

    # --retime: the same rows timed again from the saved models, no training; the wall-time
    # line of the sweep is kept; a model that is gone keeps its time and says where it came from
    (tmp_path / "table4-softsign-3x8.safetensors").unlink()
    assert cli.main(["sweep", "table4", "--retime", "--out", str(tmp_path)]) == 0
    again = {r["activation"]: r for r in csv.DictReader((tmp_path / "table4.csv").open())}
    before = {r["activation"]: r for r in rows}
    assert again["swish"]["rmse_n"] == before["swish"]["rmse_n"]
    assert float(again["swish"]["time_us"]) > 0
    assert "rounds over the models" in again["swish"]["timing"]
    assert again["softsign"]["time_us"] == before["softsign"]["time_us"]
    assert "in the trial" in again["softsign"]["timing"]
    md = (tmp_path / "table4.md").read_text()
    assert "Sweep wall time" in md and "| swish | 3 | 8 |" in md


def test_retime_needs_a_table4_sweep(tmp_path: Path) -> None:
    assert cli.main(["sweep", "table4", "--retime", "--out", str(tmp_path)]) != 0
    assert cli.main(["sweep", "table5", "--retime", "--out", str(tmp_path)]) != 0
    (tmp_path / "table4.csv").write_text("activation,layers\nswish,three\n")
    assert cli.main(["sweep", "table4", "--retime", "--out", str(tmp_path)]) != 0
    assert (tmp_path / "table4.csv").read_text() == "activation,layers\nswish,three\n"


def test_table4_init_reaches_the_trials() -> None:
    import argparse

    from grf_train.commands import sweep

    p = argparse.ArgumentParser()
    sweep.add_arguments(p)
    specs = sweep.grid(p.parse_args(["table4", "--out", "x", "--init", "variance"]))
    assert len(specs) == 18 and {s["init"] for s in specs} == {"variance"}
    assert {s["init"] for s in sweep.grid(p.parse_args(["table4", "--out", "x"]))} == {"torch"}


def test_table4_cell_selection_keeps_named_cells_and_refuses_unknown_ones(tmp_path: Path) -> None:
    import argparse

    from grf_train.commands import sweep

    p = argparse.ArgumentParser()
    sweep.add_arguments(p)
    specs = sweep.grid(p.parse_args(["table4", "--out", "x", "--layers", "27", "--init",
                                     "variance"]))
    assert sorted((s["activation"], s["nodes"]) for s in specs) == [
        (a, n) for a in ("softsign", "swish") for n in (8, 16, 32)]
    assert {s["layers"] for s in specs} == {27} and {s["init"] for s in specs} == {"variance"}
    two = sweep.grid(p.parse_args(["table4", "--out", "x", "--activations", "swish",
                                   "--nodes", "8", "32", "--layers", "9"]))
    assert [(s["activation"], s["layers"], s["nodes"]) for s in two] == [
        ("swish", 9, 8), ("swish", 9, 32)]
    with pytest.raises(ValueError, match="--layers 4: not in the table"):
        sweep.grid(p.parse_args(["table4", "--out", "x", "--layers", "4"]))
    with pytest.raises(ValueError, match="keep no cell"):
        sweep.grid(p.parse_args(["table4", "--out", "x", "--tiny", "--layers", "27"]))
    # Through the command: refused before anything is read or written.
    out = tmp_path / "sweep"
    assert cli.main(["sweep", "table5", "--nodes", "8", "--out", str(out)]) != 0
    assert not out.exists() or not any(out.iterdir())
    for option in (["--epochs", "-1"], ["--max-seconds", "nan"], ["--max-rows", "-2"],
                   ["--workers", "0"]):
        with pytest.raises(ValueError, match=f"sweep table4 {option[0]} {option[1]}"):
            sweep.grid(p.parse_args(["table4", "--out", "x", "--tiny", *option]))
        assert cli.main(["sweep", "table4", "--tiny", "--out", str(out), *option]) != 0
        assert not out.exists() or not any(out.iterdir())


def test_results_set_the_variance_init_cells_next_to_the_default_ones(tmp_path: Path) -> None:
    from grf_train.results import init_table

    head = "activation,layers,nodes,rmse_n,time_us,timing,epochs,train_s\n"
    (tmp_path / "d.csv").write_text(head + "swish,27,8,4.427,0.6,b,26,245\n"
                                    "swish,9,8,0.5,0.2,b,40,200\n")
    (tmp_path / "v.csv").write_text(head + "swish,27,8,0.6123,0.6,b,25,244\n"
                                    "softsign,27,16,1.28,0.5,b,20,240\n")
    md = init_table(tmp_path / "d.csv", tmp_path / "v.csv").splitlines()
    assert len(md) == 4  # header, rule, the two variance cells; the 9-layer row is not shown
    assert md[2] == "| softsign | 27 | 16 | - | 1.28 | 20 | 240 |"
    assert md[3] == "| swish | 27 | 8 | 4.427 | 0.6123 | 25 | 244 |"


@pytest.mark.skipif(not HEAD.exists(), reason="shared Sim2Real data not present")
def test_an_interrupted_sweep_resumes_with_its_finished_trials(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture) -> None:
    argv = ["sweep", "table5", "--tiny", "--workers", "1", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    record = tmp_path / "table5-trials.jsonl"
    lines = record.read_text().splitlines()
    assert len(lines) == 2
    first = list(csv.DictReader((tmp_path / "table5.csv").open()))
    # as if the sweep had been stopped after its first trial
    record.write_text(lines[0] + "\n")
    assert cli.main([*argv, "--resume"]) == 0
    assert "resume: 1 of 2 trials reused" in capsys.readouterr().err
    again = list(csv.DictReader((tmp_path / "table5.csv").open()))
    assert [(r["count"], r["interval_ms"]) for r in again] == [("5", "1"), ("5", "5")]
    assert again[0]["train_s"] == first[0]["train_s"]  # reused, not trained again
    assert len(record.read_text().splitlines()) == 2
    assert "1 of 2 trials reused" in (tmp_path / "table5.md").read_text()
    # everything recorded: nothing to train; --retime does not take --resume
    assert cli.main([*argv, "--resume"]) == 0
    assert "resume: 2 of 2 trials reused" in capsys.readouterr().err
    assert cli.main(["sweep", "table4", "--retime", "--resume", "--out", str(tmp_path)]) != 0


@pytest.mark.skipif(not HEAD.exists(), reason="shared Sim2Real data not present")
def test_resume_advice_only_when_a_trial_finished(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from grf_train.commands import sweep

    def fail_after(finished: int) -> Callable[..., None]:
        def run(specs: list[dict], npz: Path, workers: int,
                on_row: Callable[[dict, dict], None]) -> None:  # stands in for _run_local
            for spec in specs[:finished]:
                on_row(spec, {"count": spec["count"], "interval_ms": spec["interval"]})
            raise OSError("disk full")
        return run

    argv = ["sweep", "table5", "--tiny", "--workers", "1", "--out", str(tmp_path)]
    monkeypatch.setattr(sweep, "_run_local", fail_after(0))
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert "disk full" in err and "stopped:" not in err  # nothing to resume
    monkeypatch.setattr(sweep, "_run_local", fail_after(1))
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert "disk full" in err
    assert "stopped: 1 of 2 trials finished" in err and "--resume trains only the other 1" in err


def test_table4_paper_protocol_scores_random_collector_rows(tmp_path: Path) -> None:
    """--protocol paper: validation rows are 10 % of the collector's rows, drawn at random
    (from every run); the default protocol holds out whole runs and also scores their
    collector rows."""
    import numpy as np
    from grf_train.commands import sweep
    from test_train_pipeline import synthetic_log

    log = synthetic_log(tmp_path / "sim.csv", runs=4, n=800)
    p = __import__("argparse").ArgumentParser()
    sweep.add_arguments(p)
    runs = sweep.prepare(p.parse_args(["table4", "--data", str(log), "--out", "x"]),
                         tmp_path)[0]
    paper_arrays = sweep.prepare(p.parse_args(["table4", "--data", str(log), "--out", "x",
                                               "--protocol", "paper"]), tmp_path)[0]
    assert paper_arrays["c_va"].all()  # collector rows only
    n = len(paper_arrays["y_va"]) + len(paper_arrays["y_tr"])
    assert len(paper_arrays["y_va"]) == round(0.1 * n)
    assert n <= len(runs["y_va"]) + len(runs["y_tr"])
    assert not np.array_equal(runs["x_va"][: len(paper_arrays["x_va"])], paper_arrays["x_va"])
    rc = cli.main(["sweep", "table4", "--tiny", "--data", str(log), "--workers", "1",
                   "--protocol", "paper", "--out", str(tmp_path / "paper")])
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "paper" / "table4.csv").open()))
    assert {r["protocol"] for r in rows} == {"paper"}
    assert all(r["rmse_collector_n"] == r["rmse_n"] for r in rows)
    assert rows[0]["paper_rmse_n"] in ("0.0024", "0.0005")
    with pytest.raises(ValueError, match="--split is table5's"):
        sweep.grid(p.parse_args(["table4", "--out", "x", "--tiny", "--split", "random"]))


def test_table5_random_split_is_its_own_cell(tmp_path: Path) -> None:
    if not HEAD.is_file():
        pytest.skip("shared Sim2Real data not present")
    rc = cli.main(["sweep", "table5", "--tiny", "--workers", "1", "--split", "random",
                   "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "table5.csv").open()))
    assert {r["split"] for r in rows} == {"random"}
    assert rows[0]["paper_mse"] == "2.1057"
    assert all(float(r["mse"]) > 0 for r in rows)
