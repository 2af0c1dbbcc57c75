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

from agents.benchmark import statistics as st
from agents.benchmark.aggregate import paired_over_seeds, t_interval
from agents.benchmark.execute import Execution, ProgressCallback
from agents.benchmark.spec import budget_label
from agents.benchmark.verdicts import (  # noqa: F401  (the verdict names are report's API)
    DECISION_RULE,
    INCONCLUSIVE,
    NOT_MEASURED,
    NOT_REPRODUCED,
    PAPER_EXCLUDED,
    REPRODUCED,
    Part,
    assess,
    combine,
    describe,
    mde_text,
    summary,
)

logger = logging.getLogger(__name__)

NEAR_ZERO_FIRING = 0.10
"""Firing "near zero" in the paper's Gate@t profile: below 10% of active agent-steps (paper: 1.5-3.8%)."""
EQUIVALENCE_SHARE = 0.2
"""learned ≈ always: within 20% of the paper's ΣΔ of `always` (0.078, val_unseen), not of ours (≈ 0)."""
PAPER_DELTA5_LEARNED_MINUS_RANDOM = 0.014
"""Δ_5 learned − random at B = 3, as quoted from the paper in issue 21."""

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


def _ci(ci: Mapping[str, float] | None, digits: int = 3, scale: float = 1.0) -> str:
    """mean ± half-width; ``(n=k)`` where fewer seeds than the grid's contribute (``seeds_total``)."""
    if not ci or not math.isfinite(ci.get("mean", math.nan)):
        return "—"
    m, h = ci["mean"] * scale, ci.get("half_width", math.nan) * scale
    s = f"{m:.{digits}f} ± {h:.{digits}f}" if math.isfinite(h) else f"{m:.{digits}f}"
    total = ci.get("seeds_total")
    return s + (f" (n={ci['n']})" if total and ci.get("n", total) < total else "")


