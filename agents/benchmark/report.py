"""``coopvln reproduce``: the paper's Tables 1-4 beside ours, and one verdict per claim.

Verdict rules (one home; docs/benchmarking.md repeats them): a claim that a quantity is
larger is *reproduced* when the lower end of the 95% t-interval (over seeds) of the paired
difference is above 0, *not reproduced* when the upper end is below 0 (or at 0 for an exact
tie), else *inconclusive*. A claim that two quantities are about equal is *reproduced* when
the whole interval of the difference lies within +-margin, *not reproduced* when it lies
wholly outside, else *inconclusive*. A difference smaller than its interval is never called
a result; with fewer than two seeds every interval is undefined and so is every verdict.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.aggregate import paired_over_seeds, t_interval
from agents.benchmark.execute import Execution, ProgressCallback
from agents.benchmark.spec import budget_label

logger = logging.getLogger(__name__)

REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE = "reproduced", "not reproduced", "inconclusive"

PAPER_TABLE1 = {  # method -> (val_seen SR, SPL, val_unseen SR, SPL), percent
    "Single-agent": (43.2, 42.8, 9.2, 8.5),
    "No Comm (B=0)": (20.9, 20.1, 8.7, 8.2),
    "Full-comm (B=∞)": (20.1, 19.3, 8.9, 8.4),
    "Hindsight gate (B=3)": (20.1, 19.3, 8.9, 8.4),
}
PAPER_TABLE2 = {1: (30.6, 0.1, 0.476, 0.422), 3: (82.6, 1.3, 0.453, 0.413), 5: (82.4, 12.1, 0.452, 0.411)}
PAPER_TABLE3 = {
    "none": (0.016, 0.016),
    "random": (0.016, 0.020),
    "entropy": (0.014, 0.017),
    "learned": (0.056, 0.072),
    "always": (0.062, 0.078),
}
PAPER_TABLE4 = {1: (0.034, 82.7, 7.6, 1.5), 3: (0.057, 87.8, 70.0, 3.8), 5: (0.059, 87.8, 69.2, 28.2)}


def greater(ci: Mapping[str, float]) -> str:
    """Verdict on "the difference is positive" from its t-interval."""
    lo, hi = ci.get("lo", math.nan), ci.get("hi", math.nan)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return INCONCLUSIVE
    if lo > 0:
        return REPRODUCED
    if hi < 0 or (lo == hi == 0):
        return NOT_REPRODUCED
    return INCONCLUSIVE


def equivalent(ci: Mapping[str, float], margin: float) -> str:
    """Verdict on "the difference is within +-margin" from its t-interval."""
    lo, hi = ci.get("lo", math.nan), ci.get("hi", math.nan)
    if not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(margin)):
        return INCONCLUSIVE
    if -margin <= lo and hi <= margin:
        return REPRODUCED
    if lo > margin or hi < -margin:
        return NOT_REPRODUCED
    return INCONCLUSIVE


def both(*verdicts: str) -> str:
    """All parts reproduced -> reproduced; any part not reproduced -> not reproduced."""
    if all(v == REPRODUCED for v in verdicts):
        return REPRODUCED
    if any(v == NOT_REPRODUCED for v in verdicts):
        return NOT_REPRODUCED
    return INCONCLUSIVE


def _ci(ci: Mapping[str, float] | None, digits: int = 3, scale: float = 1.0) -> str:
    if not ci or not math.isfinite(ci.get("mean", math.nan)):
        return "—"
    m, h = ci["mean"] * scale, ci.get("half_width", math.nan) * scale
    return f"{m:.{digits}f} ± {h:.{digits}f}" if math.isfinite(h) else f"{m:.{digits}f}"


class Grid:
    """Row look-ups over the benchmark's rows (closed loop unless told otherwise)."""

    def __init__(self, rows: Sequence[Mapping[str, Any]], split: str):
        self.rows = list(rows)
        self.split = split

    def sel(self, policy: str, budget: int | None, agent: str = "agent_0", **kw: Any) -> dict[str, Any]:
        return {
            "protocol": kw.get("protocol", "closed-loop"),
            "split": kw.get("split", self.split),
            "policy": policy,
            "budget": budget_label(budget),
            "agent": agent,
        }

    def values(
        self, metric: str, policy: str, budget: int | None, agent: str = "agent_0", **kw
    ) -> list[float]:
        s = self.sel(policy, budget, agent, **kw)
        return [
            float(r[metric])
            for r in self.rows
            if all(r.get(k) == v for k, v in s.items()) and isinstance(r.get(metric), (int, float))
        ]

    def ci(self, metric: str, policy: str, budget: int | None, agent: str = "agent_0", **kw) -> dict:
        return t_interval(self.values(metric, policy, budget, agent, **kw))

    def diff(self, metric: str, a: tuple, b: tuple, agent: str = "agent_0", **kw) -> dict:
        """Paired over seeds: a, b are (policy, budget)."""
        return paired_over_seeds(self.rows, metric, self.sel(*a, agent, **kw), self.sel(*b, agent, **kw))[
            "diff"
        ]

    def per_seed(self, metric: str, policy: str, budget: int | None, agent: str = "agent_0", **kw) -> dict:
        s = self.sel(policy, budget, agent, **kw)
        return {
            r["seed"]: float(r[metric])
            for r in self.rows
            if all(r.get(k) == v for k, v in s.items()) and isinstance(r.get(metric), (int, float))
        }


