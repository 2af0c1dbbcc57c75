"""Communication gates: learned (hindsight), random, entropy, always, none, late, reinforce.

All gates share :class:`Gate` (``gate(GateInputs) -> send``), work on any leading batch shape
((E, N) for the vectorized core, (N,) for one env) and never send beyond the budget or the
send mask. :func:`make_gate` builds one by name.
"""

from __future__ import annotations

from typing import Any

from agents.gating.base import Gate, GateInputs, enforce_budget
from agents.gating.heuristics import AlwaysGate, EntropyGate, LateGate, NoneGate, RandomGate
from agents.gating.learned import DEFAULT_TAU, GateMLP, LearnedGate
from agents.gating.reinforce import ReinforceGate, TalkHead, discounted_returns, reinforce_loss
from coopvln_env.errors import ConfigError

GATE_NAMES = ("learned", "random", "entropy", "always", "none", "late", "reinforce")


def make_gate(
    name: str,
    *,
    hidden_dim: int | None = None,
    budget: int | None = None,
    max_steps: int = 15,
    stop_index: int = 15,
    rate: float | None = None,
    threshold: float | None = None,
    tau: float = DEFAULT_TAU,
    seed: int = 0,
    mlp: GateMLP | None = None,
    head: TalkHead | None = None,
    greedy: bool = True,
    **unused: Any,
) -> Gate:
    """Build a gate by name.

    Args:
        name: one of :data:`GATE_NAMES`.
        hidden_dim: width of h(t) (a fresh learned/reinforce gate needs it).
        budget: B per agent and episode (None = unlimited); the late gate's window.
        max_steps: the environment's step cap (late gate).
        stop_index: the STOP move index K (late gate).
        rate: firing rate of the random gate (required for it).
        threshold: entropy threshold of the entropy gate (default 1.0 nats if None).
        tau: the learned gate's threshold.
        seed: seed of the random and reinforce gates' generators.
        mlp: a trained GateMLP for ``learned`` (else a fresh, untrained one).
        head: a trained TalkHead for ``reinforce`` (else a fresh one).
        greedy: the reinforce gate takes the argmax (evaluation) instead of sampling.

    Raises:
        ConfigError: unknown name, unknown extra keyword, or a missing required argument.
    """
    if unused:
        raise ConfigError(f"make_gate got unknown arguments {sorted(unused)}")
    if name == "none":
        return NoneGate()
    if name == "always":
        return AlwaysGate()
    if name == "random":
        if rate is None:
            raise ConfigError("the random gate needs its firing rate (rate=...)")
        return RandomGate(rate, seed=seed)
    if name == "entropy":
        return EntropyGate(threshold if threshold is not None else 1.0)
    if name == "late":
        return LateGate(max_steps, budget, stop_index=stop_index)
    if name == "learned":
        if mlp is None:
            if hidden_dim is None:
                raise ConfigError("a fresh learned gate needs hidden_dim")
            mlp = GateMLP(hidden_dim)
        return LearnedGate(mlp, tau=tau)
    if name == "reinforce":
        if head is None:
            if hidden_dim is None:
                raise ConfigError("a fresh reinforce gate needs hidden_dim")
            head = TalkHead(hidden_dim)
        return ReinforceGate(head, greedy=greedy, seed=seed)
    raise ConfigError(f"unknown gate {name!r}; choose one of {GATE_NAMES}")


__all__ = [
    "DEFAULT_TAU",
    "GATE_NAMES",
    "AlwaysGate",
    "EntropyGate",
    "Gate",
    "GateInputs",
    "GateMLP",
    "LateGate",
    "LearnedGate",
    "NoneGate",
    "RandomGate",
    "ReinforceGate",
    "TalkHead",
    "discounted_returns",
    "enforce_budget",
    "make_gate",
    "reinforce_loss",
]
