"""The hindsight gate: a 3-layer MLP on [h(t), b_rem(t)], trained with class-balanced BCE.

The paper's gate sees only the hidden state and the remaining budget, no explicit
uncertainty, so that whether it fires under high or low uncertainty is an empirical finding
and not a design choice. At inference it sends when p_send > tau (tau = 0.4).
"""

from __future__ import annotations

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
    """

    def __init__(self, hidden_dim: int, width: int = 128):
        super().__init__()
        self.hidden_dim = hidden_dim
        self.width = width
        self.net = nn.Sequential(
            nn.Linear(hidden_dim + 1, width),
            nn.ReLU(),
            nn.Linear(width, width),
            nn.ReLU(),
            nn.Linear(width, 1),
        )

    def forward(self, hidden: Tensor, budget_left: Tensor) -> Tensor:
        """The send logit (B,) for hidden (B, H) and budget_left (B,)."""
        return self.net(torch.cat([hidden, budget_left[:, None].to(hidden.dtype)], dim=-1)).squeeze(-1)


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
            p = torch.sigmoid(self.mlp(flat.hidden, flat.budget_left))
        return p.reshape(inputs.shape)

    def _decide(self, x: GateInputs) -> Tensor:
        if x.hidden is None:
            raise ConfigError("the learned gate needs the hidden state (GateInputs.hidden)")
        with torch.no_grad():
            p = torch.sigmoid(self.mlp(x.hidden, x.budget_left))
        return (p > self.tau).long()

    def spec(self) -> dict[str, Any]:
        return {"kind": self.name, "tau": self.tau, "width": self.mlp.width}