class Grid:
    """Row look-ups over the benchmark's rows, for one protocol (closed loop unless told otherwise).

    ``cells`` (optional) give the per-step and per-episode records (Gate@t, the seeds x
    episodes bootstrap); in the open loop ``SR`` reads the ``SR_proxy`` column.
    """

    def __init__(
        self,
        rows: Sequence[Mapping[str, Any]],
        split: str,
        protocol: str = "closed-loop",
        cells: Mapping[Any, Any] | None = None,
    ):
        self.rows = list(rows)
        self.split = split
        self.protocol = protocol
        self.cells = cells or {}
        self.seeds = sorted({r["seed"] for r in self.rows if r.get("protocol") == protocol})

    def metric(self, metric: str) -> str:
        return "SR_proxy" if metric == "SR" and self.protocol == "open-loop" else metric

    def sel(self, policy: str, budget: int | None, agent: str = "agent_0", **kw: Any) -> dict[str, Any]:
        return {
            "protocol": kw.get("protocol", self.protocol),
            "split": kw.get("split", self.split),
            "policy": policy,
            "budget": budget_label(budget),
            "agent": agent,
        }

    def per_seed(self, metric: str, policy: str, budget: int | None, agent: str = "agent_0", **kw) -> dict:
        s = self.sel(policy, budget, agent, **kw)
        m = self.metric(metric) if "protocol" not in kw else metric
        return {
            r["seed"]: float(r[m])
            for r in self.rows
            if all(r.get(k) == v for k, v in s.items())
            and isinstance(r.get(m), (int, float))
            and math.isfinite(r[m])
        }

    def values(
        self, metric: str, policy: str, budget: int | None, agent: str = "agent_0", **kw
    ) -> list[float]:
        return list(self.per_seed(metric, policy, budget, agent, **kw).values())

    def ci(self, metric: str, policy: str, budget: int | None, agent: str = "agent_0", **kw) -> dict:
        return {
            **t_interval(self.values(metric, policy, budget, agent, **kw)),
            "seeds_total": len(self.seeds),
        }

    def diff_values(
        self, metric: str, a: tuple, b: tuple, agent: str = "agent_0", metric_b: str | None = None
    ):
        """Per-seed paired differences: a, b are (policy, budget); ``metric_b`` for two metrics."""
        xa = self.per_seed(metric, a[0], a[1], agent)
        xb = self.per_seed(metric_b or metric, b[0], b[1], agent)
        return tuple(xa[s] - xb[s] for s in sorted(set(xa) & set(xb)))

    def diff(self, metric: str, a: tuple, b: tuple, agent: str = "agent_0", **kw) -> dict:
        """Paired over seeds: a, b are (policy, budget)."""
        return paired_over_seeds(
            self.rows, self.metric(metric), self.sel(*a, agent, **kw), self.sel(*b, agent, **kw)
        )["diff"]

    def gate_values(self, budget: int | None, t: int) -> tuple[float, ...]:
        """Per-seed Gate@(t+1) of the learned gate (needs the cells)."""
        return tuple(_gate_values(self.cells, self.split, budget, t, self.protocol))

    def episode_diffs(self, a: tuple, b: tuple, agent: str = "agent_0") -> np.ndarray | None:
        """(seeds, episodes) paired per-episode success differences a − b (needs the cells);
        ``agent="team"``: of the mean success over the agents, as the team rows are."""
        out = []
        for seed in self.seeds:
            ca, cb = (self._cell(pol, bud, seed) for pol, bud in (a, b))
            if ca is None or cb is None:
                continue
            ea, eb = ca.episodes(), cb.episodes()
            if "success" not in ea or "success" not in eb:
                continue
            if agent == "team":
                sa, sb = ea["success"].mean(axis=1), eb["success"].mean(axis=1)
            else:
                i = ca.meta["agents"].index(agent)
                sa, sb = ea["success"][:, i], eb["success"][:, i]
            ia = dict(zip(ea["episode_index"].tolist(), sa))
            ib = dict(zip(eb["episode_index"].tolist(), sb))
            common = sorted(set(ia) & set(ib))
            out.append([ia[e] - ib[e] for e in common])
        if not out or len({len(r) for r in out}) != 1:
            return None
        return np.asarray(out, dtype=np.float64)

    def _cell(self, policy: str, budget: int | None, seed: int):
        for k, c in self.cells.items():
            if (k.protocol, k.split, k.policy, k.budget, k.seed) == (
                self.protocol,
                self.split,
                policy,
                budget,
                seed,
            ):
                return c
        return None


def _gate_values(cells, split: str, budget: int | None, t: int, protocol: str = "closed-loop") -> list[float]:
    """Per-seed firing rate of the learned gate at step index t (0-based), pooled over agents."""
    vals = []
    for k, c in sorted(cells.items(), key=lambda kc: kc[0].seed):
        if (k.protocol, k.split, k.policy, k.budget) == (protocol, split, "learned", budget):
            s = c.steps()
            if "active" not in s or s["active"].shape[1] <= t:
                continue
            act = s["active"].astype(bool)[:, t]
            snd = s["send"].astype(bool)[:, t] & act
            vals.append(float(snd.sum() / max(act.sum(), 1)))
    return vals


def _gate_at(cells, split: str, budget: int | None, t: int) -> dict:
    """Firing rate of the learned gate at step index t (0-based), t-interval over seeds."""
    return t_interval(_gate_values(cells, split, budget, t))


def _messages_carry_nothing(g: Grid) -> str:
    """The controls' reading: '' unless shuffled / noise messages do as well as real ones.

    Real messages carry something when `always` beats `always+shuffled` or `always+noise` at
    B = 3 on ΣΔ or agent_0 SR with an (unadjusted) 95% interval above 0; otherwise, where the
    controls were run, nothing detectable travels in the messages.
    """
    found, shown = False, []
    for ctrl in ("always+shuffled", "always+noise"):
        for metric, agent in (("sum_delta", "team"), ("SR", "agent_0")):
            ci = t_interval(g.diff_values(metric, ("always", 3), (ctrl, 3), agent))
            if ci["n"] < 2:
                continue
            found = True
            if math.isfinite(ci["lo"]) and ci["lo"] > 0:
                return ""
            shown.append(f"{metric} always − {ctrl}: {_ci(ci)}")
    if not found:
        return ""
    return (
        "trivial: the shuffled / noise controls show messages carry nothing detectable ("
        + "; ".join(shown)
        + ")"
    )


