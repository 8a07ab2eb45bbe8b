"""A tiny sweep through the real engines: local processes and a local Ray instance."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from grf_train import cli

HEAD = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "sim2real" / "sim2real-head.csv"


@pytest.mark.skipif(not HEAD.exists(), reason="shared Sim2Real data not present")
def test_tiny_table5_on_local_ray(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        rc = cli.main(["sweep", "table5", "--tiny", "--engine", "ray", "--out", str(tmp_path)])
    finally:
        ray.shutdown()
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "table5.csv").open()))
    assert [(r["count"], r["interval_ms"]) for r in rows] == [("5", "1"), ("5", "5")]
    assert all(float(r["mse"]) > 0 for r in rows)
    md = (tmp_path / "table5.md").read_text()
    assert "| interval (ms) | count |" in md and "engine ray" in md


def test_tiny_table4_local(tmp_path: Path) -> None:
    from test_train_pipeline import synthetic_log

    log = synthetic_log(tmp_path / "sim.csv", runs=4, n=800)
    rc = cli.main(["sweep", "table4", "--tiny", "--data", str(log), "--workers", "1",
                   "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "table4.csv").open()))
    assert {r["activation"] for r in rows} == {"swish", "softsign"}
    assert all(float(r["time_us"]) > 0 and float(r["rmse_n"]) > 0 for r in rows)


def test_table4_init_reaches_the_trials() -> None:
    import argparse

    from grf_train.commands import sweep

    p = argparse.ArgumentParser()
    sweep.add_arguments(p)
    specs = sweep.grid(p.parse_args(["table4", "--out", "x", "--init", "variance"]))
    assert len(specs) == 18 and {s["init"] for s in specs} == {"variance"}
    assert {s["init"] for s in sweep.grid(p.parse_args(["table4", "--out", "x"]))} == {"torch"}
