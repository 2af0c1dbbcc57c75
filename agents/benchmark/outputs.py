"""The benchmark's files, always rebuilt from ``cells/``: results.csv, results.json, summary.md,
results_marl_eval.json.

Because they are a function of the cell files alone, an interrupted and resumed benchmark
writes byte-for-byte the same results.csv as an uninterrupted one.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from agents.benchmark.aggregate import COLUMNS, paired_over_seeds, summarise
from agents.benchmark.cells import CellResult, load_cell
from agents.benchmark.spec import BenchmarkSpec, CellKey, budget_label, budget_sort_key, settings_record
from coopvln_env.errors import RunDirectoryError
from coopvln_env.io import atomic_write_text, json_default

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


def load_cells(
    root: Path, keys: Iterable[CellKey] | None = None, settings: dict[str, Any] | None = None
) -> dict[CellKey, CellResult]:
    """The cells of ``keys`` (default: every cell file under ``root/cells``).

    Every file is keyed by its name and its content (:func:`agents.benchmark.cells.load_cell`):
    one holding another cell's content is an error, never a row silently dropped or counted
    twice. With ``settings`` (:func:`agents.benchmark.spec.settings_record`) each cell must have
    been computed with them.

    Raises:
        RunDirectoryError: ``cells`` is not a directory, or a cell file is unreadable, holds
            another cell, or records other settings (each message says how to proceed).
    """
    cells_dir = root / "cells"
    if os.path.lexists(cells_dir) and not cells_dir.is_dir():
        raise RunDirectoryError(f"{cells_dir} is not a directory; remove it to recompute the cells")
    if keys is None:
        paths = sorted(cells_dir.glob("*.npz")) if cells_dir.is_dir() else []
    else:
        paths = [cells_dir / k.file_name for k in keys]
    out = {}
    for p in paths:
        if os.path.lexists(p):
            c = load_cell(p, settings)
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
            entry["SR_agent_0"]["probability_of_improvement"] = _poi(rows, base, a, c)
            out.append(entry)
    _holm_family(out)
    return out


def _poi(rows, base: dict[str, Any], a: str, b: str) -> float:
    """rliable's P(a > b) of agent_0 SR over seeds (point estimate)."""
    from agents.benchmark.statistics import probability_of_improvement

    def sr(pol: str) -> list[float]:
        return [
            float(r["SR"])
            for r in rows
            if all(r.get(k) == v for k, v in {**base, "policy": pol, "agent": "agent_0"}.items())
            and isinstance(r.get("SR"), (int, float))
        ]

    return probability_of_improvement(sr(a), sr(b), interval=False)["point"]


def _holm_family(comps: list[dict[str, Any]]) -> None:
    """Holm-adjust every p-value of the comparison table together (one family per summary.md)."""
    from agents.benchmark.statistics import holm

    tests = [c[k] for c in comps for k in ("SR_agent_0", "sum_delta", "episodes_agent_0")]
    for d, q in zip(tests, holm([d["p"] for d in tests])):
        d["p_holm"] = q


def _pooled_mcnemar(cells, protocol, split, budget_lab, a, b) -> dict[str, Any]:
    """agent_0's discordant episodes (a succeeds, b fails and the reverse) summed over seeds."""
    from agents.analysis import discordant_pairs

    better = worse = 0
    paired = False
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
        better, worse, paired = better + d["gained"], worse + d["lost"], True
    if not paired:  # e.g. the open loop: no per-episode success, no McNemar
        return {"better": None, "worse": None, "p": math.nan, "test": "exact McNemar"}
    return {"better": better, "worse": worse, "p": mcnemar_exact(better, worse), "test": "exact McNemar"}


def mcnemar_exact(better: int, worse: int) -> float:
    """Two-sided exact McNemar p of discordant counts pooled over seeds (binomial test at 1/2).

    NaN without discordant pairs: the test does not exist (printed "n/a").
    """
    from scipy import stats as sps

    n = better + worse
    return math.nan if n == 0 else float(sps.binomtest(better, n, 0.5).pvalue)


