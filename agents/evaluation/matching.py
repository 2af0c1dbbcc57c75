"""The ``random`` baseline matched on the evaluated split, per agent.

A learned gate may win by *who* it makes talk rather than *when* (docs/variants.md: under
``split`` the guide sends three times as often as its partner). So ``random`` is matched to the
learned gate agent by agent, on the split and at the budget it is evaluated on: agent k fires
with its own probability ``rate[k]`` at each eligible step, chosen so that it realises the
learned gate's agent_k messages per episode on the same episodes. ``random@team`` keeps the
paper's matching (one rate for the team, measured on training episodes: ``gate_stats.json``).

The realised count of a rate is only known by running the split (messages change trajectories,
and a spent budget stops the draws), so :func:`match_rates` iterates on it with a fixed seed:
multiplicative (fixed-point) steps, then secant steps once a rate has two measurements, until
every agent is within :data:`MATCH_TOLERANCE` of its target (at most :data:`MAX_ROUNDS`
evaluations). The evaluation of the last round is the result, so nothing is run twice.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

MATCH_TOLERANCE = 0.05
"""Relative distance to the target at which the iteration stops (the guarantee asked is 10%)."""
MAX_ROUNDS = 8
"""Evaluations of the random gate at most, per matching."""


@dataclass
class Matching:
    """The outcome of :func:`match_rates`.

    Attributes:
        rates: (N,) the firing probability per agent.
        target: (N,) the learned gate's messages per episode per agent.
        realised: (N,) the random gate's at ``rates``.
        rounds: random-gate evaluations run.
        result: what the last ``measure`` call returned for ``rates`` (the evaluation itself).
        history: ``(rates, realised)`` of every round.
    """

    rates: tuple[float, ...]
    target: tuple[float, ...]
    realised: tuple[float, ...]
    rounds: int
    result: Any = field(repr=False, default=None)
    history: list[tuple[tuple[float, ...], tuple[float, ...]]] = field(default_factory=list)

    def relative_error(self) -> tuple[float | None, ...]:
        """Per agent |realised - target| / target (0 where both are 0; None for a zero target missed)."""
        return tuple(
            abs(r - t) / t if t > 0 else (0.0 if r == 0 else None) for r, t in zip(self.realised, self.target)
        )

    def to_json(self, agents: list[str]) -> dict[str, Any]:
        """The JSON block evaluation outputs carry under ``"matching"``."""
        return {
            "matched_to": "learned gate's messages per episode, per agent, on this split and budget",
            "rate": dict(zip(agents, self.rates)),
            "target_messages_per_episode": dict(zip(agents, self.target)),
            "messages_per_episode": dict(zip(agents, self.realised)),
            "relative_error": dict(zip(agents, self.relative_error())),
            "rounds": self.rounds,
            "history": [{"rate": list(r), "messages_per_episode": list(m)} for r, m in self.history],
        }


def match_rates(
    measure: Callable[[tuple[float, ...]], tuple[Any, np.ndarray]],
    target: np.ndarray,
    start: np.ndarray,
    episodes: int,
    *,
    tolerance: float = MATCH_TOLERANCE,
    rounds: int = MAX_ROUNDS,
) -> Matching:
    """Per-agent rates whose realised messages per episode match ``target``.

    Args:
        measure: ``rates -> (result, realised)``: evaluate the random gate at ``rates`` (N,)
            and return its evaluation and (N,) messages per episode per agent; deterministic
            (a fixed seed), so that a rate is worth measuring once.
        target: (N,) the messages per episode to match.
        start: (N,) the first rates (e.g. the learned gate's messages per active step).
        episodes: P, the episodes each measurement averages over: an agent is also matched
            when it is within one message of the P episodes' total.
        tolerance: the relative distance at which an agent is matched.
        rounds: evaluations at most; the best round (smallest worst relative error) is kept.

    Returns:
        The :class:`Matching` of the best round.
    """
    target = np.asarray(target, dtype=np.float64)
    rates = np.where(target > 0, np.clip(np.asarray(start, dtype=np.float64), 0.0, 1.0), 0.0)
    slack = np.maximum(tolerance * target, 1.0 / max(episodes, 1))
    history: list[tuple[np.ndarray, np.ndarray]] = []
    best: tuple[float, Matching] | None = None
    for i in range(rounds):
        result, got = measure(tuple(float(r) for r in rates))
        got = np.asarray(got, dtype=np.float64)
        history.append((rates.copy(), got))
        score = float(np.max(np.abs(got - target) / slack)) if len(target) else 0.0
        matching = Matching(
            tuple(map(float, rates)),
            tuple(map(float, target)),
            tuple(map(float, got)),
            rounds=i + 1,
            result=result,
        )
        if best is None or score < best[0]:
            best = (score, matching)
        if score <= 1.0:
            break
        step = _next_rates(history, target, slack)
        if np.array_equal(step, rates):
            break  # every unmatched agent is saturated (rate 1 still sends too few)
        rates = step
    assert best is not None
    out = best[1]
    out.history = [(tuple(map(float, r)), tuple(map(float, m))) for r, m in history]
    return out


def _next_rates(
    history: list[tuple[np.ndarray, np.ndarray]], target: np.ndarray, slack: np.ndarray
) -> np.ndarray:
    """One step per unmatched agent: secant through its last two rates, else multiplicative."""
    rates, got = history[-1]
    out = rates.copy()
    for k in np.flatnonzero(np.abs(got - target) > slack):
        if target[k] <= 0:
            out[k] = 0.0
            continue
        guess = math.nan
        for r_prev, m_prev in reversed(history[:-1]):
            if r_prev[k] != rates[k]:
                slope = (got[k] - m_prev[k]) / (rates[k] - r_prev[k])
                if slope > 0:
                    guess = rates[k] + (target[k] - got[k]) / slope
                break
        if not math.isfinite(guess) or guess <= 0:
            # Fixed point r <- r * target / realised: from below it never overshoots while the
            # realised count is concave in the rate (the budget saturates it).
            guess = rates[k] * target[k] / got[k] if got[k] > 0 else max(2 * rates[k], 1e-3)
        out[k] = min(max(guess, 0.0), 1.0)
    return out
