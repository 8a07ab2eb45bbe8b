"""The paper's figures (grf_train.paper) against ../shared/paper/README.md, the paper-table
renderers on small fake results, and ``--only``'s in-place regeneration of marked sections."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from grf_train import paper
from grf_train.results import sections
from grf_train.results.paper_tables import (
    spearman,
    table4_section,
    table5_section,
    table6_section,
    trends,
)

README = Path(__file__).resolve().parents[2].parent / "shared" / "paper" / "README.md"


def _readme() -> str:
    if not README.is_file():
        pytest.skip(f"{README} not present")
    return README.read_text()


def _table(text: str, heading: str) -> list[list[str]]:
    """The cells of the first markdown table after the line starting with ``heading``."""
    lines = text.splitlines()
    start = next(k for k, ln in enumerate(lines) if ln.startswith(heading))
    rows, seen = [], False
    for ln in lines[start + 1:]:
        if ln.startswith("|"):
            seen = True
            cells = [c.strip().strip("*").strip() for c in ln.strip().strip("|").split("|")]
            if not set("".join(cells)) <= set("- "):
                rows.append(cells)
        elif seen:
            break
    return rows[1:]  # without the header row


def test_table4_matches_the_paper_readme_cell_by_cell() -> None:
    rows = _table(_readme(), "## Table 4")
    assert len(rows) == len(paper.TABLE4) == 18
    for cells, r in zip(rows, paper.TABLE4, strict=True):
        model, act, layers, nodes, rmse, time_us = cells
        assert (int(model), act, int(layers), int(nodes)) == (r.model, r.activation, r.layers,
                                                              r.nodes)
        assert float(rmse.split()[0]) == r.rmse
        assert ("failed" in rmse) == r.failed
        assert (None if time_us == "-" else float(time_us)) == r.time_us
    assert paper.table4_cell("swish", 9, 32).model == paper.CHOSEN_MODEL == 15


def test_table5_and_table6_match_the_paper_readme() -> None:
    text = _readme()
    rows = _table(text, "- Table 5")
    assert len(rows) == 5
    header = re.search(r"\| interval \| (.*) \|", text).group(1)
    counts = [int(c) for c in header.split(" | ")]
    assert tuple(counts) == paper.TABLE5_COUNTS
    got = {}
    for cells in rows:
        interval = int(cells[0].split()[0])
        for count, v in zip(counts, cells[1:], strict=True):
            got[(interval, count)] = float(v)
    assert got == paper.TABLE5
    assert tuple(sorted({i for i, _ in got})) == paper.TABLE5_INTERVALS
    assert [c for c, _ in paper.table5_best(2)] == [(10, 50), (20, 20)]
    t6 = {c[0]: (float(c[1]), float(c[2].split()[0])) for c in _table(text, "## Table 6")}
    assert t6["two-stage MLP"] == paper.TABLE6["two_stage"]
    smo = next(v for k, v in t6.items() if k.startswith("sliding-mode"))
    assert smo == paper.TABLE6["smo"]


def test_protocol_facts_match_the_paper_readme() -> None:
    text = _readme()
    assert f"{paper.SAMPLES:,} samples" in text
    assert f"{100 - 100 * paper.VALID_FRACTION:.0f} % training, " \
           f"{100 * paper.VALID_FRACTION:.0f} % validation" in text
    a = paper.ALGORITHM1
    assert f"batch {a.batch}, checkpoint {a.checkpoint:g}" in text
    assert f"checkpoint x {a.checkpoint_factor:g} and batch x {a.batch_factor}" in text
    assert f"{a.epochs} epochs" in text
    assert f"RMSE {paper.NAIVE_SIM2REAL_RMSE} N" in text
    assert f"below {paper.CUBIC_RMSE_BOUND:g} N" in text


def _t4_rows(scale: float, fail27: bool = True) -> list[dict]:
    """Fake sweep rows: the paper's RMSE times ``scale`` (its own pattern)."""
    out = []
    for r in paper.TABLE4:
        rmse = r.rmse * scale if not (fail27 and r.failed) else 3.9
        out.append({"activation": r.activation, "layers": str(r.layers), "nodes": str(r.nodes),
                    "rmse_n": str(rmse), "rmse_collector_n": str(rmse / 2),
                    "time_us": "0.25", "epochs": "6"})
    return out