def _pm(ci: Mapping[str, float] | None, digits: int = 3, seeds: int | None = None) -> str:
    """mean ± half-width, with ``(n=k)`` where fewer than the row's ``seeds`` contribute."""
    if not ci or not math.isfinite(ci.get("mean", float("nan"))):
        return "-"
    h = ci.get("half_width", float("nan"))
    s = f"{ci['mean']:.{digits}f} ± {h:.{digits}f}" if math.isfinite(h) else f"{ci['mean']:.{digits}f}"
    return s + (f" (n={ci['n']})" if seeds and ci.get("n", seeds) < seeds else "")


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
            n = len(a0.get("seeds", []))
            lines.append(
                f"| {pol} | {b} | {_pm(a0.get('SR'), seeds=n)} | {_pm(a0.get('SPL'), seeds=n)} | "
                f"{_pm(a0.get('nDTW'), seeds=n)} | {_pm(a0.get('messages_per_episode'), 2, n)} | "
                f"{_pm(team.get('firing_rate'), seeds=n)} | {_pm(team.get('share_steps_0_2'), seeds=n)} | "
                f"{_pm(team.get('sum_delta'), seeds=n)} | {n} |"
            )
        lines.append("")
    lines += ["## Paired comparisons", ""]
    lines.append(
        "Differences a − b: SR of agent_0 and ΣΔ, paired by seed (mean ± 95% t-CI, paired t-test "
        "`scipy.stats.ttest_rel`), and agent_0's discordant episodes pooled over seeds (exact McNemar)."
    )
    lines += [
        "",
        "Holm: p adjusted over every p-value of this table (`statsmodels` `multipletests`, method holm). "
        "P(a > b): rliable's probability of improvement of agent_0 SR over seeds. n/a: the statistic does "
        "not exist (no per-episode outcomes, or no discordant pair).",
        "",
        "| split | protocol | B | a − b | ΔSR a0 | p | Holm p | P(a > b) | ΔΣΔ | p | Holm p "
        "| a-only / b-only successes | McNemar p | Holm p |",
    ]
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for c in comps:
        sr, sd, ep = c["SR_agent_0"], c["sum_delta"], c["episodes_agent_0"]
        lines.append(
            f"| {c['split']} | {c['protocol']} | {c['budget']} | {c['a']} − {c['b']} | {_pm(sr['diff'])} | "
            f"{_p(sr['p'])} | {_p(sr.get('p_holm'))} | {_p(sr.get('probability_of_improvement'), 2)} | "
            f"{_pm(sd['diff'])} | {_p(sd['p'])} | {_p(sd.get('p_holm'))} | {_counts(ep)} | "
            f"{_p(ep['p'], na='n/a')} | {_p(ep.get('p_holm'), na='n/a')} |"
        )
    return "\n".join(lines) + "\n"


def _p(p: float | None, digits: int = 3, na: str = "-") -> str:
    return na if p is None or not math.isfinite(p) else f"{p:.{digits}g}"


def _counts(ep: Mapping[str, Any]) -> str:
    return "n/a" if ep.get("better") is None else f"{ep['better']} / {ep['worse']}"


def _pol_order(pb: tuple[str, str]) -> tuple:
    b = None if pb[1] == "none" else int(pb[1])
    return (pb[0], budget_sort_key(b))


def write_outputs(root: Path, spec: BenchmarkSpec, world_name: str) -> dict[str, Any]:
    """Rebuild results.csv, results.json and summary.md from every cell in ``root/cells``.

    Every cell file of the directory counts (a grid that grew keeps its old cells; the
    closed- and open-loop grids of ``reproduce`` share one directory).
    """
    from agents.benchmark.aggregate import build_rows
    from agents.benchmark.export import marl_eval_layout

    cells = load_cells(root, settings=settings_record(spec))
    rows = build_rows(world_name, cells)
    summary = summarise(rows)
    comps = comparisons(rows, cells)
    payload = {"world": world_name, "rows": rows, "summary": summary, "comparisons": comps}
    texts = {
        "results.csv": rows_to_csv(rows),
        "results.json": json.dumps(_clean(payload), indent=1, default=json_default, allow_nan=False),
        "summary.md": summary_markdown(summary, comps),
        "results_marl_eval.json": json.dumps(
            _clean(marl_eval_layout(rows, cells)), indent=1, default=json_default, allow_nan=False
        ),
    }
    # Unchanged files are not rewritten: a finished benchmark on a read-only mount reports again.
    for name, text in texts.items():
        atomic_write_text(root / name, text, skip_unchanged=True, what="benchmark output")
    return {"cells": cells, "rows": rows, "summary": summary, "comparisons": comps}


OUTPUT_FILES = ("results.csv", "results.json", "summary.md", "results_marl_eval.json")
"""The files :func:`write_outputs` writes into the benchmark directory."""


def _clean(o: Any) -> Any:
    """NaN and infinities as null: results.json is strict JSON."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o
