"""Regenerate the README's results section: ``python -m grf_train.results``.

Runs the full pipeline on the authors' robot (or reuses outputs already in the work directory),
then writes ``docs/results.md`` with the figures copied to ``docs/results/``:

1. simulate the training log (sine grid, 400,000 samples, seed 3) and the cubic evaluation moves;
2. train stage 1 (the results recipe: 120 epochs within a time budget; the time at which its
   held-out collector rows and the cubic moves first met 0.01 N is watched), and score it on
   held-out runs, the cubic moves and the authors' RaiSim validation sets;
3. train the Sim2Real bridge with the default recipe (contiguous and random splits);
4. the paper's tables beside ours (``grf_train.results.paper_tables``), one section each:
   ``table4``: the Table 4 sweep scored on held-out runs (all rows and their collector rows)
   and again on the paper's protocol (``sweep table4 --protocol paper``: collector rows, 10 %
   of them at random for validation), and model 15 alone on that protocol with Algorithm 1
   for ``--model15-seconds`` (``grf_train.results.model15``: its learning curve, where its
   error lives, the label's own floor); ``table5``: the Table 5 sweep on the contiguous split
   and on a random row split (``sweep table5 --split random``); ``table6``: the stand-in
   robot (``grf_train.results.table6``: ``leg-driver run --sim --fast`` logs with undeclared
   effects, stage 1 on the nominal simulator, the bridge, the SMO, the momentum observer and
   close-the-loop's updated model);
5. the speed figures (``grf_train.results.speed``): the paper-size ``simulate`` acceptance form
   timed as a whole, ``grf-infer bench`` (paper shapes, the results' models) and torch eager,
   each with the host's load average.

``--only table4,table5,table6`` (any of them) runs only those steps and rewrites only their
sections of the existing document, between their marker comments; every other byte of the file
stays as it was. With the ``--table4-*``, ``--table5-*`` and ``--table6-*`` budget options
(stated in each table's caption) it fits a small machine.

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

from grf_train import paper
from grf_train.atomic import write_text as write_text_atomic
from grf_train.chatter import pd_chatter_note
from grf_train.results import model15
from grf_train.results.checks import error_budget, gate_check, static_check
from grf_train.results.paper_tables import table4_section, table5_section, table6_section
from grf_train.results.paths import ROOT, SHARED, SIM2REAL
from grf_train.results.render import init_table, render
from grf_train.results.sections import PAPER_SECTIONS, carry_kept, replace_section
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
    p.add_argument("--only", type=_sections, default=None, metavar="T[,T...]",
                   help="regenerate only these paper-table sections of --doc in place: "
                   + ", ".join(PAPER_SECTIONS))
    p.add_argument("--workers", type=int, default=2, help="sweep worker processes")
    p.add_argument("--table4-rows", type=int, default=0,
                   help="Table 4 training rows per model (0: the profile's)")
    p.add_argument("--table4-seconds", type=float, default=0.0,
                   help="Table 4 training budget per model, s (0: the profile's)")
    p.add_argument("--table4-epochs", type=int, default=0,
                   help="Table 4 epochs per model (0: the profile's)")
    p.add_argument("--model15-seconds", type=float, default=model15.SECONDS,
                   help="Table 4: model 15 (swish 9 x 32) alone on the paper's protocol with "
                   "Algorithm 1, all training rows, for this many seconds of training (0: "
                   "leave the step out)")
    p.add_argument("--table5-epochs", type=int, default=0,
                   help="Table 5 epochs per cell (0: the sweep's default recipe)")
    p.add_argument("--table6-seconds", type=float, default=60.0,
                   help="Table 6 stand-in: seconds per motion")
    p.add_argument("--table6-samples", type=int, default=200_000,
                   help="Table 6: nominal sine-grid samples stage 1 trains on")
    p.add_argument("--table6-ensemble", type=int, default=4, help="Table 6: bridge members")
    p.add_argument("--table6-epochs", type=int, default=30, help="Table 6: bridge epochs")
    args = p.parse_args(argv)
    if args.only is not None:
        return regenerate_only(args)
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
    sections: dict[str, str] = {}
    if not args.skip_sweeps:
        resume = [] if args.force else ["--resume"]
        sections = paper_sections(args, work, PAPER_SECTIONS)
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
    for name, body in sections.items():
        if name == "table4" and "table4-init" in sweeps:
            body += ("\nThe 27-layer cells again with `--init variance`, same data and budget "
                     "(`sweep table4 --init variance --layers 27`):\n\n" + sweeps["table4-init"])
        text = replace_section(text, name, body)
    if speed is not None:
        text = text.rstrip("\n") + "\n\n" + speed_section(speed)
    # Paths relative to the repository (the document is read from a clone anywhere).
    text = text.replace(str(ROOT) + "/", "").replace(str(SHARED.resolve()) + "/", "../shared/")
    if doc.exists():
        text = carry_kept(doc.read_text(), text)
    write_text_atomic(doc, text)
    print(f"wrote {doc}")
    return 0



def _sections(text: str) -> tuple[str, ...]:
    """``--only``'s value: a comma-separated list of paper-table sections."""
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [t for t in names if t not in PAPER_SECTIONS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"{bad[0] if bad else text!r}: not a section (one of {', '.join(PAPER_SECTIONS)})")
    return names