TRIVIAL_UNDER_EMPTY_MESSAGES = (4, 6, 7)
"""Claims (0-based) that follow from messages carrying nothing: learned ≈ always, SR not improved,
hindsight vs REINFORCE on SR."""


def claim_parts(g: Grid) -> list[tuple[str, list[Part]]]:
    """The paper's eight claims, each as the parts that decide it (see agents.benchmark.verdicts)."""
    out: list[tuple[str, list[Part]]] = []
    team = "team"

    early = [
        Part(
            f"share of sends in steps 0-2, B={b}",
            tuple(g.values("share_steps_0_2", "learned", b, team)),
            "greater",
            0.5,
            paper=PAPER_TABLE2[b][0] / 100,
        )
        for b in (1, 3, 5)
    ]
    early.append(
        Part(
            "share 0-2 learned − random, B=3",
            g.diff_values("share_steps_0_2", ("learned", 3), ("random", 3), team),
        )
    )
    early.append(Part("Gate@1, B=3", g.gate_values(3, 0), "greater", 0.5, paper=PAPER_TABLE4[3][1] / 100))
    early.append(
        Part(
            "Gate@3, B=3 (near zero in the paper)",
            g.gate_values(3, 2),
            "less",
            NEAR_ZERO_FIRING,
            paper=PAPER_TABLE4[3][3] / 100,
        )
    )
    early.append(
        Part(
            "share of sends in steps 3-6, B=3",
            tuple(g.values("share_steps_3_6", "learned", 3, team)),
            "less",
            NEAR_ZERO_FIRING,
            paper=PAPER_TABLE2[3][1] / 100,
        )
    )
    out.append(
        (
            "Early concentration of firing (most sends in steps 0-2, more than a matched-rate random "
            "gate, and the paper's Gate@t profile: near-zero firing from step 3)",
            early,
        )
    )
    out.append(
        (
            "Higher confidence at send than at (eligible) no-send steps",
            [
                Part(
                    "confidence send − eligible no-send, learned, B=3",
                    g.diff_values(
                        "confidence_send", ("learned", 3), ("learned", 3), team, "confidence_no_send_eligible"
                    ),
                    paper=PAPER_TABLE2[3][2] - PAPER_TABLE2[3][3],
                )
            ],
        )
    )
    t3 = {pol: v[1] for pol, v in PAPER_TABLE3.items()}
    out.append(
        (
            "learned > random > entropy on ΣΔ at B=3",
            [
                Part(
                    "ΣΔ learned − random",
                    g.diff_values("sum_delta", ("learned", 3), ("random", 3), team),
                    paper=t3["learned"] - t3["random"],
                ),
                Part(
                    "ΣΔ random − entropy",
                    g.diff_values("sum_delta", ("random", 3), ("entropy", 3), team),
                    paper=t3["random"] - t3["entropy"],
                ),
            ],
        )
    )
    rise_values = g.diff_values("sum_delta", ("learned", 3), ("learned", 1), team)
    rise = t_interval(rise_values)
    rose = math.isfinite(rise["lo"]) and rise["lo"] > 0
    out.append(
        (
            "Alignment rises from B=1 to B=3 and saturates (B=5 ≈ B=3)",
            [
                Part(
                    "ΣΔ(B=3) − ΣΔ(B=1)",
                    rise_values,
                    paper=PAPER_TABLE4[3][0] - PAPER_TABLE4[1][0],
                ),
                Part(
                    "ΣΔ(B=5) − ΣΔ(B=3), within half the rise",
                    g.diff_values("sum_delta", ("learned", 5), ("learned", 3), team),
                    "within",
                    margin=rise["mean"] / 2 if rose else None,
                    paper=PAPER_TABLE4[5][0] - PAPER_TABLE4[3][0],
                    skip=""
                    if rose
                    else "no saturation band: the B=1→3 rise is not above 0"
                    if rise["n"]
                    else "the rise is not measured",
                ),
            ],
        )
    )
    margin = EQUIVALENCE_SHARE * t3["always"]
    out.append(
        (
            "learned ≈ always on ΣΔ at B=3",
            [
                Part(
                    f"ΣΔ learned − always (margin 20% of the paper's always, {t3['always']})",
                    g.diff_values("sum_delta", ("learned", 3), ("always", 3), team),
                    "within",
                    margin=margin,
                    paper=t3["learned"] - t3["always"],
                )
            ],
        )
    )
    out.append(
        (
            "Δ increases along the episode (recurrent propagation: Δ_5 > Δ_1 for the learned gate, "
            "and above random at step 5)",
            [
                Part(
                    "Δ_5 − Δ_1, learned, B=3",
                    g.diff_values("delta_step5", ("learned", 3), ("learned", 3), team, "delta_step1"),
                ),
                Part(
                    "Δ_5 learned − random, B=3",
                    g.diff_values("delta_step5", ("learned", 3), ("random", 3), team),
                    paper=PAPER_DELTA5_LEARNED_MINUS_RANDOM,
                ),
            ],
        )
    )
    p1 = PAPER_TABLE1
    sr_gain = (p1["Hindsight gate (B=3)"][2] - p1["No Comm (B=0)"][2]) / 100
    full_gain = (p1["Full-comm (B=∞)"][2] - p1["No Comm (B=0)"][2]) / 100
    out.append(
        (
            "SR not improved by communication (improvement < 2 SR points)",
            [
                Part(
                    "agent_0 SR learned − none, B=3",
                    g.diff_values("SR", ("learned", 3), ("none", 3)),
                    "less",
                    0.02,
                    paper=round(sr_gain, 4),
                    extra=_episode_ci(g, ("learned", 3), ("none", 3)),
                ),
                Part(
                    "agent_0 SR always − none, B=∞",
                    g.diff_values("SR", ("always", None), ("none", None)),
                    "less",
                    0.02,
                    paper=round(full_gain, 4),
                    extra=_episode_ci(g, ("always", None), ("none", None)),
                ),
            ],
        )
    )
    sd_l, sd_r = g.ci("SR", "learned", 3)["sd"], g.ci("SR", "reinforce", 3)["sd"]
    out.append(
        (
            "Hindsight BCE beats REINFORCE (agent_0 SR at B=3)",
            [
                Part(
                    "agent_0 SR hindsight − REINFORCE",
                    g.diff_values("SR", ("learned", 3), ("reinforce", 3)),
                    extra=f"seed sd {sd_l:.3f} (hindsight) vs {sd_r:.3f} (REINFORCE)"
                    + (f"; {_episode_ci(g, ('learned', 3), ('reinforce', 3))}" if g.cells else ""),
                )
            ],
        )
    )
    return out