def _gate_at(cells, split: str, budget: int | None, t: int) -> dict:
    """Firing rate of the learned gate at step index t (0-based), t-interval over seeds."""
    vals = []
    for k, c in cells.items():
        if (k.protocol, k.split, k.policy, k.budget) == ("closed-loop", split, "learned", budget):
            s = c.steps()
            act = s["active"].astype(bool)[:, t]
            snd = s["send"].astype(bool)[:, t] & act
            vals.append(float(snd.sum() / max(act.sum(), 1)))
    return t_interval(vals)


def claims(g: Grid) -> list[dict[str, str]]:
    """The paper's eight claims with a verdict and the statistic that decides it."""
    out = []

    def add(claim: str, verdict: str, stat: str) -> None:
        out.append({"claim": claim, "verdict": verdict, "statistic": stat})

    shares = {b: g.ci("share_steps_0_2", "learned", b, "team") for b in (1, 3, 5)}
    above = [greater({k: v - 0.5 for k, v in ci.items() if k in ("lo", "hi")}) for ci in shares.values()]
    vs_rand = g.diff("share_steps_0_2", ("learned", 3), ("random", 3), "team")
    add(
        "Early concentration of firing (most sends in steps 0-2, more than a matched-rate random gate)",
        both(*above, greater(vs_rand)),
        "share of sends in steps 0-2 (learned) "
        + ", ".join(f"B={b}: {_ci(c)}" for b, c in shares.items())
        + f" (each must exceed 0.5); learned − random at B=3: {_ci(vs_rand)}",
    )
    conf = _seed_diff(g, ("confidence_send", "learned", 3), ("confidence_no_send_eligible", "learned", 3))
    add(
        "Higher confidence at send than at (eligible) no-send steps",
        greater(conf),
        f"confidence at send − at eligible no-send steps, learned, B=3: {_ci(conf)}",
    )
    lr = g.diff("sum_delta", ("learned", 3), ("random", 3), "team")
    re = g.diff("sum_delta", ("random", 3), ("entropy", 3), "team")
    add(
        "learned > random > entropy on ΣΔ at B=3",
        both(greater(lr), greater(re)),
        f"ΣΔ learned − random: {_ci(lr)}; random − entropy: {_ci(re)}",
    )
    rise = g.diff("sum_delta", ("learned", 3), ("learned", 1), "team")
    sat = g.diff("sum_delta", ("learned", 5), ("learned", 3), "team")
    margin = abs(rise.get("mean", math.nan)) / 2
    add(
        "Alignment rises from B=1 to B=3 and saturates (B=5 ≈ B=3)",
        both(greater(rise), equivalent(sat, margin)),
        f"ΣΔ(B=3) − ΣΔ(B=1): {_ci(rise)}; ΣΔ(B=5) − ΣΔ(B=3): {_ci(sat)} (must lie within ±{margin:.3f}, half the rise)",
    )
    la = g.diff("sum_delta", ("learned", 3), ("always", 3), "team")
    m2 = 0.2 * abs(g.ci("sum_delta", "always", 3, "team").get("mean", math.nan))
    add(
        "learned ≈ always on ΣΔ at B=3",
        equivalent(la, m2),
        f"ΣΔ learned − always: {_ci(la)} (must lie within ±{m2:.3f}, 20% of always's ΣΔ)",
    )
    inc = _seed_diff(g, ("delta_step5", "learned", 3), ("delta_step1", "learned", 3), agent="team")
    d5 = g.diff("delta_step5", ("learned", 3), ("random", 3), "team")
    add(
        "Δ increases along the episode (recurrent propagation: Δ_5 > Δ_1 for the learned gate)",
        greater(inc),
        f"Δ_5 − Δ_1, learned, B=3: {_ci(inc)}; learned − random at step 5: {_ci(d5)}",
    )
    srl = g.diff("SR", ("learned", 3), ("none", 3))
    sra = g.diff("SR", ("always", None), ("none", None))
    add(
        "SR not improved by communication (improvement < 2 SR points)",
        both(_not_improved(srl), _not_improved(sra)),
        f"agent_0 SR learned − none at B=3: {_ci(srl)}; always − none at B=∞: {_ci(sra)}",
    )
    hr = g.diff("SR", ("learned", 3), ("reinforce", 3))
    sd_l, sd_r = g.ci("SR", "learned", 3)["sd"], g.ci("SR", "reinforce", 3)["sd"]
    add(
        "Hindsight BCE beats REINFORCE (agent_0 SR at B=3)",
        greater(hr),
        f"SR hindsight − REINFORCE: {_ci(hr)}; seed sd {sd_l:.3f} (hindsight) vs {sd_r:.3f} (REINFORCE)",
    )
    return out


