"""The one interface every communication gate implements.

A gate decides, per agent and step, whether to broadcast (send in {0, 1}). It sees the
step's inputs (:class:`GateInputs`: hidden state h(t), remaining budget, step index, move
logits, the observation's ``send_mask``), batched over any leading shape, e.g. (E, N) for the
vectorized core or (N,) for one PettingZoo env. Every gate's output goes through
:func:`enforce_budget`, so no gate can ever ask to send when ``send_mask[..., 1] == 0`` (no
budget left) or for an agent that is no longer active: the environment would ignore such a
send, but the firing statistics would then count sends that never happened. The one exception
is a finished agent flagged in ``GateInputs.finished`` (the env's ``finished_can_send`` opened
its send mask): a scout at the goal may keep sending within its budget.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from agents.models.backbone import masked_entropy
from coopvln_env.errors import ConfigError

GateArray = Tensor | np.ndarray
"""What a gate input may be: a tensor (training, the agent) or an array (tests, one env)."""


def _tensor(x: Any, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> Tensor:
    t = x if isinstance(x, Tensor) else torch.as_tensor(np.asarray(x))
    if dtype is not None or device is not None:
        t = t.to(dtype=dtype or t.dtype, device=device or t.device)
    return t


@dataclass
class GateInputs:
    """Per-step inputs of a gate, with a common leading batch shape S (e.g. (E, N)).

    Attributes:
        send_mask: S + (2,) int/bool: ``[1, budget left > 0]`` from the observation.
        budget_left: S float: remaining transmissions / B (1.0 unlimited, 0.0 when B = 0), the
            paper's b_rem(t) as the observation gives it (before this step's send).
        step: S int: the step index t within the agent's episode (0 at the first move); in a
            talk round (``talk_round``) the talk round's own index r (0 at the first), so moves
            and talk rounds are each numbered from 0.
        hidden: S + (H,) float: the agent's GRU state h(t) (after this step's update), or None
            for gates that do not read it.
        logits: S + (K+1,) float: the masked move logits of this step, or None.
        moves: S int: the moves actually chosen this step (K = STOP), or None (then the argmax
            of ``logits`` is used where a gate needs it).
        active: S bool: agents still navigating (None: all).
        finished: S bool: agents that have finished but may still send (the env's
            ``finished_can_send``; :func:`agents.agent.finished_senders`), or None (none). A
            finished agent's hidden state is its frozen last one, run on its current observation.
        talk_round: S bool: agents whose step is a talk round (the env's ``talk_rounds``: send
            only, the move is the no-op K, not a STOP), or None (no talk rounds). A talking agent
            is active; its hidden state h(t) is the GRU's update of that round.
    """

    send_mask: GateArray
    budget_left: GateArray
    step: GateArray
    hidden: GateArray | None = None
    logits: GateArray | None = None
    moves: GateArray | None = None
    active: GateArray | None = None
    finished: GateArray | None = None
    talk_round: GateArray | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(_tensor(self.budget_left).shape)

    def flat(self, device: torch.device | str | None = None) -> GateInputs:
        """The same inputs with the leading shape flattened to (B,), as tensors."""
        b = int(np.prod(self.shape)) if self.shape else 1

        def f(x: Any, tail: int = 0, dtype: torch.dtype | None = None) -> Tensor | None:
            if x is None:
                return None
            t = _tensor(x, dtype=dtype, device=device)
            return t.reshape(b, *t.shape[t.dim() - tail :]) if tail else t.reshape(b)

        return GateInputs(
            send_mask=f(self.send_mask, 1, torch.bool),
            budget_left=f(self.budget_left, 0, torch.float32),
            step=f(self.step, 0, torch.long),
            hidden=f(self.hidden, 1, torch.float32) if self.hidden is not None else None,
            logits=f(self.logits, 1, torch.float32) if self.logits is not None else None,
            moves=f(self.moves, 0, torch.long),
            active=f(self.active, 0, torch.bool),
            finished=f(self.finished, 0, torch.bool),
            talk_round=f(self.talk_round, 0, torch.bool),
        )

    def may_send(self) -> Tensor:
        """(B,) bool of a flat input: budget left, and still active or a finished sender."""
        ok = self.send_mask[:, 1].bool()
        if self.active is not None:
            live = self.active.bool()
            if self.finished is not None:
                live = live | self.finished.bool()
            ok = ok & live
        return ok


def enforce_budget(send: Tensor, flat: GateInputs) -> Tensor:
    """Clear every send the budget or the send mask forbids; returns int64 in {0, 1}."""
    return (send.bool() & flat.may_send().to(send.device)).long()


class Gate:
    """Base class of the communication gates.

    Subclasses implement :meth:`_decide` on flat inputs; :meth:`__call__` flattens, applies the
    budget and send mask, and restores the leading shape. ``reset(env_mask)`` is called when
    episodes start (stateless gates ignore it).
    """

    name: str = "gate"

    def reset(self, env_mask: np.ndarray | None = None) -> None:  # noqa: B027 - optional hook
        """Called when the episodes of ``env_mask`` (E,) bool start (None: all)."""

    def _decide(self, x: GateInputs) -> Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def __call__(self, inputs: GateInputs) -> Tensor:
        """send (int64, same leading shape as the inputs) in {0, 1}, within budget and mask."""
        shape = inputs.shape
        flat = inputs.flat(device=self.device)
        send = enforce_budget(self._decide(flat), flat)
        return send.reshape(shape)

    @property
    def device(self) -> torch.device:
        return torch.device("cpu")

    def spec(self) -> dict[str, Any]:
        """JSON-ready description (kind and parameters), for run records."""
        return {"kind": self.name}


def entropy_of(flat: GateInputs) -> Tensor:
    """(B,) entropy of the move distribution, from the logits of a flat input."""
    if flat.logits is None:
        raise ConfigError("this gate needs the move logits (GateInputs.logits)")
    return masked_entropy(flat.logits)