def _read_csv(path: Path) -> list[dict] | None:
    import csv

    if not path.is_file():
        return None
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _sweep(args: argparse.Namespace, out: Path, table: str, cells: list[str],
           data: Path | None) -> list[dict] | None:
    """Run (or reuse) one sweep into ``out``; its CSV rows."""
    resume = [] if args.force else ["--resume"]
    reuse_or_run(out / f"{table}.md", {"argv": cells, "data": digest(data) if data else None},
                 [*cells, "--engine", args.engine, "--workers", str(args.workers), "--out",
                  str(out), "--json", *resume], args.force)
    return _read_csv(out / f"{table}.csv")


def table4_budget(args: argparse.Namespace) -> tuple[list[str], str]:
    """The Table 4 sweep's budget options and the caption sentence naming them."""
    from grf_train.commands.sweep import budget

    ns = argparse.Namespace(table="table4", quick=args.sweep_profile == "quick", tiny=False,
                            epochs=args.table4_epochs, max_seconds=args.table4_seconds,
                            max_rows=args.table4_rows, workers=1)
    b = budget(ns)
    opts = ["--quick"] if ns.quick else []
    for flag, v in (("--epochs", args.table4_epochs), ("--max-seconds", args.table4_seconds),
                    ("--max-rows", args.table4_rows)):
        if v:
            opts += [flag, f"{v:g}"]
    text = (f"Ours: `sweep table4` ({args.sweep_profile} profile"
            + (", reduced" if len(opts) > int(ns.quick) else "")
            + f"), {b['max_rows']:,} training rows of a {args.samples:,}-sample sine grid "
            f"(robot `{args.robot}`), at most {b['epochs']} epochs or {b['max_seconds']:g} s "
            "per model, the adaptive batch from 64 (Algorithm 1's rule, not its batch 16 and "
            f"{paper.ALGORITHM1.epochs} epochs on {paper.SAMPLES:,} samples), plain networks. "
            "Paper protocol: the collector's rows only (`collector rows` in Stage 1 above), "
            f"{100 * paper.VALID_FRACTION:.0f} % of them at random for validation (`sweep table4 "
            "--protocol paper`); held-out runs: 10 % of the runs held out, all their rows and "
            "their collector rows scored. Our time: grf-infer, one estimate, on this shared "
            "machine; the paper's: libtorch on theirs.")
    return opts, text