def _episode_ci(g: Grid, a: tuple, b: tuple) -> str:
    """The seeds x episodes stratified bootstrap CI of a paired SR difference ('' without cells)."""
    d = g.episode_diffs(a, b)
    if d is None:
        return ""
    r = st.seeds_episodes_mean(d)
    if not math.isfinite(r["lo"]):
        return ""
    return f"seeds × episodes bootstrap [{r['lo']:+.3f}, {r['hi']:+.3f}] ({r['seeds']} × {r['episodes']})"


def claims(g: Grid) -> list[dict[str, Any]]:
    """The paper's eight claims with a four-outcome verdict, the deciding statistics and the MDEs.

    All parts of all claims form one family for Holm's correction (agents.benchmark.verdicts).
    """
    spec = claim_parts(g)
    flat = [p for _, parts in spec for p in parts]
    assessed = assess(flat)
    trivial = _messages_carry_nothing(g)
    out, i = [], 0
    for j, (claim, parts) in enumerate(spec):
        mine = assessed[i : i + len(parts)]
        i += len(parts)
        verdict = combine(mine)
        control = trivial if (j in TRIVIAL_UNDER_EMPTY_MESSAGES and verdict != NOT_MEASURED) else ""
        out.append(
            {
                "claim": claim,
                "verdict": verdict,
                "trivial": bool(control),
                "control": control,
                "statistic": "; ".join(describe(a) for a in mine),
                "mde": "; ".join(t for t in (mde_text(a) for a in mine) if t),
                **summary(mine),
            }
        )
    return out


