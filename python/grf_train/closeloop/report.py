"""Writing ``report.json`` and ``report.md``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from grf_train.atomic import write_text


def _clean(o: object) -> object:
    if isinstance(o, dict):
        return {str(k) if not isinstance(k, tuple) else "+".join(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if math.isfinite(v) else None
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    return o


def _atomic(path: Path, text: str) -> None:
    write_text(path, text)


def write(out: Path, report: dict) -> dict:
    """Write ``report.json`` and ``report.md`` into ``out``; return the JSON-clean report."""
    out.mkdir(parents=True, exist_ok=True)
    clean = _clean(report)
    _atomic(out / "report.json", json.dumps(clean, indent=2) + "\n")
    _atomic(out / "report.md", markdown(clean))
    return clean  # type: ignore[return-value]


def _f(v: object, nd: int = 3) -> str:
    return "-" if v is None else f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def table(report: dict) -> str:
    """The before/after table (markdown) of the estimators on the held-out part."""
    rows = ["| estimator (held-out) | RMSE before (N) | RMSE after (N) | R^2 before | R^2 after |",
            "| --- | --- | --- | --- | --- |"]
    label = "model, both views" if report.get("kind") == "joint" else "estimate (corrected)"
    rows.append(f"| {label} | {_f(report['rmse_before'])} | {_f(report['rmse_after'])} | "
                f"{_f(report['r2_before'])} | {_f(report['r2_after'])} |")
    for k, v in (report.get("estimators") or {}).items():
        rows.append(f"| {k.replace('_', ' ')} | {_f(v.get('rmse_before'))} | {_f(v.get('rmse_after'))} | "
                    f"{_f(v.get('r2_before'))} | {_f(v.get('r2_after'))} |")
    return "\n".join(rows)


def markdown(r: dict) -> str:
    """The human-readable report."""
    lines = ["# Close-the-loop report", ""]
    lines.append(f"Log kind: {r['kind']}; {r.get('samples')} samples ({_f(r.get('duration_s'), 1)} s). "
                 f"Robot: `{r.get('robot')}`. Fit part {r['split']['fit_s']} s, held-out {r['split']['heldout_s']} s.")
    lines += ["", f"**Decision:** {r['decision']}", ""]
    if r["effects"]:
        lines += ["| effect | parameter | uncertainty (1 sigma) | held-out gain (N) | views | confidence |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for e in r["effects"]:
            n = e["name"]
            eq = "; equivalent: " + ", ".join(f"{q['name']}={_f(q['params'][q['name']], 4)}" for q in e.get("equivalent", [])) if e.get("equivalent") else ""
            ps = ", ".join(f"{k}={_f(v, 5)}" for k, v in e["params"].items()) + f" {e.get('unit', '')}"
            us = ", ".join(f"{_f(v, 5)}" for v in e["uncertainty"].values())
            lines.append(f"| {n} | {ps} | {us} | "
                         f"{_f(e['heldout_gain'])} | {e.get('driven_by', '')} | {e.get('confidence', '')}{eq} |")
        lines.append("")
    if r.get("timing_alignment"):
        al = ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in r["timing_alignment"].items())
        lines += [f"Timing alignment (at the log's resolution, not an effect; in the after model): {al}.", ""]
    lines += ["## Before / after", "", table(r), ""]
    resim_logs = (r.get("resim") or {}).get("logs") or []
    if resim_logs:
        lines += ["Resimulated (the logged motion in the simulator, current and updated model; held-out part):", "",
                  "| log | view | samples | RMSE before | RMSE after | unit |", "| --- | --- | --- | --- | --- | --- |"]
        for lg in resim_logs:
            for vn, v in (lg.get("views") or {}).items():
                lines.append(f"| {lg['name']} | {vn} | {v['samples']} | {_f(v['rmse_before'])} | {_f(v['rmse_after'])} | "
                             f"{v.get('unit', '')} |")
        lines.append("")
    lines += ["## Unexplained", "", r["unexplained"], ""]
    if r.get("candidates"):
        lines += ["## Candidates (fit on the fit part, scored on the held-out part)", "",
                  "| candidate | parameters | held-out RMSE (N) | gain (N) | gain joint / momentum (rel.) | physical |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for c in sorted(r["candidates"], key=lambda c: c["heldout_rmse"] or 0):
            ps = ", ".join(f"{k}={_f(v, 4)}+-{_f(c['uncertainty'].get(k), 4)}" for k, v in c["params"].items())
            vg = c.get("view_gain_rel", {})
            vgs = " / ".join(_f(vg.get(k), 2) for k in ("joint", "momentum")) if vg else "-"
            lines.append(f"| {c['name']} | {ps} | {_f(c['heldout_rmse'])} | {_f(c['heldout_gain'])} | {vgs} | {c.get('physical', '')} |")
        lines.append("")
    if r.get("drift"):
        from grf_train.closeloop.drift import markdown as drift_markdown

        lines += drift_markdown(r["drift"])
    if r.get("plots"):
        lines += ["## Plots", ""] + [f"![{p}]({p})" for p in r["plots"]] + [""]
    if r.get("notes"):
        lines += ["## Notes", ""] + [f"- {n}" for n in r["notes"]] + [""]
    t = r.get("timing", {})
    lines.append("Timing: " + ", ".join(f"{k} {_f(v, 1)} s" for k, v in t.items()))
    return "\n".join(lines) + "\n"