def _not_improved(ci: Mapping[str, float], margin: float = 0.02) -> str:
    lo, hi = ci.get("lo", math.nan), ci.get("hi", math.nan)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return INCONCLUSIVE
    if hi < margin:
        return REPRODUCED
    return NOT_REPRODUCED if lo > 0 else INCONCLUSIVE


def _seed_diff(g: Grid, a: tuple, b: tuple, agent: str = "team") -> dict:
    """t-interval over seeds of metric_a(policy, budget) − metric_b(policy, budget) (two metrics)."""
    xa, xb = g.per_seed(a[0], a[1], a[2], agent), g.per_seed(b[0], b[1], b[2], agent)
    return t_interval([xa[s] - xb[s] for s in sorted(set(xa) & set(xb))])


def _pct(ci: Mapping[str, float]) -> str:
    return _ci(ci, 1, 100.0)


def table1(g: Grid) -> list[str]:
    rows = [
        ("Single-agent", None),
        ("No Comm (B=0)", ("learned", 0, "none", 3)),
        ("Full-comm (B=∞)", ("always", None, "always", None)),
        ("Hindsight gate (B=3)", ("learned", 3, "learned", 3)),
    ]
    out = [
        "| Method | paper seen SR / SPL | ours seen SR | ours seen SPL | paper unseen SR / SPL | ours unseen SR | ours unseen SPL | ours open-loop unseen SR proxy |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, sel in rows:
        p = PAPER_TABLE1[name]
        if sel is None:
            ours = [
                "not measured (without messages agent_0 never hears its partner, so No Comm is the single-agent number)"
            ] + [""] * 4
        else:
            pol, b, opol, ob = sel
            ours = [
                _pct(g.ci("SR", pol, b, split="val_seen")),
                _pct(g.ci("SPL", pol, b, split="val_seen")),
                _pct(g.ci("SR", pol, b, split="val_unseen")),
                _pct(g.ci("SPL", pol, b, split="val_unseen")),
                _pct(g.ci("SR_proxy", opol, ob, split="val_unseen", protocol="open-loop")),
            ]
        out.append(
            f"| {name} | {p[0]} / {p[1]} | {ours[0]} | {ours[1]} | {p[2]} / {p[3]} | {ours[2]} | {ours[3]} | {ours[4]} |"
        )
    return out


def table2(g: Grid) -> list[str]:
    out = [
        "| B | paper early (0-2) | ours early | paper mid (3-6) | ours mid | paper conf send / no-send | ours conf send | ours conf no-send (eligible) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for b, p in PAPER_TABLE2.items():
        out.append(
            f"| {b} | {p[0]}% | {_pct(g.ci('share_steps_0_2', 'learned', b, 'team'))}% | {p[1]}% | "
            f"{_pct(g.ci('share_steps_3_6', 'learned', b, 'team'))}% | {p[2]} / {p[3]} | "
            f"{_ci(g.ci('confidence_send', 'learned', b, 'team'))} | {_ci(g.ci('confidence_no_send_eligible', 'learned', b, 'team'))} |"
        )
    return out


def table3(g: Grid) -> list[str]:
    out = [
        "| Policy | paper val_seen | ours val_seen | paper val_unseen | ours val_unseen |",
        "|---|---|---|---|---|",
    ]
    for pol in (
        "none",
        "random",
        "entropy",
        "learned",
        "always",
        "always+shuffled",
        "always+noise",
        "reinforce",
        "learned+plain",
    ):
        p = PAPER_TABLE3.get(pol, ("—", "—"))
        seen = _ci(g.ci("sum_delta", pol, 3, "team", split="val_seen"))
        unseen = _ci(g.ci("sum_delta", pol, 3, "team", split="val_unseen"))
        out.append(f"| {pol} | {p[0]} | {seen} | {p[1]} | {unseen} |")
    return out


def table4(g: Grid, cells) -> list[str]:
    out = [
        "| B | paper ΣΔ | ours ΣΔ | paper Gate@1 / @2 / @3 | ours Gate@1 | ours Gate@2 | ours Gate@3 |",
        "|---|---|---|---|---|---|---|",
    ]
    for b, p in PAPER_TABLE4.items():
        gates = [_pct(_gate_at(cells, g.split, b, t)) for t in range(3)]
        out.append(
            f"| {b} | {p[0]} | {_ci(g.ci('sum_delta', 'learned', b, 'team'))} | {p[1]}% / {p[2]}% / {p[3]}% | "
            + " | ".join(f"{x}%" for x in gates)
            + " |"
        )
    return out


def controls_table(g: Grid) -> list[str]:
    """What tells information from noise, and the confounds: beside every alignment number."""
    out = [
        "| policy (B=3) | agent_0 SR | ΣΔ | firing rate | msg/ep a0 | a0 episodes better / worse than none |",
        "|---|---|---|---|---|---|",
    ]
    for pol in (
        "none",
        "learned",
        "learned+plain",
        "always",
        "always+shuffled",
        "always+noise",
        "random",
        "entropy",
        "reinforce",
    ):
        better = sum(g.values("discordant_better", pol, 3))
        worse = sum(g.values("discordant_worse", pol, 3))
        out.append(
            f"| {pol} | {_pct(g.ci('SR', pol, 3))}% | {_ci(g.ci('sum_delta', pol, 3, 'team'))} | "
            f"{_ci(g.ci('firing_rate', pol, 3, 'team'))} | {_ci(g.ci('messages_per_episode', pol, 3), 2)} | {int(better)} / {int(worse)} |"
        )
    return out


def active_agents_line(cells, split: str) -> str:
    vals = [
        c.steps()["active"].sum(axis=2).mean(axis=0)
        for k, c in cells.items()
        if (k.protocol, k.split, k.policy) == ("closed-loop", split, "baseline")
    ]
    if not vals:
        return ""
    t = min(len(v) for v in vals)
    mean = np.mean([v[:t] for v in vals], axis=0)
    return "Mean agents still active at step t (of 2): " + ", ".join(
        f"t={i}: {x:.2f}" for i, x in enumerate(mean[:10])
    )


def write_report(root: Path, outputs: Mapping[str, Any], seconds: float, command: str) -> Path:
    from coopvln_env.io import atomic_write_text

    g = Grid(outputs["rows"], "val_unseen")
    cl = claims(g)
    lines = [
        "# Reproduction of 'Early to Share, Late to Save' (Tables 1-4 and claims)",
        "",
        f"Made by `{command}` in {seconds:.0f} s on world `{outputs['rows'][0]['world'] if outputs['rows'] else '?'}`. "
        "Ours: mean ± 95% t-interval half-width over training seeds (closed loop unless marked). "
        "Alignment (ΣΔ, Δ_t) is against the `baseline` evaluation (same weights, env budget 0).",
        "",
        "## Verdicts",
        "",
        "| claim | verdict | deciding statistic |",
        "|---|---|---|",
    ]
    lines += [f"| {c['claim']} | **{c['verdict']}** | {c['statistic']} |" for c in cl]
    lines += ["", "## Table 1: navigation (agent_0, SR / SPL in %)", "", *table1(g)]
    lines += ["", "## Table 2: firing patterns (learned gate, val_unseen)", "", *table2(g)]
    lines += ["", "## Table 3: cumulative alignment ΣΔ at B = 3", "", *table3(g)]
    lines += [
        "",
        "## Table 4: ΣΔ and per-step firing against budget (learned, val_unseen)",
        "",
        *table4(g, outputs["cells"]),
    ]
    lines += [
        "",
        "## Controls and confounds (val_unseen)",
        "",
        *controls_table(g),
        "",
        active_agents_line(outputs["cells"], "val_unseen"),
    ]
    lines += ["", "## Plots", ""] + [
        f"![{Path(p).stem}](plots/{Path(p).name})" for p in outputs.get("plots", [])
    ]
    lines += ["", "Full per-cell statistics and paired comparisons: summary.md, results.csv, results.json."]
    return atomic_write_text(root / "report.md", "\n".join(lines) + "\n")


def reproduce(
    world: dict[str, Any],
    out_dir: str | Path,
    *,
    quick: bool = False,
    seeds: tuple[int, ...] | None = None,
    execution: Execution | None = None,
    threads: int = 1,
    progress: ProgressCallback | None = None,
) -> Path:
    """Run the grids the paper's tables need (closed loop, then open loop) and write report.md."""
    import time

    from agents.benchmark.benchmark import run_benchmark
    from agents.benchmark.plots import draw_all
    from agents.benchmark.presets import reproduce_specs

    t0 = time.perf_counter()
    execution = execution or Execution()
    specs = reproduce_specs(world, quick=quick, seeds=seeds, threads=threads)
    out_dir = Path(out_dir)
    for spec in specs:
        outputs = run_benchmark(spec, out_dir, execution, progress=progress, plots=False)
    from agents.benchmark.execute import world_of

    outputs["plots"] = draw_all(out_dir, specs[0], outputs, world_of(specs[0]))
    cmd = (
        "coopvln reproduce"
        + (" --quick" if quick else "")
        + (f" --seeds {','.join(map(str, seeds))}" if seeds else "")
    )
    return write_report(out_dir, outputs, time.perf_counter() - t0, cmd)