def test_table4_section_sets_the_paper_beside_ours_and_checks_the_trends() -> None:
    md = table4_section(_t4_rows(5.0), _t4_rows(1000.0), "caption here")
    assert "caption here" in md
    assert "| **15** | swish | 9 | 32 | 0.00004 | 0.0002 | 5x | 0.04 | 0.02 | 661 | 0.25 |" in md
    assert "| 8 | softsign | 27 | 16 | 7.5123 (failed) | 3.9 |" in md
    assert "0.0024" in md
    # the paper's own pattern scaled: every trend holds as often as in the paper
    assert "within 10x" in md and "less often: none" in md
    summary = [ln for ln in md.splitlines() if ln.startswith("- ")]
    assert len(summary) == 3
    # off by more than 10x: named
    far = table4_section(_t4_rows(50.0), None, "c")
    assert "not within 10x" in far and "18 of 18 cells more than 10x" not in far
    assert "models 1, 2" in far


def test_trends_count_what_the_figures_say() -> None:
    cells = {(r.activation, r.layers, r.nodes): r.rmse for r in paper.TABLE4}
    t = trends(cells)
    assert t["softsign27_fails"] == (2, 3)
    assert t["swish_under_softsign"][1] == 9 and t["depth_best_at_nine"][1] == 6
    flipped = {k: (1.0 if k[0] == "swish" else 0.5) for k in cells}
    assert trends(flipped)["swish_under_softsign"] == (0, 9)


def test_table5_section_finds_the_best_cells_and_the_pattern() -> None:
    ran = [{"interval_ms": str(i), "count": str(c), "mse": str(m * 1.1)}
           for (i, c), m in paper.TABLE5.items()]
    con = [{"interval_ms": str(i), "count": str(c), "mse": str(3.0 - m)}
           for (i, c), m in paper.TABLE5.items()]
    md = table5_section(ran, con, "cap")
    assert "| 20 | 20 | **0.9949** | 1.094 | 2.005 |" in md
    assert "| 10 | 50 | **0.9923** |" in md and "| 1 | 5 | 2.1057 |" in md
    assert "Random split: best cell 50 x 10 ms, MSE 1.09 N^2 (1.10x the paper's chosen 20 x 20 ms, 0.9949)" in md
    assert "random split +1.00, contiguous split -1.00; the random split follows" in md
    assert "Contiguous split: not run." in table5_section(ran, None, "cap")
    assert spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)


def test_table6_section_computes_the_ratio_and_the_verdict() -> None:
    scores = {"two_stage": {"rmse": 0.5, "r2": 0.95, "n": 1000,
                            "stance": {"rmse": 0.25, "r2": 0.99, "n": 900}},
              "smo": {"rmse": 2.0, "r2": 0.2, "n": 1000},
              "momentum": {"rmse": 1.0, "r2": 0.8, "n": 1000},
              "stage1": {"rmse": 3.0, "r2": -0.5, "n": 1000},
              "closeloop": {"rmse": 0.8, "r2": 0.9, "n": 1000}}
    md = table6_section(scores, "cap")
    # without the SMO's settled-stance figure, the all-rows ratio alone; with it, both
    assert "ratio 4 on all rows, against the paper's 8.6625 / 1.2094 = 7.16" in md
    assert "ratio 4 on all rows, 12 in settled stance" in table6_section(
        dict(scores, smo={"rmse": 2.0, "r2": 0.2, "n": 1000,
                          "stance": {"rmse": 3.0, "r2": 0.1, "n": 900}}), "cap")
    assert ("| two-stage MLP (stage 1 + bridge) | 1.2094 | 0.8791 | 0.5 | 0.9500 | 1000 | "
            "0.25 | 0.9900 | 900 |") in md
    assert "| sliding-mode observer | 8.6625 |" in md
    assert "better than the SMO and the momentum observer" in md
    assert "close-the-loop's updated robot, without a bridge: 0.8 N" in md
    worse = dict(scores, two_stage={"rmse": 5.0, "r2": 0.0, "n": 10})
    assert "better than neither observer" in table6_section(worse, "cap")