def _pct(ci: Mapping[str, float]) -> str:
    return _ci(ci, 1, 100.0)


def table1(g: Grid, seen: str = "val_seen") -> list[str]:
    """Table 1: the paper's seen / unseen columns beside ours (``seen`` and the grid's split)."""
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
                _pct(g.ci("SR", pol, b, split=seen)),
                _pct(g.ci("SPL", pol, b, split=seen)),
                _pct(g.ci("SR", pol, b, split=g.split)),
                _pct(g.ci("SPL", pol, b, split=g.split)),
                _pct(g.ci("SR_proxy", opol, ob, split=g.split, protocol="open-loop")),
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


def table3(g: Grid, seen: str = "val_seen") -> list[str]:
    out = [
        f"| Policy | paper val_seen | ours {seen} | paper val_unseen | ours {g.split} |",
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
        ours_seen = _ci(g.ci("sum_delta", pol, 3, "team", split=seen))
        unseen = _ci(g.ci("sum_delta", pol, 3, "team", split=g.split))
        out.append(f"| {pol} | {p[0]} | {ours_seen} | {p[1]} | {unseen} |")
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
        "| policy (B=3) | agent_0 SR | ΣΔ | firing rate | msg/ep a0 | a0 episodes better / worse than its own "
        "no-message baseline | silent in seeds |",
        "|---|---|---|---|---|---|---|",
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
        silent = silent_seeds(g, pol, 3) if pol not in ("none",) else []
        flag = ", ".join(map(str, silent)) + " (degenerate gate: no message)" if silent else "—"
        out.append(
            f"| {pol} | {_pct(g.ci('SR', pol, 3))}% | {_ci(g.ci('sum_delta', pol, 3, 'team'))} | "
            f"{_ci(g.ci('firing_rate', pol, 3, 'team'))} | {_ci(g.ci('messages_per_episode', pol, 3), 2)} | "
            f"{int(better)} / {int(worse)} | {flag} |"
        )
    return out


def silent_seeds(g: Grid, policy: str, budget: int | None) -> list[int]:
    """Seeds whose gate sent no message at all (team) though the budget allowed it."""
    if budget == 0:
        return []
    return sorted(s for s, v in g.per_seed("messages_per_episode", policy, budget, "team").items() if v == 0)


def degenerate_gates_line(g: Grid) -> str:
    """Every gating policy x budget silent in some seed: its firing statistics average silence in."""
    found = []
    pols = sorted({r["policy"] for r in g.rows if r.get("protocol") == g.protocol})
    for pol in pols:
        if pol == "none" or pol.startswith("baseline"):
            continue
        for b in sorted({r["budget"] for r in g.rows if r.get("policy") == pol}):
            bud = None if b == "none" else int(b)
            seeds = silent_seeds(g, pol, bud)
            if seeds:
                found.append(f"{pol} B={b}: seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}")
    if not found:
        return "Degenerate gates (silent in a seed): none."
    return (
        "Degenerate gates (silent in a seed: zero messages; their firing shares are undefined there "
        "and their rates average silence with dense seeds): " + "; ".join(found) + "."
    )


def confidence_by_step_table(cells, split: str, budget: int | None = 3, max_step: int = 8) -> list[str]:
    """Confidence at send vs eligible no-send within each step index (agents.analysis.confidence_at_send)."""
    from agents.analysis import confidence_at_send

    per_t: dict[int, list[dict]] = {}
    for k, c in sorted(cells.items(), key=lambda kc: kc[0].seed):
        if (k.protocol, k.split, k.policy, k.budget) != ("closed-loop", split, "learned", budget):
            continue
        if "confidence" not in c.steps():
            continue
        for e in confidence_at_send({"steps": c.steps()}).get("per_step", []):
            per_t.setdefault(int(e["step"]), []).append({**e, "seed": k.seed})
    if not per_t:
        return []
    out = [
        "| step t | seeds | conf send | conf eligible no-send | send − no-send (t-CI over seeds) | Welch p per seed |",
        "|---|---|---|---|---|---|",
    ]
    for t in sorted(per_t)[: max_step + 1]:
        es = [e for e in per_t[t] if e.get("send") is not None and e.get("no_send_eligible") is not None]
        if not es:
            continue
        send = t_interval([e["send"] for e in es])
        silent = t_interval([e["no_send_eligible"] for e in es])
        d = t_interval([e["send"] - e["no_send_eligible"] for e in es])
        ps = ", ".join("n/a" if not math.isfinite(e.get("p", math.nan)) else f"{e['p']:.3g}" for e in es)
        out.append(f"| {t} | {len(es)} | {_ci(send)} | {_ci(silent)} | {_ci(d)} | {ps} |")
    return out


def robust_table(g: Grid, budget: int | None = 3) -> list[str]:
    """agent_0 SR per policy: mean, IQM and bootstrap CIs (rliable), P(learned > policy)."""
    out = [
        "| policy | n | mean | bootstrap CI over seeds | IQM [CI] | seeds × episodes bootstrap | P(learned > policy) [CI] |",
        "|---|---|---|---|---|---|---|",
    ]
    learned = g.values("SR", "learned", budget)
    for pol in ("none", "learned", "always", "random", "entropy", "reinforce", "learned+plain"):
        x = g.values("SR", pol, budget)
        if not x:
            continue
        bm, q = st.bootstrap_mean(x), st.iqm(x)
        ep = _seeds_episodes(g, pol, budget)
        poi = st.probability_of_improvement(learned, x) if pol != "learned" else None
        out.append(
            f"| {pol} | {len(x)} | {bm['point']:.3f} | {_iv(bm)} | {q['point']:.3f} {_iv(q)} | {ep} | "
            + (f"{poi['point']:.2f} {_iv(poi, 2)}" if poi else "—")
            + " |"
        )
    return out


def _iv(r: Mapping[str, float], digits: int = 3) -> str:
    lo, hi = r.get("lo", math.nan), r.get("hi", math.nan)
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]" if math.isfinite(lo) and math.isfinite(hi) else "n/a"


