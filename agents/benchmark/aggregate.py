"""From cells to tidy rows, seed statistics and paired comparisons (pure functions).

Rows: one per world x protocol x split x policy x budget x seed x agent (agent_0, agent_1,
..., and ``team``, the mean over agents). Statistics over seeds: mean, sample standard
deviation and the 95% Student-t interval mean +- t_{0.975, n-1} * sd / sqrt(n) (n = seeds);
with one seed the interval is undefined (NaN) and nothing is called a difference.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats as sps

from agents.analysis import quiet_test
from agents.benchmark.cells import CellResult
from agents.benchmark.spec import AGENT_TEAM, BASELINE, CellKey, budget_label, budget_sort_key, parse_policy
from coopvln_env.metrics import METRIC_KEYS

NAV_METRICS = METRIC_KEYS
OPEN_LOOP_METRICS = ("action_accuracy", "SR_proxy")
FIRING_METRICS = (
    "firing_rate",
    "share_steps_0_2",
    "share_steps_3_6",
    "share_steps_7_plus",
    "confidence_send",
    "confidence_no_send",
    "confidence_no_send_eligible",
)
ALIGNMENT_METRICS = ("sum_delta", "delta_step1", "delta_step2", "delta_step5")
KEY_COLUMNS = ("world", "protocol", "split", "policy", "budget", "seed", "agent")
COLUMNS = (
    *KEY_COLUMNS,
    "episodes",
    *NAV_METRICS,
    *OPEN_LOOP_METRICS,
    "messages_per_episode",
    "messages_per_step",
    *FIRING_METRICS,
    *ALIGNMENT_METRICS,
    "discordant_better",
    "discordant_worse",
)
METRIC_COLUMNS = tuple(c for c in COLUMNS if c not in KEY_COLUMNS)


def t_interval(values: Iterable[float], level: float = 0.95) -> dict[str, float]:
    """Mean, sd and the Student-t confidence interval of ``values`` (NaNs dropped).

    >>> r = t_interval([1.0, 2.0, 3.0])
    >>> round(r["half_width"], 4)  # t_{0.975,2} = 4.3027, sd = 1, n = 3
    2.4841
    """
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    n = int(x.size)
    if n == 0:
        nan = float("nan")
        return {"mean": nan, "sd": nan, "n": 0, "half_width": nan, "lo": nan, "hi": nan}
    mean = float(x.mean())
    sd = float(x.std(ddof=1)) if n > 1 else float("nan")
    half = float(sps.t.ppf(0.5 + level / 2, n - 1) * sd / math.sqrt(n)) if n > 1 else float("nan")
    return {"mean": mean, "sd": sd, "n": n, "half_width": half, "lo": mean - half, "hi": mean + half}


def _agent_steps(steps: Mapping[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
    """The step records of agent i alone (per-agent arrays sliced to N = 1)."""
    return {k: (v[:, :, i : i + 1] if v.ndim == 3 else v) for k, v in steps.items()}


def eligible_mask(steps: Mapping[str, np.ndarray]) -> np.ndarray:
    """Active steps with budget left before the step's send (the only steps a gate could use)."""
    return np.asarray(steps["eligible"], dtype=bool) & np.asarray(steps["active"], dtype=bool)


