"""The benchmark's pictures (matplotlib, Agg backend, PNG), drawn from the cells.

firing rate by step per budget; Delta_t by step per policy at B = 3; SR with CI bars against
budget per policy; confidence at send vs no-send, overall and within each step; performance
profiles (rliable) of agent_0's nDTW per policy at B = 3; one rendered episode with its sends.
"""

from __future__ import annotations

import logging
import math
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.aggregate import eligible_mask, t_interval
from agents.benchmark.cells import CellResult
from agents.benchmark.spec import (
    BASELINE,
    BenchmarkSpec,
    CellKey,
    budget_label,
    budget_sort_key,
    parse_policy,
)

logger = logging.getLogger(__name__)

PRIMARY_SPLIT = "val_unseen"


def _figure(width: float = 6.4, height: float = 4.0):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=100)


def _save(fig, path: Path) -> Path:
    import io

    from coopvln_env.io import atomic_write_bytes

    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    # An unchanged picture is not rewritten (a finished benchmark on a read-only mount).
    return atomic_write_bytes(path, buf.getvalue(), skip_unchanged=True, what="plot")


def _legend(ax, **kwargs: Any) -> None:
    """``ax.legend(**kwargs)`` when something is labelled: a small grid can leave a plot without
    a curve, where matplotlib would print "No artists with labels found" into the output."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)


def _half_widths(cis) -> list[float]:
    """The 95% half-widths of t-intervals as error bars (none drawn where one seed gives no interval)."""
    return [0.0 if not math.isfinite(c["half_width"]) else c["half_width"] for c in cis]


def _errorbar(ax, xs, cis, label: str) -> None:
    """Means with their t-interval error bars, the style of every CI curve here."""
    ax.errorbar(
        xs, [c["mean"] for c in cis], yerr=_half_widths(cis), marker="o", ms=3, capsize=3, label=label
    )


def _select(cells: Mapping[CellKey, CellResult], split: str, **kw: Any) -> list[CellResult]:
    out = []
    for k, c in cells.items():
        if k.protocol != "closed-loop" or k.split != split:
            continue
        if all(getattr(k, a) == v for a, v in kw.items()):
            out.append(c)
    return sorted(out, key=lambda c: c.key.seed)


def _rate_per_step(cell: CellResult) -> np.ndarray:
    s = cell.steps()
    act = s["active"].astype(bool)
    snd = s["send"].astype(bool) & act
    return snd.sum(axis=(0, 2)) / np.maximum(act.sum(axis=(0, 2)), 1)


def _budgets(cells, split: str, policy: str) -> list[int | None]:
    return sorted({k.budget for k in cells if k.policy == policy and k.split == split}, key=budget_sort_key)


def plot_firing_by_step(cells, split: str, path: Path) -> Path:
    """Share of active agent-steps that send, per step, for each budget (learned gate)."""
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    for b in _budgets(cells, split, "learned"):
        cs = _select(cells, split, policy="learned", budget=b)
        if not cs or b == 0:
            continue
        rates = np.mean([_rate_per_step(c) for c in cs], axis=0)
        ax.plot(np.arange(len(rates)), rates, marker="o", ms=3, label=f"B = {budget_label(b)}")
    active = _active_per_step(cells, split)
    if active is not None:
        ax2 = ax.twinx()
        ax2.plot(np.arange(len(active)), active, color="grey", ls=":", label="agents still active")
        ax2.set_ylabel("mean agents active at step")
        _legend(ax2, loc="center right", fontsize=8)
    ax.set_xlabel("step t")
    ax.set_ylabel("firing rate (sends / active agent-steps)")
    ax.set_title(f"learned gate: firing by step ({split}, mean over seeds)")
    _legend(ax, loc="upper right", fontsize=8)
    return _save(fig, path)


def _active_per_step(cells, split: str) -> np.ndarray | None:
    cs = _select(cells, split, policy=BASELINE)
    if not cs:
        return None
    return np.mean([c.steps()["active"].sum(axis=2).mean(axis=0) for c in cs], axis=0)


def plot_delta_by_step(cells, split: str, budget: int | None, path: Path) -> Path:
    """Delta_t = cos(h0, h1) with the policy minus the baseline, per step, per policy."""
    from agents.analysis import hidden_state_alignment

    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    policies = sorted(
        {
            k.policy
            for k in cells
            if k.split == split and k.budget == budget and not k.policy.startswith(BASELINE)
        }
    )
    for pol in policies:
        curves = []
        for c in _select(cells, split, policy=pol, budget=budget):
            base = cells.get(CellKey("closed-loop", split, parse_policy(pol).baseline, budget, c.key.seed))
            if base is not None:
                curves.append(hidden_state_alignment({"steps": c.steps()}, {"steps": base.steps()})["delta"])
        if curves:
            t = min(len(x) for x in curves)
            ax.plot(np.arange(t), np.mean([x[:t] for x in curves], axis=0), marker="o", ms=3, label=pol)
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xlabel("step t")
    ax.set_ylabel("Δ_t (cosine vs no-communication baseline)")
    ax.set_title(f"alignment gain by step at B = {budget_label(budget)} ({split})")
    _legend(ax, fontsize=7, ncol=2)
    return _save(fig, path)


def plot_sr_vs_budget(rows, split: str, path: Path) -> Path:
    """agent_0's SR (mean and 95% t-CI over seeds) against the budget, per policy."""
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    by: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if (
            r["protocol"] == "closed-loop"
            and r["split"] == split
            and r["agent"] == "agent_0"
            and not r["policy"].startswith(BASELINE)
        ):
            by[r["policy"]][r["budget"]].append(float(r["SR"]))
    labels = sorted({b for d in by.values() for b in d}, key=lambda b: math.inf if b == "none" else int(b))
    xs = {b: i for i, b in enumerate(labels)}
    for j, (pol, d) in enumerate(sorted(by.items())):
        bs = [b for b in labels if b in d]
        off = (j - len(by) / 2) * 0.03
        _errorbar(ax, [xs[b] + off for b in bs], [t_interval(d[b]) for b in bs], pol)
    ax.set_xticks(range(len(labels)), ["∞" if b == "none" else b for b in labels])
    ax.set_xlabel("budget B (messages per agent and episode)")
    ax.set_ylabel("agent_0 SR (mean ± 95% CI over seeds)")
    ax.set_title(f"success rate against budget ({split})")
    _legend(ax, fontsize=7, ncol=2)
    return _save(fig, path)


