"""The paper's Tables 4, 5 and 6 beside ours: one markdown section per table, each with a
three-line summary computed from the figures (what reproduces, what does not).

The paper's figures come from :mod:`grf_train.paper`; ours are the rows the sweeps write
(``sweep table4`` / ``sweep table5`` CSV rows, numbers parsed) and the Table 6 stand-in step's
scores (:mod:`grf_train.results.table6`).
"""

from __future__ import annotations

import math

import numpy as np

from grf_train import paper

#: A Table 4 cell whose RMSE is this many times the median of its table "failed" (stayed near
#: the constant predictor), for the paper's figures and ours alike.
FAILED_FACTOR = 10.0
#: Ratio beyond which a cell of ours is called far from the paper's on the same protocol.
FAR_FACTOR = 10.0


def _num(v: object) -> float:
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return float("nan")


def _fmt(v: float, spec: str = ".4g") -> str:
    return "-" if not math.isfinite(v) else format(v, spec)


def _times(v: float) -> str:
    """A ratio as ``5x``, ``0.711x`` or ``1,200x`` (NaN: ``-``)."""
    if not math.isfinite(v):
        return "-"
    return f"{v:,.0f}x" if v >= 100 else f"{v:.3g}x"


def _ptext(v: float) -> str:
    return paper.printed(v) if math.isfinite(v) else "-"


def _by_cell(rows: list[dict] | None, key: str = "rmse_n") -> dict[tuple[str, int, int], float]:
    return {(r["activation"], int(r["layers"]), int(r["nodes"])): _num(r.get(key))
            for r in rows or []}


def trends(rmse: dict[tuple[str, int, int], float]) -> dict[str, tuple[int, int]]:
    """The paper's three readings of Table 4 checked on one set of RMSEs (by (activation,
    layers, nodes)): (cases that hold, cases checked) for ``swish_under_softsign`` (per
    layers x nodes), ``depth_best_at_nine`` (per activation x nodes: 9 layers the lowest of
    3/9/27) and ``softsign27_fails`` (the 27-layer softsign cells above ``FAILED_FACTOR`` x the
    table's median)."""
    vals = [v for v in rmse.values() if math.isfinite(v)]
    med = float(np.median(vals)) if vals else float("nan")
    sw = [(rmse[("swish", lay, n)] < rmse[("softsign", lay, n)])
          for lay in (3, 9, 27) for n in (8, 16, 32)
          if ("swish", lay, n) in rmse and ("softsign", lay, n) in rmse]
    depth = []
    for act in ("swish", "softsign"):
        for n in (8, 16, 32):
            cells = [rmse.get((act, lay, n), float("nan")) for lay in (3, 9, 27)]
            if all(math.isfinite(c) for c in cells):
                depth.append(cells[1] == min(cells))
    fails = [rmse[("softsign", 27, n)] > FAILED_FACTOR * med for n in (8, 16, 32)
             if ("softsign", 27, n) in rmse and math.isfinite(rmse[("softsign", 27, n)])]
    return {"swish_under_softsign": (sum(sw), len(sw)),
            "depth_best_at_nine": (sum(depth), len(depth)),
            "softsign27_fails": (sum(fails), len(fails))}


TREND_LABELS = {"swish_under_softsign": "swish under softsign (per layers x nodes)",
                "depth_best_at_nine": "depth best at nine (per activation x nodes)",
                "softsign27_fails": "27-layer softsign failing"}


