"""The results pipeline's speed step: rendered figures, and reuse while the inputs are the same."""

from __future__ import annotations

from pathlib import Path

import pytest
from grf_train.results import speed


def _bench(update: float, load: float) -> dict:
    return {"update_ns": update, "stage1_ns": 0.6 * update, "bridge_ns": 0.2 * update,
            "load1": load}


def test_section_shows_medians_ranges_loads_and_targets() -> None:
    text = speed.speed_section({
        "simulate": [{"seconds": s, "load1": 1.5} for s in (3.9, 3.5, 4.4)],
        "bench_paper": [_bench(u, 2.0) for u in (560, 540, 610)],
        "bench_model": [_bench(u, 0.5) for u in (900, 950, 910)],
        "torch": {"torch_stage1_ns": 113_000.0, "speedup_stage1": 270.0},
    })
    assert "3.90 (3.50-4.40) s" in text and "<= 4 s" in text
    assert "560 (540-610) ns" in text and "910 (900-950) ns" in text
    assert "load average before the runs 0.5-2.0" in text
    assert "113.0 us, 270x" in text and "--samples 1303309" in text


def test_step_measures_once_and_reuses_while_inputs_hold(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {"sim": 0, "bench": 0}

    def fake_sim(runs: int = speed.RUNS) -> list[dict]:
        calls["sim"] += 1
        return [{"seconds": 3.0, "load1": 1.0}]

    def fake_bench(exe: str, extra: list[str], runs: int = speed.RUNS) -> list[dict]:
        calls["bench"] += 1
        return [_bench(500.0, 1.0)]

    exe = tmp_path / "grf-infer"
    exe.write_text("binary v1")
    monkeypatch.setattr(speed, "time_simulate", fake_sim)
    monkeypatch.setattr(speed, "time_bench", fake_bench)
    monkeypatch.setattr("grf_train.bench_torch.find_grf_infer", lambda explicit: str(exe))
    missing = tmp_path / "none.safetensors"
    first = speed.speed_step(tmp_path / "speed", missing, missing, "build1", force=False)
    assert calls == {"sim": 1, "bench": 1} and "bench_model" not in first
    again = speed.speed_step(tmp_path / "speed", missing, missing, "build1", force=False)
    assert again == first and calls == {"sim": 1, "bench": 1}
    speed.speed_step(tmp_path / "speed", missing, missing, "build2", force=False)
    assert calls == {"sim": 2, "bench": 2}, "a new grf_rs build is measured again"
    exe.write_text("binary v2")
    speed.speed_step(tmp_path / "speed", missing, missing, "build2", force=False)
    assert calls == {"sim": 3, "bench": 3}, "a new grf-infer binary is measured again"