def plot_confidence(cells, split: str, path: Path) -> Path:
    """Confidence (max softmax) at send vs eligible no-send steps, learned gate, per budget."""
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    budgets = [b for b in _budgets(cells, split, "learned") if b != 0]
    send, silent = [], []
    for b in budgets:
        s_vals, n_vals = [], []
        for c in _select(cells, split, policy="learned", budget=b):
            st = c.steps()
            act = st["active"].astype(bool)
            snd = st["send"].astype(bool) & act
            quiet = eligible_mask(st) & ~snd
            conf = st["confidence"].astype(np.float64)
            s_vals.append(float(np.nanmean(conf[snd])) if snd.any() else float("nan"))
            n_vals.append(float(np.nanmean(conf[quiet])) if quiet.any() else float("nan"))
        send.append(t_interval(s_vals))
        silent.append(t_interval(n_vals))
    x = np.arange(len(budgets))
    ax.bar(x - 0.2, [c["mean"] for c in send], 0.4, yerr=_half_widths(send), capsize=3, label="send")
    ax.bar(
        x + 0.2,
        [c["mean"] for c in silent],
        0.4,
        yerr=_half_widths(silent),
        capsize=3,
        label="no send (eligible)",
    )
    ax.set_xticks(x, [f"B = {budget_label(b)}" for b in budgets])
    ax.set_ylabel("confidence (max softmax of the moves)")
    ax.set_title(f"learned gate: confidence at send vs no-send ({split})")
    _legend(ax, fontsize=8)
    return _save(fig, path)


def plot_confidence_by_step(cells, split: str, budget: int | None, path: Path) -> Path | None:
    """Confidence at send vs eligible no-send within each step (learned gate), mean and 95%
    t-CI over seeds: the paper's "fires when confident" read step by step, since a gate that
    fires early would look confident merely because early steps are (report.md's table)."""
    from agents.analysis import confidence_at_send

    per_t: dict[int, dict[str, list[float]]] = defaultdict(lambda: {"send": [], "quiet": []})
    for c in _select(cells, split, policy="learned", budget=budget):
        if "confidence" not in c.steps():
            continue
        for e in confidence_at_send({"steps": c.steps()}).get("per_step", []):
            if e.get("send") is not None and e.get("no_send_eligible") is not None:
                per_t[int(e["step"])]["send"].append(float(e["send"]))
                per_t[int(e["step"])]["quiet"].append(float(e["no_send_eligible"]))
    if not per_t:
        return None
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    steps = sorted(per_t)
    for name, label, off in (("send", "send", -0.1), ("quiet", "no send (eligible)", 0.1)):
        _errorbar(ax, [t + off for t in steps], [t_interval(per_t[t][name]) for t in steps], label)
    ax.set_xlabel("step t (only steps where both occur, in a seed)")
    ax.set_ylabel("confidence (max softmax of the moves)")
    ax.set_title(f"learned gate: confidence at send by step, B = {budget_label(budget)} ({split})")
    _legend(ax, fontsize=8)
    return _save(fig, path)


