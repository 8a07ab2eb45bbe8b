"""Summarise a `scripts/mutants` run: caught / missed / equivalent per file.

Usage: python scripts/mutants_report.py OUT_DIR EQUIVALENTS_MD [FILE ...]

Reads, for each Rust file, cargo-mutants' lists `OUT_DIR/rust/<file>/mutants.out/
{caught,missed,timeout,unviable,previously_caught}.txt` and those of the earlier rounds kept
under `OUT_DIR/rust/<file>/rounds/*/` (a later round's outcome of a mutant wins: a rerun after
new tests turns a miss into a catch), and the cosmic-ray dumps `OUT_DIR/*.jsonl`, and the hand-written mutants of `OUT_DIR/targeted.tsv`. A missed
mutant is excused only when its description appears, in backticks, in EQUIVALENTS_MD (with the
reason it cannot change behaviour). FILEs are the files a complete run covers: one with no
outcome at all is reported as not run. Exit 0 when every missed mutant is excused and every
FILE was run, 1 otherwise or when there is nothing to report.
"""

from __future__ import annotations

import json
import re
import sys
from collections import defaultdict
from pathlib import Path

KINDS = ("caught", "missed", "timeout", "unviable")


def read_round(folder: Path, outcome: dict[str, str]) -> None:
    """Record the outcome of each mutant listed in one round's folder (later calls win)."""
    # `previously_caught.txt` (an `--iterate` round's skipped mutants) holds what earlier rounds
    # caught or found unviable: the earlier rounds' own lists, read first, tell which.
    path = folder / "previously_caught.txt"
    if path.exists():
        for line in path.read_text().splitlines():
            outcome.setdefault(line.strip(), "caught")
    for kind in KINDS:
        path = folder / f"{kind}.txt"
        if path.exists():
            for line in path.read_text().splitlines():
                if line.strip():
                    outcome[line.strip()] = kind


def rust_outcomes(out: Path) -> list[tuple[str, str, str]]:
    """(file, kind, description) of each Rust mutant, from cargo-mutants' text lists."""
    found = []
    for per_file in sorted(p for p in (out / "rust").glob("*") if p.is_dir()):
        outcome: dict[str, str] = {}
        rounds = sorted(p for p in (per_file / "rounds").glob("*") if p.is_dir())
        for folder in [*rounds, per_file / "mutants.out"]:
            read_round(folder, outcome)
        found += [(desc.split(":", 1)[0], kind, desc) for desc, kind in outcome.items() if desc]
    return found


def python_outcomes(out: Path) -> list[tuple[str, str, str]]:
    """(file, kind, description) of each Python mutant, from cosmic-ray's JSON dumps."""
    kinds = {"killed": "caught", "survived": "missed", "incompetent": "unviable"}
    found = []
    for dump in sorted(out.glob("*.jsonl")):
        for line in dump.read_text().splitlines():
            item, result = json.loads(line)
            for m in item["mutations"]:
                desc = f"{m['module_path']}:{m['start_pos'][0]}: {m['operator_name']} #{m['occurrence']}"
                if result is None:
                    kind = "not run"
                elif result.get("worker_outcome") == "timeout":
                    kind = "timeout"
                else:
                    kind = kinds.get(result.get("test_outcome") or "", "unviable")
                found.append((m["module_path"], kind, desc))
    return found


def targeted_outcomes(out: Path) -> list[tuple[str, str, str]]:
    """(file, kind, description) of the hand-written mutants `scripts/mutants` applies itself
    (`OUT_DIR/targeted.tsv`, one per line: file, kind, description, tab-separated)."""
    path = out / "targeted.tsv"
    if not path.exists():
        return []
    return [tuple(line.split("\t", 2)) for line in path.read_text().splitlines() if line]


def equivalents(md: Path) -> list[re.Pattern[str]]:
    """Mutant descriptions listed as equivalent: the backticked text opening each list item.
    A `*` in an entry stands for any text (one entry for, e.g., every operator cosmic-ray
    tries on one type annotation); everything else matches literally."""
    if not md.exists():
        return []
    entries = (m.group(1).strip() for m in re.finditer(r"^- `([^`]+)`", md.read_text(), re.M))
    return [re.compile(".*".join(re.escape(part) for part in e.split("*"))) for e in entries]


def main(argv: list[str]) -> int:
    if len(argv) < 2 or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    out, md, expected = Path(argv[0]), Path(argv[1]), argv[2:]
    found = rust_outcomes(out) + python_outcomes(out) + targeted_outcomes(out)
    if not found:
        print(f"mutants: no results under {out} (run scripts/mutants first)", file=sys.stderr)
        return 1
    excused = equivalents(md)
    table: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    unexcused = []
    for file, kind, desc in found:
        if kind == "missed" and any(p.fullmatch(desc) for p in excused):
            kind = "equivalent"
        elif kind in ("missed", "not run"):
            unexcused.append(desc)
        table[file][kind] += 1
    never = [f for f in expected if f not in table]
    cols = ("caught", "missed", "equivalent", "timeout", "unviable", "not run")
    print(f"{'file':<45}" + "".join(f"{c:>11}" for c in cols))
    for file in sorted(table):
        print(f"{file:<45}" + "".join(f"{table[file][c]:>11}" for c in cols))
    for file in never:
        print(f"{file:<45}" + "".join(f"{'-':>11}" for _ in cols[:-1]) + f"{'all':>11}")
    for desc in unexcused:
        print(f"missed: {desc}")
    if never:
        print(f"mutants: {len(never)} file(s) never run: {' '.join(never)}")
    if unexcused or never:
        if unexcused:
            print(f"mutants: {len(unexcused)} missed and not listed as equivalent in {md}")
        return 1
    print("mutants: every mutant caught or listed as equivalent")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