def firing_row(steps: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The firing columns of one agent (or all agents pooled), from :mod:`agents.analysis`."""
    from agents.analysis import confidence_at_send, firing_patterns

    fp = firing_patterns({"steps": dict(steps)})
    conf = confidence_at_send({"steps": dict(steps)})
    return {
        "firing_rate": fp["firing_rate"],
        "share_steps_0_2": fp["share_steps_0_2"],
        "share_steps_3_6": fp["share_steps_3_6"],
        "share_steps_7_plus": fp["share_steps_7_plus"],
        "confidence_send": conf["send"],
        "confidence_no_send": conf["no_send"],
        "confidence_no_send_eligible": conf["no_send_eligible"],
    }


def alignment_row(cell: CellResult, baseline: CellResult | None) -> dict[str, float]:
    """Sum of Delta_t and Delta at steps 1, 2, 5 against the baseline cell (same episodes)."""
    from agents.analysis import hidden_state_alignment

    if baseline is None or "cosine" not in cell.steps() or "cosine" not in baseline.steps():
        return {}
    al = hidden_state_alignment({"steps": cell.steps()}, {"steps": baseline.steps()})
    out = {"sum_delta": al["total"]}
    for t in (1, 2, 5):
        out[f"delta_step{t}"] = al["delta"][t] if t < len(al["delta"]) else None
    return out


def cell_rows(
    world: str, cell: CellResult, baseline: CellResult | None, none: CellResult | None
) -> list[dict[str, Any]]:
    """The rows of one cell: one per agent and the team mean."""
    k = cell.key
    agents = cell.meta["agents"]
    steps = cell.steps()
    team_align = alignment_row(cell, baseline)
    rows = []
    for i, agent in enumerate(agents):
        row: dict[str, Any] = dict(
            zip(KEY_COLUMNS, (world, k.protocol, k.split, k.policy, budget_label(k.budget), k.seed, agent))
        )
        row["episodes"] = cell.meta["episodes"]
        row.update({m: cell.meta["metrics"][agent].get(m) for m in NAV_METRICS + OPEN_LOOP_METRICS})
        row["messages_per_episode"] = cell.meta["messages"]["per_episode"][agent]
        row["messages_per_step"] = cell.meta["messages"]["per_step"][agent]
        if "active" in steps:
            row.update(firing_row(_agent_steps(steps, i)))
        row.update(team_align)
        row.update(_discordant_cols(cell, none, agent))
        rows.append(row)
    team = {c: rows[0][c] for c in KEY_COLUMNS}
    team["agent"] = AGENT_TEAM
    for c in METRIC_COLUMNS:
        vals = [r.get(c) for r in rows]
        team[c] = _mean_or_none(vals) if c not in ("discordant_better", "discordant_worse") else None
    if "active" in steps:
        team.update(firing_row(steps))
    team.update(team_align)
    rows.append(team)
    return rows


def _discordant_cols(cell: CellResult, none: CellResult | None, agent: str) -> dict[str, Any]:
    """Episodes this agent succeeds in only with the policy / only with its silent run (same weights)."""
    from agents.analysis import discordant_pairs

    if none is None or "per_episode" not in cell.meta or "per_episode" not in none.meta:
        return {}
    try:
        d = discordant_pairs(cell.meta, none.meta, agent=agent)
    except KeyError:  # open loop has no per-episode success
        return {}
    return {"discordant_better": d["gained"], "discordant_worse": d["lost"]}


def _mean_or_none(vals: Sequence[Any]) -> float | None:
    xs = [float(v) for v in vals if isinstance(v, (int, float)) and math.isfinite(v)]
    return float(np.mean(xs)) if xs else None


def build_rows(world: str, cells: Mapping[CellKey, CellResult]) -> list[dict[str, Any]]:
    """Every row of results.csv, in a fixed order (independent of the order cells were computed)."""
    rows: list[dict[str, Any]] = []
    for key in sorted(cells, key=_cell_order):
        base_name = parse_policy(key.policy).baseline
        base = cells.get(CellKey(key.protocol, key.split, base_name, key.budget, key.seed))
        # Discordant episodes against the policy's own silent run: `none` on the learned weights,
        # its `baseline:*` on other weights (reinforce, learned+plain).
        silent = "none" if base_name == BASELINE else base_name
        none = cells.get(CellKey(key.protocol, key.split, silent, key.budget, key.seed))
        rows.extend(cell_rows(world, cells[key], base, none))
    return rows


def _cell_order(k: CellKey) -> tuple:
    return (k.protocol, k.split, k.policy, budget_sort_key(k.budget), k.seed)


def summarise(rows: Iterable[Mapping[str, Any]], metrics: Sequence[str] = METRIC_COLUMNS) -> list[dict]:
    """Seed statistics per world x protocol x split x policy x budget x agent."""
    groups: dict[tuple, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[tuple(r[c] for c in KEY_COLUMNS if c != "seed")].append(r)
    out = []
    for key, rs in groups.items():
        entry: dict[str, Any] = dict(zip([c for c in KEY_COLUMNS if c != "seed"], key))
        entry["seeds"] = sorted({r["seed"] for r in rs})
        for m in metrics:
            vals = [r.get(m) for r in rs]
            if any(isinstance(v, (int, float)) for v in vals):
                entry[m] = t_interval(float(v) for v in vals if isinstance(v, (int, float)))
        out.append(entry)
    return out


def paired_over_seeds(
    rows: Iterable[Mapping[str, Any]], metric: str, a: dict[str, Any], b: dict[str, Any]
) -> dict[str, Any]:
    """Paired comparison of row selections ``a`` and ``b`` over the seeds they share.

    ``a``/``b`` select rows by column values (e.g. ``{"policy": "learned", "budget": "3",
    "agent": "team"}``). Returns the per-seed differences' t-interval and the paired t-test
    (``scipy.stats.ttest_rel``) of ``metric``.
    """
    rows = list(rows)

    def pick(sel: dict[str, Any]) -> dict[int, float]:
        return {
            r["seed"]: float(r[metric])
            for r in rows
            if all(r.get(k) == v for k, v in sel.items()) and isinstance(r.get(metric), (int, float))
        }

    xa, xb = pick(a), pick(b)
    seeds = sorted(set(xa) & set(xb))
    d = [xa[s] - xb[s] for s in seeds]
    ci = t_interval(d)
    p = float("nan")
    if len(seeds) > 1 and np.ptp(d) > 0:
        p = float(quiet_test(sps.ttest_rel, [xa[s] for s in seeds], [xb[s] for s in seeds]).pvalue)
    return {
        "metric": metric,
        "seeds": seeds,
        "diff": ci,
        "p": p,
        "test": "paired t-test over seeds (ttest_rel)",
    }
