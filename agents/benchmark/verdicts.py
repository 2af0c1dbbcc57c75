"""Four-outcome verdicts on a claim's parts, with one decision rule (this module is its home).

A claim is split into *parts*: one estimand each, given by its per-seed values (a metric, or
the per-seed paired differences), and one claimed statement about it: ``greater`` (above
``bound``), ``less`` (below ``bound``) or ``within`` (inside +-``margin``). Each part gets

- its 95% Student-t interval over seeds and, from the same t distribution, the two-sided
  p-value of the claimed statement (one-sample t-test against ``bound``; for ``within`` the
  TOST p and the p against the nearer margin) and, where the paper gives the estimand on the
  same scale, the p against the paper's value (a minimum-effect test);
- Holm's correction over the *family*: every p-value of every part the report decides with;
- the minimum detectable effect at its n (paired t-test, alpha 0.05, power 0.8, observed sd).

**Decision rule** (only the Holm-adjusted p decides; the printed CIs are per test):

1. *reproduced*: the claimed statement's adjusted p < 0.05 with the estimate on the claimed
   side (for ``within``: the TOST p < 0.05);
2. *not reproduced*: the adjusted p < 0.05 with the estimate on the opposite side (``within``:
   significantly outside the margin);
3. *paper's effect excluded*: neither, but the paper's value is rejected (adjusted p < 0.05);
4. *inconclusive* otherwise. With n < 2 seeds or identical values in every seed (a zero-width
   interval) no test exists: *inconclusive (degenerate: ...)*, never a decided verdict.

Parts combine into the claim's verdict: all reproduced -> reproduced; else any not reproduced
-> not reproduced; else any paper's effect excluded -> paper's effect excluded; else
inconclusive (naming a degenerate part if there is one). A part that cannot be measured
(no rows) or is not assessed (its reason given) does not decide.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from agents.benchmark import statistics as st
from agents.benchmark.aggregate import t_interval

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
PAPER_EXCLUDED = "paper's effect excluded"
INCONCLUSIVE = "inconclusive"
NOT_MEASURED = "n/a"
DECIDED = (REPRODUCED, NOT_REPRODUCED, PAPER_EXCLUDED)

DECISION_RULE = (
    "Each claim is split into parts; each part's claimed statement and, where the paper gives it on "
    "the same scale, the paper's value are tested (two-sided one-sample t-tests over seeds of the "
    "per-seed values or paired differences; TOST for equivalence). The Holm-adjusted p-value over "
    "all tests of this table decides, at 0.05: **reproduced** (claimed side), **not reproduced** "
    "(opposite side), **paper's effect excluded** (neither, but the paper's value is rejected: a "
    "minimum-effect test), else **inconclusive**; with n < 2 or identical seeds no test exists "
    "(*degenerate*). Intervals are 95% Student-t over seeds, unadjusted. MDE: the smallest true "
    "difference the paired t-test detects at this n (alpha 0.05, power 0.8, observed sd)."
)

Claimed = Literal["greater", "less", "within"]


@dataclass(frozen=True)
class Part:
    """One tested statement of a claim."""

    label: str
    values: tuple[float, ...]
    claimed: Claimed = "greater"
    bound: float = 0.0
    paper: float | None = None
    margin: float | None = None
    skip: str = ""  # why the part is not assessed (then it does not decide)
    extra: str = ""  # printed after the statistic (e.g. a bootstrap interval)


@dataclass
class Assessed:
    """A part with its tests, adjusted p-values and verdict."""

    part: Part
    ci: dict[str, float]
    tests: dict[str, float] = field(default_factory=dict)  # raw two-sided p per test name
    adjusted: dict[str, float] = field(default_factory=dict)
    mde: float = math.nan
    degenerate: str = ""
    verdict: str = INCONCLUSIVE


def _values(part: Part) -> np.ndarray:
    x = np.asarray(part.values, dtype=np.float64)
    return x[np.isfinite(x)]


def _raw_tests(part: Part, x: np.ndarray) -> dict[str, float]:
    out: dict[str, float] = {}
    if part.claimed == "within":
        m = part.margin if part.margin is not None else math.nan
        out["equivalence"] = st.equivalence_p(x, m)
        nearer = m if x.mean() >= 0 else -m
        out["outside"] = st.ttest_against(x, nearer) if math.isfinite(m) else math.nan
    else:
        out["claim"] = st.ttest_against(x, part.bound)
    if part.paper is not None:
        out["paper"] = st.ttest_against(x, part.paper)
    return out


def _degenerate(x: np.ndarray) -> str:
    if x.size < 2:
        return f"n = {x.size} seed{'s' if x.size != 1 else ''}"
    if np.ptp(x) == 0:
        return f"identical value {x[0]:.3g} in all {x.size} seeds, a zero-width interval"
    return ""


def assess(parts: Sequence[Part]) -> list[Assessed]:
    """Test every part, Holm-correct over all of their tests together, and give each a verdict."""
    out = []
    for p in parts:
        x = _values(p)
        a = Assessed(p, t_interval(x))
        if p.skip or x.size == 0:
            a.verdict = NOT_MEASURED
        else:
            a.degenerate = _degenerate(x)
            if not a.degenerate:
                a.tests = _raw_tests(p, x)
                a.mde = st.minimum_detectable_effect(a.ci["sd"], int(x.size))
        out.append(a)
    flat = [(i, k, v) for i, a in enumerate(out) for k, v in a.tests.items()]
    adj = st.holm([v for _, _, v in flat])
    for (i, k, _), q in zip(flat, adj):
        out[i].adjusted[k] = q
    for a in out:
        if a.verdict != NOT_MEASURED:
            a.verdict = _part_verdict(a)
    return out


def _significant(a: Assessed, test: str) -> bool:
    q = a.adjusted.get(test, math.nan)
    return math.isfinite(q) and q < st.ALPHA


def _part_verdict(a: Assessed) -> str:
    if a.degenerate:
        return f"{INCONCLUSIVE} (degenerate: {a.degenerate})"
    p, mean = a.part, a.ci["mean"]
    if p.claimed == "within":
        if _significant(a, "equivalence"):
            return REPRODUCED
        if _significant(a, "outside"):
            return NOT_REPRODUCED
    elif _significant(a, "claim"):
        above = mean > p.bound
        return REPRODUCED if above == (p.claimed == "greater") else NOT_REPRODUCED
    if _significant(a, "paper"):
        return PAPER_EXCLUDED
    return INCONCLUSIVE


def combine(assessed: Sequence[Assessed]) -> str:
    """The claim's verdict from its parts' (see the module docstring)."""
    vs = [a for a in assessed if a.verdict != NOT_MEASURED]
    if not vs:
        return NOT_MEASURED
    if all(a.verdict == REPRODUCED for a in vs):
        if len(vs) < len(assessed) and any(not a.part.skip for a in assessed if a.verdict == NOT_MEASURED):
            return f"{INCONCLUSIVE} (not every part measured)"
        return REPRODUCED
    for v in (NOT_REPRODUCED, PAPER_EXCLUDED):
        if any(a.verdict == v for a in vs):
            return v
    deg = [a for a in vs if a.degenerate]
    if deg:
        return f"{INCONCLUSIVE} (degenerate: {deg[0].part.label}: {deg[0].degenerate})"
    return INCONCLUSIVE


def _p(p: float) -> str:
    return "—" if not math.isfinite(p) else f"{p:.4f}" if p >= 1e-4 else f"{p:.1e}"


def describe(a: Assessed) -> str:
    """One part as text: estimate, interval, the statement tested, p (raw / Holm), paper's value."""
    p, ci = a.part, a.ci
    if p.skip:
        return f"{p.label}: not assessed ({p.skip})"
    if ci["n"] == 0:
        return f"{p.label}: not measured"
    if a.degenerate:
        return f"{p.label}: {ci['mean']:+.3f} (degenerate: {a.degenerate})"
    s = f"{p.label}: {ci['mean']:+.3f} [{ci['lo']:+.3f}, {ci['hi']:+.3f}]"
    if p.claimed == "within":
        s += f", within ±{p.margin:.4f}? TOST p {_p(a.tests['equivalence'])} (Holm {_p(a.adjusted['equivalence'])})"
    else:
        rel = ">" if p.claimed == "greater" else "<"
        q = a.tests["claim"]
        s += f", {rel} {p.bound:g}? p {_p(q)} (Holm {_p(a.adjusted['claim'])})"
        if math.isfinite(q) and abs(q - st.ALPHA) < 1e-3:
            s += " [at the 0.05 boundary]"
    if p.paper is not None:
        s += f"; paper {p.paper:+.3f}: p {_p(a.tests['paper'])} (Holm {_p(a.adjusted['paper'])})"
    if p.extra:
        s += f"; {p.extra}"
    return s


def mde_text(a: Assessed) -> str:
    if a.part.skip or a.ci["n"] == 0:
        return ""
    if not math.isfinite(a.mde):
        return f"{a.part.label}: — (n = {a.ci['n']})"
    return f"{a.part.label}: {a.mde:.3f} (n = {a.ci['n']})"


def summary(assessed: Sequence[Assessed]) -> dict[str, Any]:
    """A JSON-ready record of the parts (for results.json and the tests)."""
    return {
        "parts": [
            {
                "label": a.part.label,
                "claimed": a.part.claimed,
                "bound": a.part.bound,
                "margin": a.part.margin,
                "paper": a.part.paper,
                "verdict": a.verdict,
                "ci": a.ci,
                "p": a.tests,
                "p_holm": a.adjusted,
                "mde": a.mde,
                "degenerate": a.degenerate,
                "skip": a.part.skip,
            }
            for a in assessed
        ]
    }
