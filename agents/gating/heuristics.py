"""The baseline gates of the paper's comparison (none, always, random, entropy, late) and guide-only.

Each obeys the budget and the send mask through :class:`agents.gating.base.Gate`; what
differs is *when* they would like to send.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from agents.gating.base import Gate, GateInputs, entropy_of
from coopvln_env.errors import ConfigError, DataError


class NoneGate(Gate):
    """Never communicate (the no-comm condition)."""

    name = "none"

    def _decide(self, x: GateInputs) -> Tensor:
        return torch.zeros_like(x.step)


class AlwaysGate(Gate):
    """Communicate at every step until the budget is spent (the paper's "always"), talk rounds
    included (they are steps in which an agent may send)."""

    name = "always"

    def _decide(self, x: GateInputs) -> Tensor:
        return torch.ones_like(x.step)


class RandomGate(Gate):
    """Fire with probability ``rate`` at each step the budget allows, independently.

    This places the sends at uniformly random steps. With ``rate`` set to the learned gate's
    measured firing rate it is the paper's "random (matched rate)" baseline: one rate for the
    team (``random@team``: the rate per eligible step on training episodes), or one rate per
    agent (``random``: each agent's rate chosen so that it sends as many messages per episode as
    the learned gate's agent does on the evaluated split, ``agents.evaluation.matching``). Draws
    come from its own seeded generator only.

    Args:
        rate: firing probability per eligible step in [0, 1], or one per agent (agent k's is
            ``rate[k]``; the flat batch is agent-minor, B = E*N, as everywhere).
        seed: seed of the gate's generator.
    """

    name = "random"

    def __init__(self, rate: float | Sequence[float], seed: int = 0):
        rates = (float(rate),) if isinstance(rate, (int, float)) else tuple(float(r) for r in rate)
        if not rates or not all(0.0 <= r <= 1.0 for r in rates):
            raise ConfigError(f"RandomGate rate must be in [0, 1] (one, or one per agent), got {rate}")
        self.rate: float | tuple[float, ...] = rates[0] if isinstance(rate, (int, float)) else rates
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)

    def probability(self, x: GateInputs) -> Tensor:
        """(B,) the firing probability of each agent-step of a flat input."""
        if isinstance(self.rate, float):
            return torch.full(x.budget_left.shape, self.rate)
        return torch.tensor(self.rate)[agent_of(x, len(self.rate))]

    def _decide(self, x: GateInputs) -> Tensor:
        u = torch.rand(x.step.shape, generator=self.generator)
        if isinstance(self.rate, float):
            return (u < self.rate).long()
        return (u < self.probability(x)).long()

    def spec(self) -> dict[str, Any]:
        rate = self.rate if isinstance(self.rate, float) else list(self.rate)
        return {"kind": self.name, "rate": rate, "seed": self.seed}


def agent_of(x: GateInputs, num_agents: int) -> Tensor:
    """(B,) the agent index of each row of a flat input (rows are agent-minor: b = env * N + k)."""
    return torch.arange(x.step.shape[0], device=x.step.device) % num_agents


def guide_agents(instruction_access: str, num_agents: int) -> tuple[int, ...]:
    """The agents that hold what their partners lack under ``instruction_access`` (docs/variants.md).

    ``"all"`` (the paper): every agent hears the whole instruction, so every agent is a guide;
    ``"leader"``: agent_0, the only one that hears it; ``"split"``: agent N-1, which hears the last
    sentences, those that name the goal where all stop (agent_0 is the one that must be guided
    there); ``"none"``: nobody knows anything to tell.
    """
    if instruction_access == "all":
        return tuple(range(num_agents))
    if instruction_access == "leader":
        return (0,)
    if instruction_access == "split":
        return (num_agents - 1,)
    if instruction_access == "none":
        return ()
    raise ConfigError(
        f"instruction_access={instruction_access!r}: must be 'all', 'leader', 'split' or 'none'"
    )


class GuideOnlyGate(Gate):
    """The guides send at every step their budget allows (``always``), the other agents never.

    It tells *who* from *when*: a learned gate that wins by making the guide talk is no better
    than this one. Under ``instruction_access="all"`` every agent is a guide, so it is
    ``always``; under ``"none"`` nobody is, so it is ``none`` (see :func:`guide_agents`).

    Args:
        guides: the agent indices that send.
        num_agents: N (rows of the flat batch are agent-minor).
    """

    name = "guide-only"

    def __init__(self, guides: Sequence[int], num_agents: int):
        if any(not 0 <= g < num_agents for g in guides):
            raise ConfigError(f"guide-only: guides {tuple(guides)} must be agent indices below {num_agents}")
        self.guides = tuple(int(g) for g in guides)
        self.num_agents = int(num_agents)

    def _decide(self, x: GateInputs) -> Tensor:
        guide = torch.zeros(self.num_agents, dtype=torch.long)
        guide[list(self.guides)] = 1
        return guide[agent_of(x, self.num_agents).cpu()]

    def spec(self) -> dict[str, Any]:
        return {"kind": self.name, "guides": list(self.guides), "num_agents": self.num_agents}


class EntropyGate(Gate):
    """Fire when the action entropy exceeds a threshold (the uncertainty-recovery heuristic).

    Causal rule: the entropy of the current step's move distribution is compared with a fixed
    threshold, so the decision uses nothing from the future (a "top-B entropy steps of the
    episode" rule would need the whole episode first). The threshold is calibrated so that
    the gate fires at a target rate: :meth:`calibrate` takes entropies observed at eligible
    steps (e.g. on training rollouts) and sets the threshold to their ``1 - rate`` quantile,
    so that it fires at the highest-entropy ``rate`` share of steps, matching the learned
    gate's rate. In a talk round the only legal move is the no-op, so the entropy is 0 and the
    gate does not fire there.

    Args:
        threshold: entropy (nats, or a fraction of log(#legal moves) with ``normalized``).
        normalized: divide the entropy by log(#legal moves), so that a node with many
            candidates is not "uncertain" just because it has many.
    """

    name = "entropy"

    def __init__(self, threshold: float = 1.0, normalized: bool = False):
        self.threshold = float(threshold)
        self.normalized = normalized

    def score(self, x: GateInputs) -> Tensor:
        """(B,) entropy of a flat input (normalized if configured)."""
        h = entropy_of(x)
        if self.normalized:
            legal = (x.logits > -1e8).sum(dim=-1).clamp(min=2).float()
            h = h / legal.log()
        return h

    def calibrate(self, entropies: np.ndarray | Tensor, rate: float) -> float:
        """Set the threshold so that a share ``rate`` of ``entropies`` lies above it; returns it."""
        e = np.asarray(entropies, dtype=np.float64).ravel()
        if e.size == 0:
            raise DataError("EntropyGate.calibrate needs at least one entropy value")
        if rate <= 0.0:
            self.threshold = math.inf
        elif rate >= 1.0:
            self.threshold = -math.inf
        else:
            self.threshold = float(np.quantile(e, 1.0 - rate))
        return self.threshold

    def _decide(self, x: GateInputs) -> Tensor:
        return (self.score(x) > self.threshold).long()

    def spec(self) -> dict[str, Any]:
        return {"kind": self.name, "threshold": self.threshold, "normalized": self.normalized}


class LateGate(Gate):
    """Fire at the end of the episode: in the last steps, or when the agent is about to stop.

    Rule: send when ``step >= max_steps - window`` (the last ``window`` steps an agent can
    take) or when this step's move is STOP (the move chosen, else the argmax of the logits).
    ``window`` defaults to the budget B, so that an agent that walks to ``max_steps`` can
    spend its whole budget in its last B steps; with an unlimited budget it is
    ``unlimited_window``. The "about to stop" clause matters because most agents stop well
    before ``max_steps``: without it, late would almost never fire.

    It never fires in a talk round (``GateInputs.talk_round``): the move there is the no-op K,
    not a STOP, and a talk round is the episode's start, not its end; its budget is kept for the
    last moves, which is what "late" means.

    Args:
        max_steps: the environment's step cap per agent.
        budget: B (None = unlimited).
        window: override of the number of last steps.
        unlimited_window: the window when ``budget`` is None.
        on_stop: also fire at the STOP step.
        stop_index: the STOP move index K (the environment's ``max_candidates``).
    """

    name = "late"

    def __init__(
        self,
        max_steps: int,
        budget: int | None,
        window: int | None = None,
        unlimited_window: int = 5,
        on_stop: bool = True,
        stop_index: int = 15,
    ):
        self.max_steps = int(max_steps)
        self.stop_index = int(stop_index)
        self.window = int(
            window if window is not None else (budget if budget is not None else unlimited_window)
        )
        self.on_stop = on_stop

    def _decide(self, x: GateInputs) -> Tensor:
        late = x.step >= self.max_steps - self.window
        if self.on_stop:
            if x.moves is not None:
                moves = x.moves
            elif x.logits is not None:
                moves = x.logits.argmax(dim=-1)
            else:
                raise ConfigError("LateGate(on_stop=True) needs the moves or the logits")
            late = late | (moves == self.stop_index)
        if x.talk_round is not None:
            late = late & ~x.talk_round.to(late.device)
        return late.long()

    def spec(self) -> dict[str, Any]:
        return {
            "kind": self.name,
            "max_steps": self.max_steps,
            "window": self.window,
            "on_stop": self.on_stop,
            "stop_index": self.stop_index,
        }
