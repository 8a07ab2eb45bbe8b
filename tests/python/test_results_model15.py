"""Table 4's model 15 alone, trained longer: the sweep command it runs carries its recipe into
the trial, the recipe options refuse bad values, its learning curve and section are computed
from the figures, and Table 4's summary takes its figure."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest
from grf_train import paper
from grf_train.commands import sweep
from grf_train.results import model15
from grf_train.results.paper_tables import table4_section


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    sweep.add_arguments(p)
    return p


def test_the_long_run_is_one_paper_protocol_cell_with_algorithm_1() -> None:
    argv = model15.argv(Path("/d/sim.csv"), 3300.0, 400_000)
    args = _parser().parse_args([*argv[1:], "--out", "x"])
    (spec,) = sweep.grid(args)
    assert (spec["activation"], spec["layers"], spec["nodes"]) == model15.CELL
    assert spec["protocol"] == "paper"
    assert spec["batch"] == paper.ALGORITHM1.batch == 16
    assert spec["lr"] == 1e-3 and spec["max_batch"] == 2048 and spec["schedule"] == "cosine"
    assert spec["max_seconds"] == 3300.0 and spec["max_rows"] == 400_000


def test_recipe_options_name_only_what_differs_and_refuse_bad_values() -> None:
    p = _parser()
    (plain,) = sweep.grid(p.parse_args(["table4", "--out", "x", "--tiny", "--layers", "3",
                                        "--nodes", "8", "--activations", "swish"]))
    assert not {"lr", "batch", "max_batch", "schedule"} & set(plain)  # old trials keep keys
    (same,) = sweep.grid(p.parse_args(["table4", "--out", "x", "--tiny", "--layers", "3",
                                       "--nodes", "8", "--activations", "swish", "--lr", "3e-3"]))
    assert same == plain
    for bad in (["--lr", "-1"], ["--lr", "nan"], ["--batch", "64", "--max-batch", "32"]):
        with pytest.raises(ValueError, match=bad[-2]):
            sweep.grid(p.parse_args(["table4", "--out", "x", "--tiny", *bad]))
    with pytest.raises(ValueError, match="--max-batch is for Table 4"):
        sweep.grid(p.parse_args(["table5", "--out", "x", "--tiny", "--max-batch", "99"]))
    with pytest.raises(ValueError, match="--schedule is for Table 4"):
        sweep.grid(p.parse_args(["table5", "--out", "x", "--tiny", "--schedule", "cosine"]))


def test_paper_split_is_ten_percent_of_the_collector_rows() -> None:
    c = np.zeros(1000, bool)
    c[100:900] = True
    i_tr, i_va = sweep.paper_split(c)
    assert len(i_va) == 80 and len(i_tr) == 720
    assert c[i_va].all() and c[i_tr].all() and not set(i_tr) & set(i_va)
    assert np.array_equal(sweep.paper_split(c)[1], i_va)  # fixed seed


def _curve(n: int = 100) -> list[dict]:
    # validation RMSE falls as 1 / epoch from 0.1 N; one second per epoch
    return [{"epoch": k, "batch": 16 * 2 ** min(k, 7), "lr": 1e-3, "seconds": k + 1.0,
             "train_mse": (0.2 / (k + 1)) ** 2, "val_mse": (0.1 / (k + 1)) ** 2}
            for k in range(n)]


def test_curve_points_take_the_best_validation_so_far() -> None:
    pts = model15.curve_points(_curve())
    assert [p["fraction"] for p in pts][-2:] == [0.5, 1.0]
    half, end = pts[-2], pts[-1]
    assert half["epoch"] == 50 and end["epoch"] == 100
    assert math.isclose(half["val_rmse"], 0.1 / 50) and math.isclose(end["val_rmse"], 0.001)
    assert model15.curve_points([]) == []


def test_read_curve_prefers_the_final_file_and_falls_back_to_the_live_one(tmp_path: Path) -> None:
    final = tmp_path / "m-curve.json"
    live = final.with_suffix(".jsonl")
    live.write_text("".join(json.dumps(r) + "\n" for r in _curve(3)))
    assert len(model15.read_curve({"curve": str(final)})) == 3
    final.write_text(json.dumps({"history": {"epochs": _curve(5)}}))
    assert len(model15.read_curve({"curve": str(final)})) == 5
    assert model15.read_curve({}) == []


def _row(rmse: float) -> dict:
    return {"rmse_n": str(rmse), "epochs": "100", "train_rows": "300000", "train_s": "100"}


def test_section_says_how_far_from_the_paper_and_what_more_budget_would_take() -> None:
    parts = {"rmse": 0.001, "rows": 100, "engine": "grf-infer", "f64_vs_engine": 1e-6,
             "rmse_f64": 0.001,
             "parts": {"cone": {"rows": 10, "rmse": 0.003, "share": 0.9},
                       "stops": {"rows": 0, "rmse": float("nan"), "share": 0.0},
                       "rest": {"rows": 90, "rmse": 0.0003, "share": 0.1}}}
    floor = {"noise": 1.5e-5, "rows": 1000, "f32_spacing": 1.9e-6, "rigid_median": 2.6e-4,
             "rigid_p99": 2.3e-3}
    md = model15.section(_row(0.001), _curve(), parts, floor, 3300.0)
    assert "**0.001 N** against the paper's 0.00004 N (25.0x; not within 10x" in md
    # the second half took 0.002 -> 0.001 N: 2x; 25x / 10x needs log2(2.5) more doublings
    assert "down 2x" in md and f"about {math.log2(2.5):.1f} more doublings" in md
    assert "90 % of the squared error" in md and "near a joint stop" not in md
    assert "Neither stops a network" in md
    near = model15.section(_row(0.0003), _curve(), None, {**floor, "noise": 5e-4}, 3300.0)
    assert "within 10x" in near and "not within" not in near and "doublings" not in near
    assert "no network fits below it" in near
    assert model15.section(None, [], None, None, 60.0).endswith("Not run.\n")
    theirs = model15.section(_row(0.001), [], None, None, 60.0, {"valid2": 0.0025})
    assert "valid2 0.0025 N (62x their Table 4 figure)" in theirs


def test_the_authors_network_scores_as_their_readme_says() -> None:
    peer = Path(__file__).resolve().parents[2].parent / "shared" / "peer"
    if not (peer / "author-stage1-model1.pt").is_file():
        pytest.skip("the authors' network is not present")
    got = model15.authors_network(peer)
    assert round(got["valid1"], 4) == 0.0006 and round(got["valid2"], 4) == 0.0025


def test_table4_summary_takes_the_long_run_when_there_is_one() -> None:
    rows = [{"activation": r.activation, "layers": str(r.layers), "nodes": str(r.nodes),
             "rmse_n": str(r.rmse * 1000), "time_us": "0.3", "epochs": "6"}
            for r in paper.TABLE4]
    md = table4_section(rows, None, "c", {"rmse_n": "0.0003"}, "### Model 15 alone\n\nbody\n")
    line1 = next(ln for ln in md.splitlines() if ln.startswith("- Model 15"))
    assert "trained alone for longer: 0.0003 N" in line1 and "(7.5x, within 10x)" in line1
    assert "in the sweep's budget 0.04 N" in line1
    assert md.index("### Model 15 alone") < md.index("- Model 15")
    assert len([ln for ln in md.splitlines() if ln.startswith("- ")]) == 3
