"""Results in the JSON layout that ``marl-eval`` (id-marl-eval) reads.

``{environment: {task: {algorithm: {run: {"step_0": {metric: [values], "step_count": n},
"absolute_metrics": {metric: [values]}}}}}}``: one environment per protocol (``coopvln_closed-loop``,
``coopvln_open-loop``), one task per split and budget (``val_unseen_B3``), one algorithm per
policy, one run per training seed (``run_0``, ...). A benchmark evaluates the final weights once,
so there is one logging step, ``step_0``, whose ``step_count`` is the number of evaluation
episodes, and ``absolute_metrics`` holds the same values. Metric lists hold agent_0's
per-episode outcomes where the cells keep them (``success``, ``spl``), else one value per run.
marl-eval needs the same algorithms and runs in every task of an environment, so each
environment keeps the tasks and policies present everywhere in it (budget-0 tasks, where only
the learned weights run, are left out). Names are lower case, as marl-eval makes them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from agents.benchmark.cells import CellResult
from agents.benchmark.spec import CellKey, budget_label

RUN_METRICS = {"success_rate": "SR", "spl": "SPL", "ndtw": "nDTW", "sum_delta": "sum_delta"}
EPISODE_METRICS = {"success": "success", "spl": "SPL"}


def marl_eval_layout(
    rows: Sequence[Mapping[str, Any]], cells: Mapping[CellKey, CellResult] | None = None
) -> dict[str, Any]:
    """The marl-eval dictionary of ``rows`` (agent_0 and team rows of results.csv)."""
    cells = cells or {}
    table: dict[tuple, dict[str, Any]] = {}
    for r in rows:
        if r["agent"] not in ("agent_0", "team") or r["budget"] == "0":
            continue
        k = (r["protocol"], f"{r['split']}_b{r['budget']}".lower(), r["policy"].lower(), r["seed"])
        e = table.setdefault(k, {"episodes": r.get("episodes")})
        for name, col in RUN_METRICS.items():
            agent = "team" if col == "sum_delta" else "agent_0"
            if r["agent"] == agent and isinstance(r.get(col), (int, float)):
                e[name] = [float(r[col])]
    for key, cell in cells.items():
        k = (key.protocol, f"{key.split}_b{budget_label(key.budget)}".lower(), key.policy.lower(), key.seed)
        ep = cell.episodes()
        if k in table and ep and "agent_0" in cell.meta.get("agents", []):
            i = cell.meta["agents"].index("agent_0")
            for name, col in EPISODE_METRICS.items():
                if col in ep:
                    table[k][f"episode_{name}"] = ep[col][:, i].astype(float).tolist()
    out: dict[str, Any] = {}
    for protocol in sorted({k[0] for k in table}):
        mine = {k: v for k, v in table.items() if k[0] == protocol}
        tasks = sorted({k[1] for k in mine})
        algos = sorted({k[2] for k in mine})
        keep_algos = [a for a in algos if all(any(k[1] == t and k[2] == a for k in mine) for t in tasks)]
        seeds = sorted({k[3] for k in mine})
        keep_seeds = [s for s in seeds if all((protocol, t, a, s) in mine for t in tasks for a in keep_algos)]
        env: dict[str, Any] = {}
        for t in tasks:
            env[t] = {
                a: {f"run_{s}": _run(mine[(protocol, t, a, s)]) for s in keep_seeds} for a in keep_algos
            }
        out[f"coopvln_{protocol}"] = env
    return out


def _run(e: Mapping[str, Any]) -> dict[str, Any]:
    metrics = {k: v for k, v in e.items() if k != "episodes"}
    return {
        "step_0": {"step_count": int(e.get("episodes") or 0), **metrics},
        "absolute_metrics": dict(metrics),
    }