PROFILE_TAUS = np.linspace(0.0, 1.0, 21)
"""The nDTW thresholds of the performance profiles."""

PROFILED = ("learned", "random", "random@team", "entropy", "guide-only", "always", "none", "always+shuffled")
"""The gating policies and the control a profile plot compares (ablations and baselines left out)."""


def plot_performance_profiles(cells, split: str, budget: int | None, path: Path) -> Path | None:
    """Performance profiles (rliable): the share of episodes whose agent_0 nDTW exceeds tau, per
    policy at one budget, with bootstrap 95% bands. Runs are the episodes of every seed pooled."""
    from agents.benchmark.statistics import performance_profiles

    scores = {}
    policies = {k.policy for k in cells if k.split == split and k.budget == budget}
    for pol in sorted(p for p in policies if not p.startswith(BASELINE) and p in PROFILED):
        cs = [c for c in _select(cells, split, policy=pol, budget=budget) if "ep_nDTW" in c.arrays]
        if cs:
            scores[pol] = np.concatenate([c.arrays["ep_nDTW"][:, 0] for c in cs])
    profiles = performance_profiles(scores, PROFILE_TAUS)
    if not profiles:
        return None
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    for pol, pr in profiles.items():
        (line,) = ax.plot(pr["tau"], pr["profile"], lw=1.2, label=pol)
        ax.fill_between(pr["tau"], pr["lo"], pr["hi"], color=line.get_color(), alpha=0.15, lw=0)
    ax.set_xlabel("nDTW threshold τ")
    ax.set_ylabel("share of episodes with agent_0 nDTW > τ")
    ax.set_title(f"performance profiles at B = {budget_label(budget)} ({split}, episodes of all seeds)")
    _legend(ax, fontsize=7, ncol=2)
    return _save(fig, path)


def plot_episode(world, root: Path, spec: BenchmarkSpec, split: str, path: Path) -> Path | None:
    """One episode of the learned gate at B = 3 (seed of the first run), sends circled."""
    import json
    import tempfile

    from agents.benchmark.runs import run_for_cell
    from agents.evaluation import evaluate_run
    from coopvln_env.rendering import plan_figure

    budget = 3 if 3 in spec.budgets else next((b for b in spec.budgets if b != 0), None)
    seed = spec.seeds[0]
    run = run_for_cell(root, seed, "learned", budget)
    if not (run / "checkpoints").exists():
        return None
    with tempfile.TemporaryDirectory() as tmp:
        res = evaluate_run(
            world, run, "learned", budget, split, num_envs=8, seed=seed, max_episodes=8, out_dir=tmp
        )
        files = {
            Path(f).stem.removeprefix(f"{split}_"): json.loads(Path(f).read_text())
            for f in res["trajectory_files"]
        }
    sends = res["steps"]["send"]
    i = int(np.argmax([np.asarray(s, dtype=bool).sum() for s in sends]))
    ep = world.episodes(split)[int(res["steps"]["episode_index"][i])]
    trajs, sent_at = {}, {}
    for k, agent in enumerate(res["agents"]):
        entry = next(e for e in files[agent] if e["instr_id"] == ep.instr_id)
        trajs[agent] = [t[0] for t in entry["trajectory"]]
        sent_at[agent] = [t for t in range(len(sends[i])) if sends[i][t][k]]
    fig = plan_figure(world, ep.scan, trajs, list(ep.path), sent_at, title=f"{ep.instr_id}: sends circled")
    return _save(fig, path)


def draw_all(root: Path, spec: BenchmarkSpec, outputs: Mapping[str, Any], world) -> list[str]:
    """Every plot the cells allow; returns the paths written."""
    cells, rows = outputs["cells"], outputs["rows"]
    split = PRIMARY_SPLIT if PRIMARY_SPLIT in spec.splits else spec.splits[0]
    pdir = root / "plots"
    written = []
    b3 = 3 if 3 in spec.budgets else spec.budgets[-1]
    jobs = [
        ("firing_by_step.png", lambda p: plot_firing_by_step(cells, split, p)),
        ("delta_by_step_B3.png", lambda p: plot_delta_by_step(cells, split, b3, p)),
        ("sr_vs_budget.png", lambda p: plot_sr_vs_budget(rows, split, p)),
        ("confidence_send_vs_no_send.png", lambda p: plot_confidence(cells, split, p)),
        ("confidence_by_step_B3.png", lambda p: plot_confidence_by_step(cells, split, b3, p)),
        ("performance_profiles_B3.png", lambda p: plot_performance_profiles(cells, split, b3, p)),
        ("episode.png", lambda p: plot_episode(world, root, spec, split, p)),
    ]
    for name, draw in jobs:
        if draw(pdir / name) is not None:
            written.append(str(pdir / name))
    return written