def paper_sections(args: argparse.Namespace, work: Path, names: tuple[str, ...]
                   ) -> dict[str, str]:
    """Run (or reuse) the steps of the named paper-table sections; their markdown."""
    from grf_train.bridge import BridgeRecipe
    from grf_train.results import table6

    out: dict[str, str] = {}
    sdir = work / "sweeps"
    if "table6" in names:
        b = table6.Table6Budget(seconds=args.table6_seconds, samples=args.table6_samples,
                                ensemble=args.table6_ensemble, epochs=args.table6_epochs)
        scores, caption = table6.step(work / "table6", b, args.force)
        out["table6"] = table6_section(scores, caption)
    if "table5" in names:
        ep = ["--epochs", str(args.table5_epochs)] if args.table5_epochs else []
        con = _sweep(args, sdir, "table5", ["sweep", "table5", *ep], None)
        ran = _sweep(args, sdir / "random", "table5",
                     ["sweep", "table5", "--split", "random", *ep], None)
        d = BridgeRecipe()
        epochs = args.table5_epochs or d.epochs
        caption = (f"Ours: `sweep table5` on `{SIM2REAL.name}`, the default bridge recipe "
                   f"with one seed per cell (the deployed bridge averages {d.ensemble}), "
                   f"{epochs} epochs per cell"
                   + (f" (a reduced recipe: the default is {d.epochs})"
                      if epochs != d.epochs else "")
                   + ", no drift term (the paper's table compares windows alone). Random: "
                   f"{100 * paper.VALID_FRACTION:.0f} % of the windows at random scored (neighbouring "
                   "windows leak into training); contiguous: the last ~22 % of the rows, cut "
                   "in a rest. The paper's split is not stated; its two best cells in bold.")
        out["table5"] = table5_section(ran, con, caption)
    if "table4" in names:
        sim = work / "sim.csv"
        sim_argv = simulate_argv(args.robot, "sine-grid", args.samples, SIM_SEED, sim)
        reuse_or_run(sim, {"argv": sim_argv, "grf_rs": simulator_build()}, sim_argv,
                     args.force, replace=True)
        opts, caption = table4_budget(args)
        runs = _sweep(args, sdir, "table4", ["sweep", "table4", "--data", str(sim), *opts], sim)
        pap = _sweep(args, sdir / "paper", "table4",
                     ["sweep", "table4", "--data", str(sim), "--protocol", "paper", *opts], sim)
        long_row, long_text = model15_step(args, sdir / "paper-model15", sim)
        out["table4"] = table4_section(pap, runs, caption, long_row, long_text)
    return {k: out[k] for k in PAPER_SECTIONS if k in out}


def model15_step(args: argparse.Namespace, out: Path, sim: Path) -> tuple[dict | None, str]:
    """Table 4's model 15 alone on the paper's protocol for ``--model15-seconds`` (a one-cell
    sweep, reused like the others), scored by row class, with the label's floor; its sweep row
    and markdown (``None, ""`` when the step is left out)."""
    if not args.model15_seconds > 0:
        return None, ""
    rows = _sweep(args, out, "table4", model15.argv(sim, args.model15_seconds, args.samples), sim)
    row = rows[0] if rows else None
    if row is None:
        return None, model15.section(None, [], None, None, args.model15_seconds)
    from grf_train.commands.sweep import table4_model

    path = table4_model(out, *model15.CELL)
    parts = model15.breakdown(path, sim, args.robot) if path.is_file() else None
    text = model15.section(row, model15.read_curve(row), parts,
                           model15.label_floor(sim, args.robot), args.model15_seconds,
                           model15.authors_network(SHARED / "peer"))
    return row, text


def regenerate_only(args: argparse.Namespace) -> int:
    """``--only``: run the named sections' steps and rewrite only those sections of ``--doc``
    (which must exist); the rest of the file is left byte for byte."""
    doc = Path(args.doc)
    if not doc.is_file():
        raise SystemExit(f"--only: {doc} does not exist (run without --only once to write it)")
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    # The cheapest first; the document is written after each, so a later step that fails or
    # is interrupted keeps the sections already done.
    for name in RUN_ORDER:
        if name not in args.only:
            continue
        body = paper_sections(args, work, (name,))[name]
        body = body.replace(str(ROOT) + "/", "").replace(str(SHARED.resolve()) + "/",
                                                         "../shared/")
        write_text_atomic(doc, replace_section(doc.read_text(), name, body))
        print(f"wrote section {name} into {doc}", flush=True)
    return 0


#: The order ``--only`` runs its sections in (cheapest first).
RUN_ORDER = ("table6", "table5", "table4")
