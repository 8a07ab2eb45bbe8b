"""Close-the-loop robustness matrix: every vocabulary effect, two pairs, none and one effect out of
the vocabulary, on logs from several sources, scored against the issue's criteria.

``PYTHONPATH=tests/python python -m support.matrix [--sources driver,refsim,sine-grid,random,cubic]
[--seconds 60] [--out DIR] [--json]``

Sources: ``sine-grid``, ``random``, ``cubic``, ``mix`` (``grf_rs.simulate``, rapier, with those
trajectory sets), ``refsim`` (the independent numpy simulator: other contact model, integrator
and friction smoothing) and ``driver`` (``leg-driver run --sim --fast`` end to end, exported
with ``leg-driver export``). Every log carries the sensing nuisances of
:data:`testdata.NUISANCE` and only the eight standard columns reach the analysis. A case passes
when: with no effect, none is reported; with effects of the vocabulary, each is named (as
identified or as an indistinguishable alternative) within 20 % and the held-out RMSE is at
least halved; out of the vocabulary, no effect is reported with high confidence.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from grf_train.closeloop.logio import leg_driver_binary, read_measured
from grf_train.closeloop.pipeline import Options, run_joint

from support import testdata

CASES: list[dict[str, float]] = [
    {},
    {"hip_coulomb": 0.3},
    {"knee_coulomb": 0.3},
    {"hip_viscous": 0.2},
    {"knee_viscous": 0.1},
    {"guide_friction": 2.0},
    {"state_delay": 0.01},
    {"torque_scale": 0.9},
    {"extra_base_mass": 0.4},
    {"sensor_lag": 0.01},
    {"knee_coulomb": 0.3, "extra_base_mass": 0.4},
    {"hip_coulomb": 0.2, "knee_coulomb": 0.3},
    {"knee_backlash": 0.05},
]
OUT_OF_VOCABULARY = {"knee_backlash"}
SOURCES = ("driver", "refsim", "sine-grid", "random", "cubic")


def make_log(source: str, effects: dict[str, float], seconds: float, seed: int, path: Path) -> Path:
    """Write an eight-column log of ``seconds`` from ``source`` with ``effects`` and nuisances."""
    eff = dict(testdata.NUISANCE)
    eff.update(effects)
    if source in ("sine-grid", "random", "cubic", "mix"):
        cols = testdata.simulate(eff, seconds, seed, trajectory=source)
    elif source == "refsim":
        cols = testdata.simulate(eff, seconds, seed, engine="refsim")
    elif source == "driver":
        exe = leg_driver_binary()
        if exe is None:
            raise ValueError("source 'driver' needs the leg-driver binary (run scripts/setup)")
        mcap = path.with_suffix(".mcap")
        mcap.unlink(missing_ok=True)
        args = [exe, "run", "--sim", "--fast", "--duration", str(seconds), "--log", str(mcap)]
        for k, v in eff.items():
            args += ["--effect", f"{k}={v}"]
        subprocess.run(args, check=True, capture_output=True)
        cols = read_measured(mcap)
    else:
        raise ValueError(f"unknown source {source!r} (sine-grid, random, cubic, mix, refsim, driver)")
    return testdata.write_log(path, cols)


def score(truth: dict[str, float], report: dict) -> bool:
    """The issue's criteria for one case (see the module docstring)."""
    found = {e["name"]: e["params"][e["name"]] for e in report["effects"]}
    if not truth:
        return not found
    if set(truth) & OUT_OF_VOCABULARY:
        return all(e.get("confidence") != "high" for e in report["effects"])
    for k, v in truth.items():
        nominal = 1.0 if k == "torque_scale" else 0.0
        if k not in found or abs(found[k] - v) > 0.2 * abs(v - nominal):
            return False
    return report["rmse_after"] <= 0.5 * report["rmse_before"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m support.matrix", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sources", default=",".join(SOURCES), help="comma-separated log sources")
    ap.add_argument("--seconds", type=float, default=60.0, help="log length, s")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--bootstrap", type=int, default=60, help="bootstrap resamples per fit")
    ap.add_argument("--out", default=None, help="keep logs and reports here (default: a temporary folder)")
    ap.add_argument("--json", action="store_true", help="print all rows as JSON")
    args = ap.parse_args(argv)
    from tqdm import tqdm

    sources = [s.strip() for s in args.sources.split(",") if s.strip()]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.out) if args.out else Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        jobs = [(s, c) for s in sources for c in CASES]
        for source, case in tqdm(jobs, desc="cases", disable=args.json):
            name = source + "_" + ("_".join(f"{k}{v:g}" for k, v in case.items()) or "nominal")
            log = make_log(source, case, args.seconds, args.seed, root / f"{name}.csv")
            out = root / name
            out.mkdir(exist_ok=True)
            r = run_joint(read_measured(log), 0.001, out, Options(bootstrap=args.bootstrap, resim=False))
            rows.append({"source": source, "truth": case, "decision": r["decision"],
                         "found": {e["name"]: e["params"][e["name"]] for e in r["effects"]},
                         "rmse_before": r["rmse_before"], "rmse_after": r["rmse_after"],
                         "seconds": r["timing"]["total_s"], "pass": score(case, r)})
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print("| source | undeclared | decision | held-out RMSE before -> after (N) | pass |")
    print("| --- | --- | --- | --- | --- |")
    for r in rows:
        truth = ", ".join(f"{k}={v:g}" for k, v in r["truth"].items()) or "none"
        print(f"| {r['source']} | {truth} | {r['decision']} | {r['rmse_before']:.3f} -> {r['rmse_after']:.3f} | "
              f"{'yes' if r['pass'] else 'no'} |")
    per = {s: (sum(r["pass"] for r in rows if r["source"] == s), sum(r["source"] == s for r in rows)) for s in sources}
    print("\npassed: " + ", ".join(f"{s} {a}/{b}" for s, (a, b) in per.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
