"""The gate registry: a name -> builder table, so that adding a gate is one class plus one line.

A builder takes a :class:`GateContext` (what any gate may be built from: the env's budget and
step cap, a seed, and a trained run's calibration and modules) and returns a :class:`Gate`.
Everything that resolves a policy name (``make_gate``, evaluation of a run, the benchmark's
grid, ``coopvln eval --policy``) goes through :data:`GATE_BUILDERS`, so a registered gate is
usable everywhere at once::

    @register_gate("early")
    def _early(ctx: GateContext) -> Gate:
        return EarlyGate(steps=2)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from agents.gating.base import Gate
from agents.gating.heuristics import (
    AlwaysGate,
    EntropyGate,
    GuideOnlyGate,
    LateGate,
    NoneGate,
    RandomGate,
    guide_agents,
)
from agents.gating.learned import DEFAULT_TAU, GateMLP, LearnedGate
from agents.gating.reinforce import ReinforceGate, TalkHead
from coopvln_env.config_fields import check_known_keys
from coopvln_env.errors import ConfigError

GateBuilder = Callable[["GateContext"], Gate]


@dataclass(frozen=True)
class GateContext:
    """What a gate may be built from.

    Attributes:
        budget: B per agent and episode (None = unlimited).
        max_steps: the environment's step cap.
        stop_index: the STOP move index K.
        num_agents: N, agents per episode.
        instruction_access: the env variant (who observes the instruction), for ``guide-only``.
        seed: seed of a gate's own generator.
        hidden_dim: width of h(t), for a fresh (untrained) learned or REINFORCE gate.
        rate: a firing rate, or one per agent: the random gates' (``random``: per agent, matched
            on the evaluated split; ``random@team``: the run's calibrated team rate on train).
        threshold: an entropy threshold in nats (the entropy gate; its calibrated value in a run).
        tau: the learned gate's decision threshold.
        mlp: a trained hindsight GateMLP (``learned``).
        head: a trained REINFORCE TalkHead (``reinforce``).
        greedy: the REINFORCE gate takes the argmax (evaluation) instead of sampling.
    """

    budget: int | None = None
    max_steps: int = 15
    stop_index: int = 15
    num_agents: int = 2
    instruction_access: str = "all"
    seed: int = 0
    hidden_dim: int | None = None
    rate: float | tuple[float, ...] | None = None
    threshold: float | None = None
    tau: float = DEFAULT_TAU
    mlp: GateMLP | None = None
    head: TalkHead | None = None
    greedy: bool = True


GATE_BUILDERS: dict[str, GateBuilder] = {}


def register_gate(name: str) -> Callable[[GateBuilder], GateBuilder]:
    """Decorator: make ``builder`` the gate called ``name`` (a second registration is an error)."""

    def add(builder: GateBuilder) -> GateBuilder:
        if name in GATE_BUILDERS:
            raise ConfigError(f"a gate named {name!r} is registered already")
        if not name or "+" in name:
            raise ConfigError(
                f"gate name {name!r}: must be non-empty and free of '+' (the benchmark's control marker)"
            )
        GATE_BUILDERS[name] = builder
        return builder

    return add


def gate_names() -> tuple[str, ...]:
    """Every registered gate, built-in ones first."""
    return tuple(GATE_BUILDERS)


def make_gate(name: str, **context: object) -> Gate:
    """Build the gate ``name`` from :class:`GateContext` fields given as keywords.

    Raises:
        ConfigError: unknown name, unknown keyword, or a missing required field.
    """
    if name not in GATE_BUILDERS:
        raise ConfigError(f"unknown gate {name!r}; choose one of {gate_names()}")
    check_known_keys("make_gate", context, (f.name for f in dataclasses.fields(GateContext)))
    return GATE_BUILDERS[name](GateContext(**context))  # type: ignore[arg-type]


# ------------------------------------------------------------------ the built-in gates
@register_gate("learned")
def _learned(ctx: GateContext) -> Gate:
    if ctx.mlp is None and ctx.hidden_dim is None:
        raise ConfigError("the learned gate needs a trained mlp or, for a fresh one, hidden_dim")
    return LearnedGate(ctx.mlp if ctx.mlp is not None else GateMLP(ctx.hidden_dim), tau=ctx.tau)


@register_gate("random")
def _random(ctx: GateContext) -> Gate:
    if ctx.rate is None:
        raise ConfigError("the random gate needs its firing rate (rate=..., one or one per agent)")
    return RandomGate(ctx.rate, seed=ctx.seed)


@register_gate("entropy")
def _entropy(ctx: GateContext) -> Gate:
    return EntropyGate(ctx.threshold if ctx.threshold is not None else 1.0)


@register_gate("always")
def _always(ctx: GateContext) -> Gate:
    return AlwaysGate()


@register_gate("none")
def _none(ctx: GateContext) -> Gate:
    return NoneGate()


@register_gate("late")
def _late(ctx: GateContext) -> Gate:
    return LateGate(ctx.max_steps, ctx.budget, stop_index=ctx.stop_index)


@register_gate("reinforce")
def _reinforce(ctx: GateContext) -> Gate:
    if ctx.head is None and ctx.hidden_dim is None:
        raise ConfigError("the reinforce gate needs a trained head or, for a fresh one, hidden_dim")
    head = ctx.head if ctx.head is not None else TalkHead(ctx.hidden_dim)
    return ReinforceGate(head, greedy=ctx.greedy, seed=ctx.seed)


# Fair baselines (beside the paper's): who sends, and the team-matched random gate.
@register_gate("random@team")
def _random_team(ctx: GateContext) -> Gate:
    """The same gate; evaluation gives it the run's one team rate, calibrated on train."""
    if ctx.rate is None:
        raise ConfigError("the random@team gate needs its firing rate (rate=...)")
    return RandomGate(ctx.rate, seed=ctx.seed)


@register_gate("guide-only")
def _guide_only(ctx: GateContext) -> Gate:
    return GuideOnlyGate(guide_agents(ctx.instruction_access, ctx.num_agents), ctx.num_agents)