def _seeds_episodes(g: Grid, policy: str, budget: int | None) -> str:
    per = []
    for seed in g.seeds:
        c = g._cell(policy, budget, seed)
        if c is None or "success" not in c.episodes():
            continue
        per.append(c.episodes()["success"][:, c.meta["agents"].index("agent_0")])
    if not per or len({len(p) for p in per}) != 1:
        return "n/a (no per-episode cells)"
    r = st.seeds_episodes_mean(np.asarray(per))
    return f"{r['point']:.3f} {_iv(r)}"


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


def write_report(
    root: Path,
    outputs: Mapping[str, Any],
    seconds: float,
    command: str,
    *,
    split: str = "val_unseen",
    seen: str = "val_seen",
    header: Sequence[str] = (),
) -> Path:
    """report.md: the verdicts and Tables 1-4 on ``split`` (Table 1's seen columns: ``seen``).

    ``header``: lines put after the first paragraph (a suite's split, seeds and recipe).
    """
    from coopvln_env.io import atomic_write_text

    cells = outputs.get("cells") or {}
    g = Grid(outputs["rows"], split, cells=cells)
    cl = claims(g)
    ol = claims(Grid(outputs["rows"], split, "open-loop", cells=cells))
    lines = [
        "# Reproduction of 'Early to Share, Late to Save' (Tables 1-4 and claims)",
        "",
        f"Made by `{command}` in {seconds:.0f} s on world `{outputs['rows'][0]['world'] if outputs['rows'] else '?'}`. "
        "Ours: mean ± 95% t-interval half-width over training seeds (closed loop unless marked). "
        "Alignment (ΣΔ, Δ_t) is against the `baseline` evaluation (same weights, env budget 0).",
        "",
        *((*header, "") if header else ()),
        "## Verdicts",
        "",
        DECISION_RULE,
        "",
        "| claim | verdict (closed loop) | verdict (open loop) | deciding statistics (closed loop) | MDE at n | control |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {c['claim']} | **{c['verdict']}**{' (trivial)' if c['trivial'] else ''} | {o['verdict']} | "
        f"{c['statistic']} | {c['mde'] or '—'} | {c['control'] or '—'} |"
        for c, o in zip(cl, ol)
    ]
    lines += [
        "",
        "### Open-loop verdicts: statistics",
        "",
        "| claim | verdict | deciding statistics | MDE at n |",
    ]
    lines += ["|---|---|---|---|"]
    lines += [
        f"| {o['claim']} | **{o['verdict']}** | {o['statistic']} | {o['mde'] or '—'} |"
        for o in ol
        if o["verdict"] != NOT_MEASURED
    ]
    lines += [
        "",
        "## Robust aggregates: agent_0 SR at B = 3 (rliable)",
        "",
        f"Stratified bootstrap ({st.BOOTSTRAP_REPS} resamples, seeded), 95% percentile intervals; "
        "IQM = interquartile mean over seeds; the seeds × episodes bootstrap resamples each seed's "
        "episodes and the seeds; P(learned > policy) is rliable's probability of improvement over seeds.",
        "",
        *robust_table(g),
    ]
    lines += ["", "## Table 1: navigation (agent_0, SR / SPL in %)", "", *table1(g, seen)]
    lines += ["", f"## Table 2: firing patterns (learned gate, {split})", "", *table2(g)]
    lines += ["", "## Table 3: cumulative alignment ΣΔ at B = 3", "", *table3(g, seen)]
    lines += [
        "",
        f"## Table 4: ΣΔ and per-step firing against budget (learned, {split})",
        "",
        *table4(g, outputs["cells"]),
    ]
    lines += [
        "",
        f"## Controls and confounds ({split})",
        "",
        *controls_table(g),
        "",
        active_agents_line(outputs["cells"], split),
        "",
        degenerate_gates_line(g),
    ]
    by_step = confidence_by_step_table(cells, split)
    if by_step:
        lines += [
            "",
            f"## Confidence at send, stratified by step (learned, B = 3, {split})",
            "",
            "Within each step index t: the send steps against the eligible no-send steps of that t "
            "(per seed, Welch's t-test, agents.analysis.confidence_at_send); the difference's t-interval over seeds.",
            "",
            *by_step,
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

    from agents.benchmark.benchmark import run_benchmarks
    from agents.benchmark.execute import world_of
    from agents.benchmark.plots import draw_all
    from agents.benchmark.suites import reproduce_specs

    t0 = time.perf_counter()
    specs = reproduce_specs(world, quick=quick, seeds=seeds, threads=threads)
    out_dir = Path(out_dir)
    outputs = run_benchmarks([(spec, out_dir) for spec in specs], execution, progress=progress)[out_dir]

    outputs["plots"] = draw_all(out_dir, specs[0], outputs, world_of(specs[0]))
    cmd = (
        "coopvln reproduce"
        + (" --quick" if quick else "")
        + (f" --seeds {','.join(map(str, seeds))}" if seeds else "")
    )
    return write_report(out_dir, outputs, time.perf_counter() - t0, cmd)
