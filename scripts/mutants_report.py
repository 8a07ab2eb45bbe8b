"""Summarise a `scripts/mutants` run: caught / missed / equivalent per file.

Usage: python scripts/mutants_report.py OUT_DIR EQUIVALENTS_MD

Reads cargo-mutants' `OUT_DIR/rust/mutants.out/{caught,missed,timeout,unviable}.txt` and the
cosmic-ray dumps `OUT_DIR/*.jsonl`. A missed mutant is excused only when its description
appears, in backticks, in EQUIVALENTS_MD (with the reason it cannot change behaviour). Exit 0
when every missed mutant is excused, 1 otherwise or when there is nothing to report.
"""

from __future__ import annotations

import json
import re
import sys
from collections import defaultdict
from pathlib import Path

KINDS = ("caught", "missed", "timeout", "unviable")


def rust_outcomes(out: Path) -> list[tuple[str, str, str]]:
    """(file, kind, description) of each Rust mutant, from cargo-mutants' text lists."""
    found = []
    base = out / "rust" / "mutants.out"
    for kind in KINDS:
        path = base / f"{kind}.txt"
        if path.exists():
            for line in path.read_text().splitlines():
                if line.strip():
                    found.append((line.split(":", 1)[0], kind, line.strip()))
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


def equivalents(md: Path) -> set[str]:
    """Mutant descriptions listed as equivalent: the backticked text opening each list item."""
    if not md.exists():
        return set()
    return {m.group(1).strip() for m in re.finditer(r"^- `([^`]+)`", md.read_text(), re.M)}


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    out, md = Path(argv[0]), Path(argv[1])
    found = rust_outcomes(out) + python_outcomes(out)
    if not found:
        print(f"mutants: no results under {out} (run scripts/mutants first)", file=sys.stderr)
        return 1
    excused = equivalents(md)
    table: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    unexcused = []
    for file, kind, desc in found:
        if kind == "missed" and desc in excused:
            kind = "equivalent"
        elif kind in ("missed", "not run"):
            unexcused.append(desc)
        table[file][kind] += 1
    cols = ("caught", "missed", "equivalent", "timeout", "unviable", "not run")
    print(f"{'file':<45}" + "".join(f"{c:>11}" for c in cols))
    for file in sorted(table):
        print(f"{file:<45}" + "".join(f"{table[file][c]:>11}" for c in cols))
    for desc in unexcused:
        print(f"missed: {desc}")
    if unexcused:
        print(f"mutants: {len(unexcused)} missed and not listed as equivalent in {md}")
        return 1
    print("mutants: every mutant caught or listed as equivalent")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
