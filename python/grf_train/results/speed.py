"""The results pipeline's speed step: the simulator and the estimator timed on this host.

Three figures, each as a median over ``RUNS`` runs with the 1-minute load average read before
every run (the host is shared: a figure means little without the load beside it):

- the paper-size simulation, the ``grf-train simulate`` acceptance form (1,303,309 rows of the
  ``random`` set, seed 12, written as ``.npz``) timed as a whole process;
- ``grf-infer bench --json`` without a model (random weights of the paper's shapes) and with
  the results' stage 1 and bridge (``--model``, ``--bridge``): the full two-stage update;
- torch eager on the same stage 1 in the same step (``grf_train.bench_torch``), for the ratio.

The step is reused while its stamp records the same ``grf_rs`` build, ``grf-infer`` binary and
models; ``--force`` measures again.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from grf_train.atomic import write_text as write_text_atomic

#: Runs per figure (their median is reported, the range beside it).
RUNS = 3
#: The simulate acceptance form's arguments (without ``--out``).
SIMULATE = ["simulate", "--robot", "default", "--trajectory", "random", "--samples", "1303309",
            "--seed", "12", "--no-progress"]


def load1() -> float:
    """The 1-minute load average (NaN where the OS has none)."""
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def time_simulate(runs: int = RUNS) -> list[dict]:
    """Wall time of the simulate acceptance form as a whole process, ``runs`` times."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / "big.npz"
        for _ in range(runs):
            big.unlink(missing_ok=True)
            load = load1()
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "grf_train.cli", *SIMULATE, "--out", str(big)],
                           check=True, stdout=subprocess.DEVNULL)
            out.append({"seconds": time.perf_counter() - t0, "load1": load})
    return out


def time_bench(exe: str, extra: list[str], runs: int = RUNS) -> list[dict]:
    """``grf-infer bench --json [extra]``, ``runs`` times: its JSON with the load before it."""
    out = []
    for _ in range(runs):
        load = load1()
        proc = subprocess.run([exe, "bench", "--json", *extra], capture_output=True, text=True,
                              check=True)
        out.append({**json.loads(proc.stdout), "load1": load})
    return out


def speed_step(work: Path, stage1: Path, bridge: Path, build: str, force: bool) -> dict:
    """Measure (or reuse) the three figures; returns the ``speed.json`` dict."""
    from grf_train.bench_torch import find_grf_infer
    from grf_train.results.steps import digest, fresh

    exe = find_grf_infer(None)
    models = [p for p in (stage1, bridge) if p.exists()]
    inputs = {"grf_rs": build, "grf_infer": digest(Path(exe)),
              "models": {str(p): digest(p) for p in models}, "runs": RUNS}
    out, stamp = work / "speed.json", work / "speed.inputs.json"
    if fresh(out, stamp, inputs, force):
        return json.loads(out.read_text())
    print("$ speed: simulate acceptance form, grf-infer bench, torch eager", flush=True)
    result: dict = {"simulate": time_simulate(), "bench_paper": time_bench(exe, [])}
    if len(models) == 2:
        result["bench_model"] = time_bench(exe, ["--model", str(stage1), "--bridge", str(bridge)])
        proc = subprocess.run([sys.executable, "-m", "grf_train.bench_torch", "--model",
                               str(stage1), "--json"], capture_output=True, text=True, check=True)
        result["torch"] = json.loads(proc.stdout)
    work.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, json.dumps(result) + "\n")
    stamp.write_text(json.dumps(inputs) + "\n")
    return result


def _median_range(values: list[float], fmt: str) -> str:
    """``median (lo-hi)`` of ``values`` formatted with ``fmt``."""
    return (f"{format(statistics.median(values), fmt)} "
            f"({format(min(values), fmt)}-{format(max(values), fmt)})")


def speed_section(speed: dict) -> str:
    """The markdown of the speed figures (a ``## Speed`` section)."""
    loads = [r["load1"] for part in ("simulate", "bench_paper", "bench_model")
             for r in speed.get(part, [])]
    lines = ["## Speed on this host", "",
             f"Medians of {RUNS} runs (range in brackets); 1-minute load average before the "
             f"runs {min(loads):.1f}-{max(loads):.1f} on this 2-core host "
             "(`grf_train.results.speed`).", "",
             "| what | figure | target |", "|---|---|---|"]
    sim = [r["seconds"] for r in speed["simulate"]]
    lines.append(f"| `grf-train {' '.join(SIMULATE[:-1])} --out big.npz`, whole process | "
                 f"{_median_range(sim, '.2f')} s | <= 4 s |")
    for key, what in (("bench_paper", "`grf-infer bench --json`, paper shapes (random "
                                      "weights, stage 1 9 x 32, bridge 20-8x6-1)"),
                      ("bench_model", "`grf-infer bench --json`, the results' stage 1 and "
                                      "bridge")):
        runs = speed.get(key)
        if not runs:
            continue
        upd = _median_range([r["update_ns"] for r in runs], ".0f")
        s1 = statistics.median(r["stage1_ns"] for r in runs)
        br = statistics.median(r["bridge_ns"] for r in runs)
        lines.append(f"| {what}: full update (`update_ns`) | {upd} ns (stage 1 alone {s1:.0f}, "
                     f"bridge alone {br:.0f}) | <= 600 ns |")
    torch = speed.get("torch")
    if torch:
        lines.append(f"| torch eager stage 1 (same step, 1 thread) against grf-infer's stage 1 | "
                     f"{torch['torch_stage1_ns'] / 1e3:.1f} us, {torch['speedup_stage1']:.0f}x | "
                     ">= 100x |")
    return "\n".join(lines) + "\n\n"
