"""MAPPO on coopvln with TorchRL: PettingZooWrapper, the env's action mask, a centralised critic.

``coopvln_env.integrations.torchrl.make_env`` gives the flat-discrete env (one action = move x
send) with absorbing agents; TorchRL turns its ``action_mask`` into a bool ``("agent",
"action_mask")`` entry, which the actor applies to its logits. The actor is shared by both
agents; the critic sees both agents' observations (MAPPO). The PPO update is written out.

    pip install "coopvln[torchrl]"
    python examples/torchrl_mappo.py --smoke

Prints one JSON line: iterations, env_steps, illegal_moves, first and last loss.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from coopvln_env.integrations.torchrl import (
    ACTION_KEY,
    GROUP,
    MASK_KEY,
    OBSERVATION_KEY,
    count_illegal_td,
    make_env,
)


class MaskedActor(nn.Module):
    """Shared actor: masked logits, so only legal (move, send) pairs are ever sampled."""

    def __init__(self, obs_dim: int, num_actions: int, hidden: int = 64):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim, hidden), nn.Tanh(), nn.Linear(hidden, num_actions))

    def dist(self, obs, mask):
        return torch.distributions.Categorical(logits=self.net(obs).masked_fill(~mask, -1e9))

    def forward(self, obs, mask):
        d = self.dist(obs, mask)
        action = d.sample()
        return action, d.log_prob(action)


def gae(reward, value, next_value, done, gamma=0.99, lam=0.95):
    """Generalised advantage estimates over time (dim 0); ``done`` cuts the bootstrap at episode ends."""
    adv, last = torch.zeros_like(reward), torch.zeros_like(reward[0])
    for t in reversed(range(reward.shape[0])):
        not_done = 1.0 - done[t]
        delta = reward[t] + gamma * next_value[t] * not_done - value[t]
        last = delta + gamma * lam * not_done * last
        adv[t] = last
    return adv, adv + value


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="3 tiny iterations")
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--frames", type=int, default=512, help="env steps per iteration")
    args = p.parse_args()
    if args.smoke:
        args.iterations, args.frames = 3, 128
    torch.manual_seed(0)
    env = make_env(seed=0, budget=3)
    obs_dim = env.observation_spec[OBSERVATION_KEY].shape[-1]
    n_agents, n_actions = env.action_spec[ACTION_KEY].shape[-1], env.action_spec[ACTION_KEY].space.n
    actor = MaskedActor(obs_dim, n_actions)
    critic = nn.Sequential(nn.Linear(obs_dim * n_agents, 64), nn.Tanh(), nn.Linear(64, n_agents))
    policy = TensorDictModule(
        actor, in_keys=[OBSERVATION_KEY, MASK_KEY], out_keys=[ACTION_KEY, (GROUP, "log_prob")]
    )
    opt = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=3e-4)
    losses, illegal, steps, t0 = [], 0, 0, time.perf_counter()
    td = None
    for _ in range(args.iterations):
        with torch.no_grad():
            td = env.rollout(
                args.frames, policy, break_when_any_done=False, auto_reset=td is None, tensordict=td
            )
        illegal += count_illegal_td(td)
        steps += td.batch_size[0]
        losses.append(ppo_update(td, actor, critic, opt))
        td = td[-1]["next"].exclude(
            "reward", "done", "terminated", "truncated"
        )  # carry on from the last state
    summary = {
        "example": "torchrl_mappo",
        "iterations": args.iterations,
        "env_steps": steps,
        "illegal_moves": illegal,
        "first_loss": losses[0],
        "last_loss": losses[-1],
        "seconds_per_iteration": round((time.perf_counter() - t0) / args.iterations, 2),
    }
    print(json.dumps(summary))


def ppo_update(td, actor, critic, opt, epochs: int = 4, clip: float = 0.2) -> float:
    """A few epochs of clipped PPO on one rollout; returns the loss of the first epoch."""
    obs, mask = td[OBSERVATION_KEY], td[MASK_KEY]
    act, old_logp = td[ACTION_KEY], td[GROUP, "log_prob"]
    reward = td["next", GROUP, "reward"].squeeze(-1)
    done = td["next", "done"].float().expand_as(reward)
    with torch.no_grad():
        value = critic(obs.flatten(-2))
        next_value = critic(td["next"][OBSERVATION_KEY].flatten(-2))
        adv, ret = gae(reward, value, next_value, done)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    first = None
    for _ in range(epochs):
        d = actor.dist(obs, mask)
        ratio = torch.exp(d.log_prob(act) - old_logp)
        pg = -torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
        loss = pg + 0.5 * (critic(obs.flatten(-2)) - ret).pow(2).mean() - 0.01 * d.entropy().mean()
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_([*actor.parameters(), *critic.parameters()], 0.5)
        opt.step()
        first = float(loss.detach()) if first is None else first
    return first


if __name__ == "__main__":
    main()