def table4_section(paper_rows: list[dict] | None, runs_rows: list[dict] | None,
                   caption: str, long_row: dict | None = None, long_text: str = "") -> str:
    """Markdown: Table 4 with the paper's RMSE and time beside ours on the paper's protocol
    (``paper_rows``: collector rows, random 10 % row split) and on held-out runs
    (``runs_rows``: all rows, and their collector rows), our time per estimate, the trend
    checks and a three-line summary. ``caption`` says how ours were trained; ``long_row`` is
    the chosen model trained alone for longer on the paper's protocol (a sweep row) and
    ``long_text`` its markdown (:mod:`grf_train.results.model15`), set after the table."""
    ours_p = _by_cell(paper_rows)
    ours_r = _by_cell(runs_rows)
    ours_rc = _by_cell(runs_rows, "rmse_collector_n")
    times = _by_cell(paper_rows or runs_rows, "time_us")
    epochs = {(r["activation"], int(r["layers"]), int(r["nodes"])): r.get("epochs", "")
              for r in (paper_rows or runs_rows or [])}
    out = ["## Table 4: stage-1 architectures, the paper beside ours", "",
           caption, "",
           "| model | activation | layers | nodes | paper RMSE (N) | ours, collector rows, "
           "random 10 % (N) | ours / paper | ours, held-out runs, all rows (N) | ours, "
           "held-out runs, collector rows (N) | paper time (us) | our time (us) | epochs |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    far = []
    for r in paper.TABLE4:
        cell = (r.activation, r.layers, r.nodes)
        p = ours_p.get(cell, float("nan"))
        ratio = p / r.rmse if math.isfinite(p) else float("nan")
        if math.isfinite(ratio) and not 1 / FAR_FACTOR <= ratio <= FAR_FACTOR:
            far.append((r.model, ratio))
        mark = f"**{r.model}**" if r.model == paper.CHOSEN_MODEL else str(r.model)
        out.append(f"| {mark} | {r.activation} | {r.layers} | {r.nodes} | {r.rmse_text} | "
                   f"{_fmt(p)} | {_times(ratio)} | "
                   f"{_fmt(ours_r.get(cell, float('nan')))} | "
                   f"{_fmt(ours_rc.get(cell, float('nan')))} | "
                   f"{'-' if r.time_us is None else paper.printed(r.time_us)} | "
                   f"{_fmt(times.get(cell, float('nan')), '.3g')} | {epochs.get(cell, '-')} |")
    theirs = trends({(r.activation, r.layers, r.nodes): r.rmse for r in paper.TABLE4})
    mine = trends(ours_p or ours_r)
    which = "paper protocol" if ours_p else "held-out runs"
    out += ["", f"| the paper's reading | paper | ours ({which}) |", "|---|---|---|"]
    for k, label in TREND_LABELS.items():
        out.append(f"| {label} | {theirs[k][0]} of {theirs[k][1]} | "
                   f"{mine[k][0]} of {mine[k][1]} |")
    done = [int(_num(e)) for e in epochs.values() if math.isfinite(_num(e))]
    if long_text:
        out += ["", long_text.rstrip("\n")]
    long_rmse = _num(long_row.get("rmse_n")) if long_row else float("nan")
    out += ["", *table4_summary(ours_p, ours_r, times, theirs, mine, far,
                                max(done) if done else None, long_rmse), ""]
    return "\n".join(out) + "\n"


def table4_summary(ours_p: dict, ours_r: dict, times: dict, theirs: dict, mine: dict,
                   far: list[tuple[int, float]], epochs: int | None = None,
                   long_rmse: float = float("nan")) -> list[str]:
    """The three summary lines of Table 4 (markdown list items); ``long_rmse`` (N) is the
    chosen model trained alone for longer on the paper's protocol (NaN: not run)."""
    chosen = next(r for r in paper.TABLE4 if r.model == paper.CHOSEN_MODEL)
    cell = (chosen.activation, chosen.layers, chosen.nodes)
    p, a = ours_p.get(cell, float("nan")), ours_r.get(cell, float("nan"))
    if math.isfinite(long_rmse):
        ratio = long_rmse / chosen.rmse
        verdict = "within" if ratio <= FAR_FACTOR else "not within"
        line1 = (f"- Model {chosen.model} on the paper's protocol, trained alone for longer: "
                 f"{long_rmse:.3g} N against the paper's {paper.printed(chosen.rmse)} N "
                 f"({_times(ratio)}, {verdict} 10x); in the sweep's budget {_fmt(p, '.3g')} N, "
                 f"on all rows of held-out runs {_fmt(a, '.3g')} N.")
    elif math.isfinite(p):
        ratio = p / chosen.rmse
        verdict = "within" if ratio <= FAR_FACTOR else "not within"
        line1 = (f"- Model {chosen.model} on the paper's protocol: {p:.3g} N against the "
                 f"paper's {paper.printed(chosen.rmse)} N ({_times(ratio)}, {verdict} 10x); on all rows of "
                 f"held-out runs {_fmt(a, '.3g')} N.")
    else:
        line1 = (f"- Model {chosen.model}: not run on the paper's protocol; on all rows of "
                 f"held-out runs {_fmt(a, '.3g')} N against the paper's "
                 f"{paper.printed(chosen.rmse)} N.")
    held = [TREND_LABELS[k] for k in TREND_LABELS
            if mine[k][1] and mine[k][0] * theirs[k][1] >= theirs[k][0] * mine[k][1]]
    missed = [TREND_LABELS[k] for k in TREND_LABELS if TREND_LABELS[k] not in held]
    line2 = ("- Trends as often as in the paper: " + (", ".join(held) or "none")
             + "; less often: " + (", ".join(missed) or "none") + ".")
    t = [v / r.time_us for r in paper.TABLE4 if r.time_us
         for v in [times.get((r.activation, r.layers, r.nodes), float("nan"))]
         if math.isfinite(v)]
    speed = (f" One estimate takes 1/{1 / np.median(t):,.0f} of the paper's time (median over "
             f"{len(t)} models; grf-infer here against their libtorch)." if t else "")
    ours = f"at most {epochs} epochs" if epochs else "the caption's budget"
    why = (f": a training budget ({ours} here) against the paper's "
           f"{paper.ALGORITHM1.epochs} epochs of Algorithm 1 on {paper.SAMPLES:,} samples"
           + ("; the far 27-layer cells are plain deep stacks that do not start to learn "
              "within it" if any(paper.TABLE4[m - 1].layers == 27 for m, _ in far) else "")
           if far else "")
    line3 = (f"- {len(far)} of {len(paper.TABLE4)} cells more than 10x from the paper's "
             "figure on its protocol" + (" (models " + ", ".join(str(m) for m, _ in far) + ")"
                                         if far else "") + why + "." + speed)
    return [line1, line2, line3]


def _by_window(rows: list[dict] | None) -> dict[tuple[int, int], float]:
    return {(int(r["interval_ms"]), int(r["count"])): _num(r.get("mse")) for r in rows or []}


def _ranks(v: np.ndarray) -> np.ndarray:
    order = np.argsort(v, kind="stable")
    r = np.empty(len(v))
    r[order] = np.arange(len(v))
    return r


def spearman(a: list[float], b: list[float]) -> float:
    """Spearman rank correlation of two equal-length lists (NaN with fewer than 3 pairs)."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return float("nan")
    return float(np.corrcoef(_ranks(x[ok]), _ranks(y[ok]))[0, 1])


def table5_section(random_rows: list[dict] | None, contiguous_rows: list[dict] | None,
                   caption: str) -> str:
    """Markdown: Table 5's 20 cells with the paper's MSE beside ours on a random row split and
    on the contiguous split, and a three-line summary."""
    ran, con = _by_window(random_rows), _by_window(contiguous_rows)
    out = ["## Table 5: bridge input windows, the paper beside ours", "", caption, "",
           "| interval (ms) | count | paper MSE (N^2) | ours, random 10 % (N^2) | ours, "
           "contiguous (N^2) |", "|---|---|---|---|---|"]
    best = {c for c, _ in paper.table5_best(2)}
    for (interval, count), mse in paper.TABLE5.items():
        p = paper.printed(mse)
        mark = f"**{p}**" if (interval, count) in best else p
        out.append(f"| {interval} | {count} | {mark} | "
                   f"{_fmt(ran.get((interval, count), float('nan')))} | "
                   f"{_fmt(con.get((interval, count), float('nan')))} |")
    out += ["", *table5_summary(ran, con), ""]
    return "\n".join(out) + "\n"


def table5_summary(ran: dict, con: dict) -> list[str]:
    """The three summary lines of Table 5."""
    cells = list(paper.TABLE5)
    theirs = [paper.TABLE5[c] for c in cells]
    lines = []
    rho = {}
    for name, ours in (("random split", ran), ("contiguous split", con)):
        vals = [ours.get(c, float("nan")) for c in cells]
        rho[name] = spearman(theirs, vals)
        if not any(math.isfinite(v) for v in vals):
            lines.append(f"- {name.capitalize()}: not run.")
            continue
        k = int(np.nanargmin(vals))
        (bi, bc), bv = cells[k], vals[k]
        at = ", ".join(f"{c[1]} x {c[0]} ms {ours.get(c, float('nan')):.3g} "
                       f"(paper {paper.printed(m)})"
                       for c, m in paper.table5_best(2))
        chosen = paper.TABLE5[paper.TABLE5_CHOSEN]
        lines.append(f"- {name.capitalize()}: best cell {bc} x {bi} ms, MSE {bv:.3g} N^2 "
                     f"({bv / chosen:.2f}x the paper's chosen {paper.TABLE5_CHOSEN[1]} x "
                     f"{paper.TABLE5_CHOSEN[0]} ms, {paper.printed(chosen)}); at the paper's "
                     f"two best cells {at}.")
    ok = {k: v for k, v in rho.items() if math.isfinite(v)}
    if ok:
        top = max(ok, key=lambda k: ok[k])
        lines.append("- Pattern (Spearman rank correlation of the 20 cells with the paper's): "
                     + ", ".join(f"{k} {v:+.2f}" for k, v in ok.items())
                     + f"; the {top} follows the paper's pattern "
                     + ("more closely." if len(ok) > 1 else "alone (the other split not run)."))
    else:
        lines.append("- Pattern: no split run.")
    return lines


#: Table 6 rows: key in the stand-in step's scores, label, the paper's key in paper.TABLE6.
TABLE6_ROWS = (("two_stage", "two-stage MLP (stage 1 + bridge)", "two_stage"),
               ("smo", "sliding-mode observer", "smo"),
               ("momentum", "momentum observer", None),
               ("stage1", "naive stage 1 (nominal simulator)", None),
               ("closeloop", "stage 1 on close-the-loop's updated robot", None))


def table6_section(scores: dict[str, dict] | None, caption: str) -> str:
    """Markdown: Table 6 on the stand-in robot (``scores``: estimator -> {rmse, r2, n}) beside
    the paper's, the SMO / two-stage ratio against the paper's, and a three-line summary."""
    scores = scores or {}
    out = ["## Table 6: estimators on a stand-in physical robot, the paper beside ours", "",
           caption, "",
           "| estimator | paper RMSE (N) | paper R^2 | ours RMSE (N) | ours R^2 | rows | ours "
           "RMSE, settled stance (N) | ours R^2, settled stance | rows |",
           "|---|---|---|---|---|---|---|---|---|"]
    for key, label, pkey in TABLE6_ROWS:
        prm, pr2 = paper.TABLE6[pkey] if pkey else (float("nan"), float("nan"))
        if key == "stage1":
            prm = paper.NAIVE_SIM2REAL_RMSE
        s = scores.get(key, {})
        st = s.get("stance") or {}
        out.append(f"| {label} | {_ptext(prm)} | {_ptext(pr2)} | "
                   f"{_fmt(_num(s.get('rmse')))} | {_fmt(_num(s.get('r2')), '.4f')} | "
                   f"{s.get('n', '-')} | {_fmt(_num(st.get('rmse')))} | "
                   f"{_fmt(_num(st.get('r2')), '.4f')} | {st.get('n', '-')} |")
    out += ["", *table6_summary(scores), ""]
    return "\n".join(out) + "\n"


def table6_summary(scores: dict[str, dict]) -> list[str]:
    """The three summary lines of Table 6."""
    def rmse(k: str) -> float:
        return _num(scores.get(k, {}).get("rmse"))

    ts, smo, mom, naive, cl = (rmse(k) for k in ("two_stage", "smo", "momentum", "stage1",
                                                  "closeloop"))
    ratio = smo / ts if ts > 0 else float("nan")
    if not math.isfinite(ts):
        return ["- Not run."]
    better = [n for n, v in (("the SMO", smo), ("the momentum observer", mom))
              if math.isfinite(v) and ts < v]
    st = {k: _num((scores.get(k, {}).get("stance") or {}).get("rmse"))
          for k in ("two_stage", "smo")}
    st_ratio = st["smo"] / st["two_stage"] if st["two_stage"] > 0 else float("nan")
    in_stance = (f", {st_ratio:.3g} in settled stance" if math.isfinite(st_ratio) else "")
    lines = [f"- SMO / two-stage RMSE ratio {_fmt(ratio, '.3g')} on all rows{in_stance}, "
             f"against the paper's {_ptext(paper.TABLE6['smo'][0])} / "
             f"{_ptext(paper.TABLE6['two_stage'][0])} = {paper.TABLE6_RATIO:.3g}.",
             "- The two-stage estimate is better than "
             + (" and ".join(better) or "neither observer")
             + (f" (two-stage {ts:.3g} N, SMO {_fmt(smo, '.3g')} N, momentum "
                f"{_fmt(mom, '.3g')} N)."),
             f"- The bridge takes naive stage 1 from {_fmt(naive, '.3g')} N to {ts:.3g} N "
             f"(paper: {_ptext(paper.NAIVE_SIM2REAL_RMSE)} to "
             f"{_ptext(paper.TABLE6['two_stage'][0])} N); stage 1 on close-the-loop's updated "
             f"robot, without a bridge: {_fmt(cl, '.3g')} N."]
    return lines
