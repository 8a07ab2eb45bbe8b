"""Regenerate the README's results section: ``python -m grf_train.results``.

Runs the full pipeline on the authors' robot (or reuses outputs already in the work directory),
then writes ``docs/results.md`` with the figures copied to ``docs/results/``:

1. simulate the training log (sine grid, 400,000 samples, seed 3) and the cubic evaluation moves;
2. train stage 1 (the results recipe: 120 epochs within a time budget; the time at which its
   held-out collector rows and the cubic moves first met 0.01 N is watched), and score it on
   held-out runs, the cubic moves and the authors' RaiSim validation sets;
3. train the Sim2Real bridge with the default recipe (contiguous and random splits);
4. the Table 4 and Table 5 sweeps;
5. the speed figures (``grf_train.results.speed``): the paper-size ``simulate`` acceptance form
   timed as a whole, ``grf-infer bench`` (paper shapes, the results' models) and torch eager,
   each with the host's load average.

A step is skipped when its output exists and was made from the same inputs (a stamp next to
it records them): a simulated log is redone when its command or the ``grf_rs`` build that
simulated it changed, a stage-1 recipe, the bridge or a sweep when its command or the bytes of
its data changed (a stage-1 recipe that simulates slow or coverage runs itself also when the
build changed; the armature counterfactual's steps also when its robot file changed). The
bridge's seed spread is reused while its file exists. Changes to the Python training code
are not tracked: ``--force`` redoes everything.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from grf_train.atomic import write_text as write_text_atomic
from grf_train.chatter import pd_chatter_note
from grf_train.results.checks import error_budget, gate_check, static_check
from grf_train.results.paths import ROOT, SHARED, SIM2REAL
from grf_train.results.render import init_table, render
from grf_train.results.speed import speed_section, speed_step
from grf_train.results.steps import (
    SIM_SEED,
    TEST_ROWS,
    TEST_SEED,
    armature_step,
    digest,
    fresh,
    reuse_or_run,
    simulate_argv,
    simulator_build,
    stage1_step,
)

__all__ = ["digest", "fresh", "init_table", "main", "reuse_or_run", "simulator_build"]


def main(argv: list[str] | None = None) -> int:
    """Run (or reuse) every step and write the markdown."""
    p = argparse.ArgumentParser(prog="python -m grf_train.results", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", default=str(ROOT / "out" / "results"), help="work directory")
    p.add_argument("--doc", default=str(ROOT / "docs" / "results.md"), help="markdown to write")
    p.add_argument("--robot", default="authors")
    p.add_argument("--samples", type=int, default=400_000)
    p.add_argument("--stage1-seconds", type=float, default=1500.0,
                   help="stage-1 training budget, s")
    p.add_argument("--sweep-profile", choices=["quick", "full"], default="quick",
                   help="Table 4 budget per model (quick: 40 s, full: 240 s)")
    p.add_argument("--skip-sweeps", action="store_true")
    p.add_argument("--skip-speed", action="store_true", help="leave out the speed figures")
    p.add_argument("--engine", choices=["local", "ray"], default="local")
    p.add_argument("--force", action="store_true",
                   help="redo every step, also those whose outputs exist with the same inputs")
    args = p.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    doc = Path(args.doc)
    figs = doc.parent / "results"
    sim, cubic, rand = work / "sim.csv", work / "cubic.csv", work / "random.csv"
    test = work / "sine-test.csv"
    build = simulator_build()
    for path, traj, n, seed in ((sim, "sine-grid", args.samples, SIM_SEED),
                                (cubic, "cubic", 12_000, 4), (rand, "random", 40_000, 5),
                                (test, "sine-grid", TEST_ROWS, TEST_SEED)):
        sim_argv = simulate_argv(args.robot, traj, n, seed, path)
        reuse_or_run(path, {"argv": sim_argv, "grf_rs": build}, sim_argv, args.force,
                     replace=True)
    s1, evals = stage1_step(work / "stage1", sim, test, cubic, rand, args, plots=True,
                            extra=["--watch", str(cubic)])
    if test.exists():
        s1["error_budget"] = error_budget(work / "stage1" / "stage1.safetensors", test, args.robot)
        s1["pd_chatter"] = pd_chatter_note(test, args.robot, evals.get("sine-grid-test"))
        s1["armature"] = armature_step(work / "armature", args, build, s1, evals, sim, test)
    # Ablation: the same recipe without the static-map prior (the paper's plain network).
    plain, plain_evals = stage1_step(work / "stage1-plain", sim, test, cubic, rand, args,
                                     plots=False, extra=["--prior", "none"])
    # The --quick profile, exactly the acceptance form, on the same 400k-sample sine grid.
    quick_dir = work / "stage1-quick"
    quick = stage1_step(quick_dir, sim, test, cubic, rand, args, plots=False,
                        argv=["train-stage1", "--data", str(sim), "--out", str(quick_dir),
                              "--robot", args.robot, "--quick", "--json"])
    bdir = work / "bridge"
    bridge_argv = ["train-bridge", "--data", str(SIM2REAL), "--out", str(bdir), "--json"]
    reuse_or_run(bdir / "metrics.json", {"argv": bridge_argv, "data": digest(SIM2REAL)},
                 bridge_argv, args.force)
    br = json.loads((bdir / "metrics.json").read_text())
    from grf_train.bridge import BridgeRecipe, rest_drift, seed_spread
    from grf_train.data import read_sim2real

    real = read_sim2real(SIM2REAL)
    spread_path = bdir / "seed-spread.json"
    if args.force or not spread_path.exists():
        print("$ bridge seed spread (16 single networks on the contiguous split)", flush=True)
        spread_path.write_text(json.dumps(seed_spread(*real, BridgeRecipe())) + "\n")
    br["seed_spread"] = json.loads(spread_path.read_text())
    br["rest_drift"] = rest_drift(*real)
    br["gate"] = gate_check(bdir / "bridge.safetensors", real[0])
    sweeps: dict[str, str] = {}
    if not args.skip_sweeps:
        sdir = work / "sweeps"
        # A sweep cut short by an interrupt keeps its finished trials; redone, it reuses them.
        resume = [] if args.force else ["--resume"]
        for table, extra in (("table5", []), ("table4", ["--data", str(sim)])):
            prof = ["--quick"] if (table == "table4" and args.sweep_profile == "quick") else []
            cells = ["sweep", table, *extra, *prof]  # what the table depends on (not the engine)
            md = sdir / f"{table}.md"
            reuse_or_run(md, {"argv": cells, "data": digest(sim) if extra else None},
                         [*cells, "--engine", args.engine, "--out", str(sdir), "--json",
                          *resume], args.force)
            sweeps[table] = md.read_text()
        if args.sweep_profile == "full":
            # The 27-layer cells again with the variance-preserving init, side by side.
            vdir = work / "sweeps" / "init-variance"
            init_argv = ["sweep", "table4", "--data", str(sim), "--init", "variance", "--layers",
                         "27"]
            reuse_or_run(vdir / "table4.csv", {"argv": init_argv, "data": digest(sim)},
                         [*init_argv, "--engine", args.engine, "--out", str(vdir), "--json",
                          *resume], args.force)
            sweeps["table4-init"] = init_table(work / "sweeps" / "table4.csv",
                                               vdir / "table4.csv")
    speed = None if args.skip_speed else speed_step(
        work / "speed", work / "stage1" / "stage1.safetensors", bdir / "bridge.safetensors",
        build, args.force)
    doc.parent.mkdir(parents=True, exist_ok=True)
    text = render(args, s1, evals, br, sweeps, figs, (plain, plain_evals), quick)
    text = text.replace("## Sim2Real bridge", static_check(args.robot, sim) + "## Sim2Real bridge", 1)
    if speed is not None:
        text = text.rstrip("\n") + "\n\n" + speed_section(speed)
    # Paths relative to the repository (the document is read from a clone anywhere).
    text = text.replace(str(ROOT) + "/", "").replace(str(SHARED.resolve()) + "/", "../shared/")
    write_text_atomic(doc, text)
    print(f"wrote {doc}")
    return 0

