"""MAPPO on coopvln with TorchRL: the batched env, the env's action mask, a centralised critic.

``coopvln_env.integrations.torchrl.make_batched_env(E)`` steps E episodes in one vectorized core
(batch_size [E], group ``"agents"`` with leaves [E, N, ...], as VMAS's TorchRL env); the one
action is the flat-discrete move x send, masked by the bool ``("agents", "action_mask")``
entry, which the actor applies to its logits. The actor is shared by both agents; the critic
sees both agents' observations (MAPPO). The PPO update is written out. ``--one-episode`` runs
the same loop on the ParallelEnv through TorchRL's ``PettingZooWrapper`` (group ``"agent"``).

    pip install "coopvln[torchrl]"
    python examples/torchrl_mappo.py --smoke
    python examples/torchrl_mappo.py --device cuda     # the torch core on a GPU

Prints one JSON line: iterations, env_steps, illegal_moves, first and last loss,
seconds_per_iteration and env_steps_per_second of collection (episode-steps, all agents).
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from coopvln_env.integrations import torchrl as one_episode

END_KEYS = ("reward", "done", "terminated", "truncated")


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


def make(args):
    """The env and its keys: the batched env (default) or the one-episode PettingZooWrapper."""
    if args.one_episode:
        env = one_episode.make_env(seed=0, budget=3)
        m = one_episode
        keys = (m.GROUP, m.OBSERVATION_KEY, m.MASK_KEY, m.ACTION_KEY, m.count_illegal_td)
        return env, keys, 1
    from coopvln_env.integrations import torchrl_batched as m

    env = m.make_env(args.num_envs, seed=0, device=args.device, budget=3)
    return env, (m.GROUP, m.OBSERVATION_KEY, m.MASK_KEY, m.ACTION_KEY, m.count_illegal_td), args.num_envs


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="3 tiny iterations")
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--num-envs", type=int, default=64, help="episodes stepped together (batched env)")
    p.add_argument("--frames", type=int, default=16, help="steps of every episode per iteration")
    p.add_argument("--device", default=None, help="the torch core on this device (default: numpy core)")
    p.add_argument("--one-episode", action="store_true", help="the PettingZooWrapper path instead")
    args = p.parse_args()
    if args.smoke:
        args.iterations, args.frames, args.num_envs = 3, 8, 16
    if args.one_episode:
        args.frames *= args.num_envs  # the same transitions per iteration, one episode at a time
    torch.manual_seed(0)
    env, (GROUP, OBSERVATION_KEY, MASK_KEY, ACTION_KEY, count_illegal_td), num_envs = make(args)
    obs_dim = env.observation_spec[OBSERVATION_KEY].shape[-1]
    n_agents, n_actions = env.action_spec[ACTION_KEY].shape[-1], env.action_spec[ACTION_KEY].space.n
    actor = MaskedActor(obs_dim, n_actions)
    critic = nn.Sequential(nn.Linear(obs_dim * n_agents, 64), nn.Tanh(), nn.Linear(64, n_agents))
    policy = TensorDictModule(
        actor, in_keys=[OBSERVATION_KEY, MASK_KEY], out_keys=[ACTION_KEY, (GROUP, "log_prob")]
    )
    opt = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=3e-4)
    losses, illegal, steps, collect, t0 = [], 0, 0, 0.0, time.perf_counter()
    td, end_keys = None, [k for name in END_KEYS for k in (name, (GROUP, name))]
    for _ in range(args.iterations):
        tc = time.perf_counter()
        with torch.no_grad():
            td = env.rollout(
                args.frames, policy, break_when_any_done=False, auto_reset=td is None, tensordict=td
            )
        collect += time.perf_counter() - tc
        illegal += count_illegal_td(td)
        steps += td.numel()  # episode-steps: E x frames (the one-episode env: frames)
        # Time is the last batch dim; ppo_update expects it first.
        data = td if args.one_episode else td.transpose(0, 1)
        losses.append(ppo_update(data, actor, critic, opt, GROUP, OBSERVATION_KEY, MASK_KEY, ACTION_KEY))
        # Carry on from the last state, with finished episodes restarted.
        td = env.maybe_reset(td[..., -1]["next"]).exclude(*end_keys)
    summary = {
        "example": "torchrl_mappo",
        "iterations": args.iterations,
        "env_steps": steps,
        "illegal_moves": illegal,
        "first_loss": losses[0],
        "last_loss": losses[-1],
        "seconds_per_iteration": round((time.perf_counter() - t0) / args.iterations, 2),
        "env_steps_per_second": round(steps / collect, 1),
        "num_envs": num_envs,
        "path": "one_episode" if args.one_episode else "batched",
    }
    print(json.dumps(summary))


def ppo_update(
    td, actor, critic, opt, group, obs_key, mask_key, action_key, epochs: int = 4, clip: float = 0.2
) -> float:
    """A few epochs of clipped PPO on one rollout (time first); returns the loss of the first epoch."""
    obs, mask = td[obs_key], td[mask_key]
    act, old_logp = td[action_key], td[group, "log_prob"]
    reward = td["next", group, "reward"].squeeze(-1)
    done = td["next", "done"].float().expand_as(reward)
    with torch.no_grad():
        value = critic(obs.flatten(-2))
        next_value = critic(td["next"][obs_key].flatten(-2))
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
