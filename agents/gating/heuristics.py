"""The baseline gates of the paper's comparison: none, always, random, entropy, late.

Each obeys the budget and the send mask through :class:`agents.gating.base.Gate`; what
differs is *when* they would like to send.
"""

from __future__ import annotations

import math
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
    """Communicate at every step until the budget is spent (the paper's "always")."""

    name = "always"

    def _decide(self, x: GateInputs) -> Tensor:
        return torch.ones_like(x.step)


class RandomGate(Gate):
    """Fire with probability ``rate`` at each step the budget allows, independently.

    This places the sends at uniformly random steps. With ``rate`` set to the learned gate's
    measured firing rate (sends per step at which a send was possible) it is the paper's
    "random (matched rate)" baseline. Draws come from its own seeded generator only.

    Args:
        rate: firing probability per eligible step, in [0, 1].
        seed: seed of the gate's generator (re-seeded by :meth:`reseed`).
    """

    name = "random"

    def __init__(self, rate: float, seed: int = 0):
        if not 0.0 <= rate <= 1.0:
            raise ConfigError(f"RandomGate rate must be in [0, 1], got {rate}")
        self.rate = float(rate)
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)

    def reseed(self, seed: int) -> None:
        self.seed = seed
        self.generator.manual_seed(seed)

    def _decide(self, x: GateInputs) -> Tensor:
        u = torch.rand(x.step.shape, generator=self.generator)
        return (u < self.rate).long()

    def spec(self) -> dict[str, Any]:
        return {"kind": self.name, "rate": self.rate, "seed": self.seed}


class EntropyGate(Gate):
    """Fire when the action entropy exceeds a threshold (the uncertainty-recovery heuristic).

    Causal rule: the entropy of the current step's move distribution is compared with a fixed
    threshold, so the decision uses nothing from the future (a "top-B entropy steps of the
    episode" rule would need the whole episode first). The threshold is calibrated so that
    the gate fires at a target rate: :meth:`calibrate` takes entropies observed at eligible
    steps (e.g. on training rollouts) and sets the threshold to their ``1 - rate`` quantile,
    so that it fires at the highest-entropy ``rate`` share of steps, matching the learned
    gate's rate.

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
        return late.long()

    def spec(self) -> dict[str, Any]:
        return {
            "kind": self.name,
            "max_steps": self.max_steps,
            "window": self.window,
            "on_stop": self.on_stop,
            "stop_index": self.stop_index,
        }
