"""The benchmark's files, always rebuilt from ``cells/``: results.csv, results.json, summary.md.

Because they are a function of the cell files alone, an interrupted and resumed benchmark
writes byte-for-byte the same results.csv as an uninterrupted one.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.aggregate import COLUMNS, paired_over_seeds, summarise
from agents.benchmark.cells import CellResult, load_cell
from agents.benchmark.spec import BenchmarkSpec, CellKey, budget_label, budget_sort_key
from coopvln_env.io import atomic_write_text

COMPARISONS = (
    ("learned", "random"),
    ("learned", "entropy"),
    ("random", "entropy"),
    ("learned", "always"),
    ("learned", "none"),
    ("always", "always+shuffled"),
    ("always", "always+noise"),
    ("learned", "reinforce"),
    ("learned", "learned+plain"),
)
"""Policy pairs compared on the same episodes (and, but for reinforce/plain, the same weights)."""


def load_cells(root: Path, keys: Iterable[CellKey] | None = None) -> dict[CellKey, CellResult]:
    """The cells of ``keys`` (default: every cell file under ``root/cells``)."""
    if keys is None:
        paths = sorted((root / "cells").glob("*.npz"))
    else:
        paths = [root / "cells" / k.file_name for k in keys]
    out = {}
    for p in paths:
        if p.exists():
            c = load_cell(p)
            out[c.key] = c
    return out


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def rows_to_csv(rows: Iterable[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_fmt(r.get(c)) for c in COLUMNS])
    return buf.getvalue()


def comparisons(rows: list[dict[str, Any]], cells: Mapping[CellKey, CellResult]) -> list[dict[str, Any]]:
    """Paired policy comparisons per protocol x split x budget (seeds paired, episodes paired)."""
    out = []
    groups = sorted({(r["protocol"], r["split"], r["budget"]) for r in rows})
    have = {(r["protocol"], r["split"], r["budget"], r["policy"]) for r in rows}
    for pr, sp, b in groups:
        for a, c in COMPARISONS:
            if (pr, sp, b, a) not in have or (pr, sp, b, c) not in have:
                continue
            base = {"protocol": pr, "split": sp, "budget": b}
            entry = {"protocol": pr, "split": sp, "budget": b, "a": a, "b": c}
            entry["SR_agent_0"] = paired_over_seeds(
                rows,
                "SR",
                {**base, "policy": a, "agent": "agent_0"},
                {**base, "policy": c, "agent": "agent_0"},
            )
            entry["sum_delta"] = paired_over_seeds(
                rows,
                "sum_delta",
                {**base, "policy": a, "agent": "team"},
                {**base, "policy": c, "agent": "team"},
            )
            entry["episodes_agent_0"] = _pooled_mcnemar(cells, pr, sp, b, a, c)
            out.append(entry)
    return out


def _pooled_mcnemar(cells, protocol, split, budget_lab, a, b) -> dict[str, Any]:
    """agent_0's discordant episodes (a succeeds, b fails and the reverse) summed over seeds."""
    from agents.analysis import discordant_pairs

    better = worse = 0
    for k, cell in cells.items():
        if (k.protocol, k.split, budget_label(k.budget), k.policy) != (protocol, split, budget_lab, a):
            continue
        other = cells.get(CellKey(k.protocol, k.split, b, k.budget, k.seed))
        if other is None or not cell.meta.get("per_episode") or not other.meta.get("per_episode"):
            continue
        try:
            d = discordant_pairs(cell.meta, other.meta, agent="agent_0")
        except KeyError:
            continue
        better, worse = better + d["gained"], worse + d["lost"]
    return {"better": better, "worse": worse, "p": mcnemar_exact(better, worse), "test": "exact McNemar"}


def mcnemar_exact(better: int, worse: int) -> float:
    """Two-sided exact McNemar p of discordant counts pooled over seeds (binomial test at 1/2)."""
    from scipy import stats as sps

    n = better + worse
    return 1.0 if n == 0 else float(sps.binomtest(better, n, 0.5).pvalue)


