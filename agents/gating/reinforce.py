"""An IC3Net-style gate trained by REINFORCE: the high-variance alternative the paper replaces.

As in IC3Net (VLN-CONVENTIONS section 7): a talk/silent head with 2 logits
``log_softmax(W_g h(t))`` {0: silent, 1: talk}, sampled; a value head V(h(t)) as baseline;
loss ``-A * log pi(gate) + 0.01 * (V - R)^2`` with ``A = R - V`` (no normalisation), returns
``R_t = r_t + gamma * R_{t+1}`` (gamma = 1). Differences, each because of our setting:

* the budget is enforced by masking the talk logit when ``send_mask[1] == 0`` (IC3Net has no
  budget), so a spent budget can never be sampled, and its log-prob is then 0;
* only sending is gated (a silent agent still receives), since the environment delivers
  messages, not the policy;
* the return is the team's (mean over agents), not the agent's own: a message helps the
  partner, so an individual return would give the gate no credit for it. An optional cost
  per message (``message_cost``) is subtracted from the sender's reward.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from agents.gating.base import Gate, GateInputs
from coopvln_env.errors import ConfigError

VALUE_COEFF = 0.01
SILENT, TALK = 0, 1


class TalkHead(nn.Module):
    """Gate logits (B, 2) and value (B,) from h(t)."""

    def __init__(self, hidden_dim: int):
        super().__init__()
        self.hidden_dim = hidden_dim
        self.gate = nn.Linear(hidden_dim, 2)
        self.value = nn.Linear(hidden_dim, 1)

    def forward(self, hidden: Tensor, talk_allowed: Tensor) -> tuple[Tensor, Tensor]:
        """Masked gate log-probs (B, 2) and values (B,); talk is impossible where not allowed."""
        logits = self.gate(hidden)
        logits = torch.cat([logits[:, :1], logits[:, 1:].masked_fill(~talk_allowed[:, None], -1e9)], dim=-1)
        return torch.log_softmax(logits, dim=-1), self.value(hidden).squeeze(-1)


@dataclass
class GateSample:
    """What a sampled gate step returns for training (flat batch)."""

    send: Tensor
    log_prob: Tensor
    value: Tensor
    entropy: Tensor


class ReinforceGate(Gate):
    """Sample talk/silent from the TalkHead (greedy optional); train with :func:`reinforce_loss`.

    Args:
        head: the TalkHead.
        greedy: take the argmax instead of sampling (evaluation).
        seed: seed of the sampling generator.
    """

    name = "reinforce"

    def __init__(self, head: TalkHead, greedy: bool = False, seed: int = 0):
        self.head = head
        self.greedy = greedy
        self.seed = seed
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    @property
    def device(self) -> torch.device:
        return next(self.head.parameters()).device

    def sample(self, x: GateInputs) -> GateSample:
        """Differentiable sample on a flat input (log-prob and value carry gradients)."""
        if x.hidden is None:
            raise ConfigError("the reinforce gate needs the hidden state (GateInputs.hidden)")
        allowed = x.may_send()
        logp, value = self.head(x.hidden, allowed)
        if self.greedy:
            send = logp.argmax(dim=-1)
        else:
            send = torch.multinomial(logp.detach().exp(), 1, generator=self.generator).squeeze(-1)
        send = send * allowed.long()
        chosen = logp.gather(1, send[:, None]).squeeze(1)
        entropy = -(logp.exp() * logp).sum(dim=-1)
        return GateSample(send=send, log_prob=chosen, value=value, entropy=entropy)

    def _decide(self, x: GateInputs) -> Tensor:
        with torch.no_grad():
            return self.sample(x).send

    def spec(self) -> dict[str, Any]:
        return {"kind": self.name, "greedy": self.greedy, "seed": self.seed}


def discounted_returns(rewards: Tensor, valid: Tensor, gamma: float = 1.0) -> Tensor:
    """R_t = r_t + gamma * R_{t+1} over time (T, B), restarting after invalid steps.

    Args:
        rewards: (T, B) rewards.
        valid: (T, B) bool, steps that belong to the agent's episode (later ones are padding).
        gamma: discount (IC3Net default 1.0).
    """
    returns = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[0])
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = (rewards[t] + gamma * running) * valid[t].to(rewards.dtype)
        returns[t] = running
    return returns


def reinforce_loss(
    log_prob: Tensor, value: Tensor, returns: Tensor, valid: Tensor, value_coeff: float = VALUE_COEFF
) -> tuple[Tensor, dict[str, float]]:
    """IC3Net's loss for the gate head: ``-A * log pi(gate) + value_coeff * (V - R)^2``.

    The advantage ``A = R - V`` is detached (the value is learned by its own term only). Sums
    are divided by the number of valid steps (IC3Net divides gradients by the step count).

    Args:
        log_prob: (...,) log pi of the sampled gate actions.
        value: (...,) V(h(t)).
        returns: (...,) R_t.
        valid: (...,) bool, which entries count.

    Returns:
        ``(loss, stats)`` with the mean advantage and value error in ``stats``.
    """
    w = valid.to(log_prob.dtype)
    n = w.sum().clamp(min=1.0)
    advantage = (returns - value).detach()
    policy = -(advantage * log_prob * w).sum() / n
    value_term = value_coeff * (((value - returns) ** 2) * w).sum() / n
    loss = policy + value_term
    stats = {
        "policy_loss": float(policy.detach()),
        "value_loss": float(value_term.detach()),
        "advantage": float((advantage * w).sum() / n),
    }
    return loss, stats
