"""The hindsight gate: a 3-layer MLP on [h(t), b_rem(t)], trained with class-balanced BCE.

The paper's gate sees only the hidden state and the remaining budget, no explicit
uncertainty, so that whether it fires under high or low uncertainty is an empirical finding
and not a design choice. At inference it sends when p_send > tau (tau = 0.4).

With ``finished_input`` (runs with ``finished_can_send``) it also reads whether the agent has
finished, ``[h(t), b_rem(t), finished]``: a scout's frozen state would otherwise look like the
same agent mid-route. Without it the input width, and so every checkpoint, is the paper's.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor, nn

from agents.gating.base import Gate, GateInputs
from coopvln_env.errors import ConfigError

DEFAULT_TAU = 0.4


class GateMLP(nn.Module):
    """p_send = sigmoid(MLP([h, b_rem])): Linear-ReLU-Linear-ReLU-Linear.

    Args:
        hidden_dim: width H of h(t).
        width: width of the two hidden layers.
        finished_input: also read the "finished" flag, ``[h, b_rem, finished]`` (see the module
            docstring).
    """

    def __init__(self, hidden_dim: int, width: int = 128, finished_input: bool = False):
        super().__init__()
        self.hidden_dim = hidden_dim
        self.width = width
        self.finished_input = bool(finished_input)
        self.net = nn.Sequential(
            nn.Linear(hidden_dim + 1 + int(self.finished_input), width),
            nn.ReLU(),
            nn.Linear(width, width),
            nn.ReLU(),
            nn.Linear(width, 1),
        )

    def forward(self, hidden: Tensor, budget_left: Tensor, finished: Tensor | None = None) -> Tensor:
        """The send logit (B,) for hidden (B, H), budget_left (B,) and finished (B,) (None: 0;
        read only with ``finished_input``)."""
        parts = [hidden, budget_left[:, None].to(hidden.dtype)]
        if self.finished_input:
            flag = torch.zeros_like(budget_left) if finished is None else finished
            parts.append(flag[:, None].to(hidden.dtype))
        return self.net(torch.cat(parts, dim=-1)).squeeze(-1)

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Tensor], hidden_dim: int, width: int) -> GateMLP:
        """A GateMLP loaded from ``state``, with or without the finished input as it was trained."""
        extra = int(state["net.0.weight"].shape[1]) - hidden_dim
        if extra not in (1, 2):
            raise ConfigError(
                f"gate MLP state has input width {hidden_dim + extra}, not H + 1 or H + 2 (H = {hidden_dim})"
            )
        mlp = cls(hidden_dim, width, finished_input=extra == 2)
        mlp.load_state_dict(state)
        return mlp


class LearnedGate(Gate):
    """Send when sigmoid(GateMLP([h(t), b_rem(t)])) > tau, within budget and mask.

    Args:
        mlp: the trained (or to-be-trained) GateMLP.
        tau: the decision threshold (the paper's 0.4).
    """

    name = "learned"

    def __init__(self, mlp: GateMLP, tau: float = DEFAULT_TAU):
        self.mlp = mlp
        self.tau = float(tau)

    @property
    def device(self) -> torch.device:
        return next(self.mlp.parameters()).device

    def probability(self, inputs: GateInputs) -> Tensor:
        """p_send with the inputs' leading shape (before the budget is applied)."""
        flat = inputs.flat(device=self.device)
        with torch.no_grad():
            p = torch.sigmoid(self.mlp(flat.hidden, flat.budget_left, flat.finished))
        return p.reshape(inputs.shape)

    def _decide(self, x: GateInputs) -> Tensor:
        if x.hidden is None:
            raise ConfigError("the learned gate needs the hidden state (GateInputs.hidden)")
        with torch.no_grad():
            p = torch.sigmoid(self.mlp(x.hidden, x.budget_left, x.finished))
        return (p > self.tau).long()

    def spec(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.name, "tau": self.tau, "width": self.mlp.width}
        if self.mlp.finished_input:
            out["finished_input"] = True
        return out