def _pm(ci: Mapping[str, float] | None, digits: int = 3) -> str:
    if not ci or not math.isfinite(ci.get("mean", float("nan"))):
        return "-"
    h = ci.get("half_width", float("nan"))
    return f"{ci['mean']:.{digits}f} ± {h:.{digits}f}" if math.isfinite(h) else f"{ci['mean']:.{digits}f}"


def summary_markdown(summary: list[dict[str, Any]], comps: list[dict[str, Any]]) -> str:
    """Tables of mean ± 95% t-CI over seeds per cell, then the paired comparisons."""
    lines = [
        "# Benchmark summary",
        "",
        "Mean ± 95% t-interval half-width over seeds (n in the last column).",
        "",
    ]
    groups = sorted({(s["protocol"], s["split"]) for s in summary})
    for pr, sp in groups:
        lines += [f"## {sp} ({pr})", ""]
        lines.append(
            "| policy | B | SR a0 | SPL a0 | nDTW a0 | msg/ep a0 | firing rate | early 0-2 | ΣΔ | n |"
        )
        lines.append("|---|---|---|---|---|---|---|---|---|---|")
        sel = [s for s in summary if (s["protocol"], s["split"]) == (pr, sp)]
        by = {(s["policy"], s["budget"], s["agent"]): s for s in sel}
        for pol, b in sorted({(s["policy"], s["budget"]) for s in sel}, key=_pol_order):
            a0, team = by.get((pol, b, "agent_0"), {}), by.get((pol, b, "team"), {})
            lines.append(
                f"| {pol} | {b} | {_pm(a0.get('SR'))} | {_pm(a0.get('SPL'))} | {_pm(a0.get('nDTW'))} | "
                f"{_pm(a0.get('messages_per_episode'), 2)} | {_pm(team.get('firing_rate'))} | "
                f"{_pm(team.get('share_steps_0_2'))} | {_pm(team.get('sum_delta'))} | {len(a0.get('seeds', []))} |"
            )
        lines.append("")
    lines += ["## Paired comparisons", ""]
    lines.append(
        "Differences a − b: SR of agent_0 and ΣΔ, paired by seed (mean ± 95% t-CI, paired t-test "
        "`scipy.stats.ttest_rel`), and agent_0's discordant episodes pooled over seeds (exact McNemar)."
    )
    lines += [
        "",
        "| split | protocol | B | a − b | ΔSR a0 | p | ΔΣΔ | p | a-only / b-only successes | McNemar p |",
    ]
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for c in comps:
        sr, sd, ep = c["SR_agent_0"], c["sum_delta"], c["episodes_agent_0"]
        lines.append(
            f"| {c['split']} | {c['protocol']} | {c['budget']} | {c['a']} − {c['b']} | {_pm(sr['diff'])} | "
            f"{_p(sr['p'])} | {_pm(sd['diff'])} | {_p(sd['p'])} | {ep['better']} / {ep['worse']} | {_p(ep['p'])} |"
        )
    return "\n".join(lines) + "\n"


def _p(p: float) -> str:
    return "-" if p is None or not math.isfinite(p) else f"{p:.3g}"


def _pol_order(pb: tuple[str, str]) -> tuple:
    b = None if pb[1] == "none" else int(pb[1])
    return (pb[0], budget_sort_key(b))


def write_outputs(root: Path, spec: BenchmarkSpec, world_name: str) -> dict[str, Any]:
    """Rebuild results.csv, results.json and summary.md from every cell in ``root/cells``.

    Every cell file of the directory counts (a grid that grew keeps its old cells; the
    closed- and open-loop grids of ``reproduce`` share one directory).
    """
    from agents.benchmark.aggregate import build_rows

    cells = load_cells(root)
    rows = build_rows(world_name, cells)
    summary = summarise(rows)
    comps = comparisons(rows, cells)
    atomic_write_text(root / "results.csv", rows_to_csv(rows))
    payload = {"world": world_name, "rows": rows, "summary": summary, "comparisons": comps}
    atomic_write_text(
        root / "results.json", json.dumps(_clean(payload), indent=1, default=_default, allow_nan=False)
    )
    atomic_write_text(root / "summary.md", summary_markdown(summary, comps))
    return {"cells": cells, "rows": rows, "summary": summary, "comparisons": comps}


def _clean(o: Any) -> Any:
    """NaN and infinities as null: results.json is strict JSON."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)