DOC = ("# Results\n\nintro\n\n## Sim2Real bridge on the real data\n\nbridge text\n\n"
       "## Table 5: bridge inputs\n\nold table 5\n\n## Table 4: stage-1 architectures\n\n"
       "old table 4\n")


def test_replace_section_leaves_every_other_byte() -> None:
    once = sections.replace_section(DOC, "table5", "## Table 5 new\n\nbody A\n")
    assert once.startswith(DOC[:DOC.index("## Table 5")])
    assert once.endswith("## Table 4: stage-1 architectures\n\nold table 4\n")
    assert "old table 5" not in once and sections.begin("table5") in once
    twice = sections.replace_section(once, "table5", "## Table 5 new\n\nbody B\n")
    assert twice == once.replace("body A", "body B")
    # a section with no place yet goes at the end; the rest stays
    t6 = sections.replace_section(twice, "table6", "## Table 6\n\nsix\n")
    assert t6.startswith(twice) and t6.rstrip().endswith(sections.end("table6"))
    again = sections.replace_section(t6, "table6", "## Table 6\n\nSIX\n")
    assert again == t6.replace("six", "SIX")
    broken = sections.begin("table4") + "\nno end\n"
    with pytest.raises(ValueError, match="closing marker"):
        sections.replace_section(broken, "table4", "x")


def test_carry_kept_brings_back_the_hand_kept_blocks_a_regeneration_lacks() -> None:
    kept = ("<!-- kept:speed-ab (measured by hand) -->\n## Speed, two builds\n\n| a | b |\n"
            "<!-- /kept:speed-ab -->\n")
    old = DOC + "\n" + kept
    assert sections.kept_blocks(old) == {"speed-ab": kept}
    # the regenerated text lacks the block: it comes back once, at the end, byte for byte
    new = sections.carry_kept(old, "## Stage 1\n\nregenerated\n")
    assert new == "## Stage 1\n\nregenerated\n\n" + kept
    assert sections.carry_kept(old, new) == new
    # a block the regenerated text has itself stays as the new text has it
    fresh = kept.replace("| a | b |", "| c | d |")
    assert sections.carry_kept(old, fresh) == fresh
    # text without blocks is left alone
    assert sections.carry_kept(DOC, "x\n") == "x\n"


def test_only_rewrites_the_named_sections_in_place(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import grf_train.results as results

    doc = tmp_path / "results.md"
    start = sections.replace_section(DOC, "table4", "## Table 4 x\n\nfour 1\n")
    doc.write_text(start)
    calls = []

    def fake(args: object, work: Path, names: tuple[str, ...]) -> dict[str, str]:
        calls.append(names)
        return {n: f"## {n}\n\nnew {n}\n" for n in names}

    monkeypatch.setattr(results, "paper_sections", fake)
    assert results.main(["--only", "table5,table4", "--doc", str(doc), "--work",
                         str(tmp_path / "w")]) == 0
    assert calls == [("table5",), ("table4",)]  # cheapest first, one at a time
    text = doc.read_text()
    assert "new table5" in text and "new table4" in text and "four 1" not in text
    # outside the two sections, byte for byte as it was
    head = start[:start.index("## Table 5")]
    assert text.startswith(head)
    assert text.index("new table5") < text.index("new table4")
    with pytest.raises(SystemExit):
        results.main(["--only", "table9", "--doc", str(doc)])
    with pytest.raises(SystemExit, match="does not exist"):
        results.main(["--only", "table6", "--doc", str(tmp_path / "none.md"), "--work",
                      str(tmp_path / "w")])
