"""Random agents in the PettingZoo ParallelEnv, then the same env in its AEC (turn-based) form.

    python examples/random_rollout.py [--episodes 5] [--budget 3] [--smoke]

Each agent picks a uniformly random *legal* move (``move_mask``) and asks to send whenever its
``send_mask`` says it has budget left; the env enforces the budget either way. Runs offline on
the embedded procedural world (generated and cached on first use, a few seconds).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import coopvln_env


def random_action(env, agent: str, obs: dict, rng: np.random.Generator) -> dict:
    """A legal random move, a send request when budget is left, and a zero message."""
    action = {
        "move": int(rng.choice(np.flatnonzero(obs["move_mask"]))),
        "send": int(obs["send_mask"][1]),
    }
    space = env.action_space(agent)
    if "message" in space.spaces:  # absent with message_source="observation"
        action["message"] = np.zeros(space["message"].shape, np.float32)
    return action


def parallel_rollouts(episodes: int, budget: int, seed: int) -> dict:
    env = coopvln_env.parallel_env(budget=budget)
    rng = np.random.default_rng(seed)
    success = {a: 0 for a in env.possible_agents}
    sends = {a: 0 for a in env.possible_agents}
    for episode in range(episodes):
        observations, infos = env.reset(seed=seed + episode)
        while env.agents:  # agents leave env.agents when they STOP or hit max_steps
            actions = {a: random_action(env, a, observations[a], rng) for a in env.agents}
            observations, rewards, terminations, truncations, infos = env.step(actions)
            for agent, info in infos.items():
                sends[agent] += int(info["transmitted"])
                if terminations[agent]:
                    success[agent] += int(info["success"])
    env.close()
    return {"episodes": episodes, "success": success, "sends": sends}


def aec_rollout(budget: int, seed: int) -> int:
    """The AEC form: one agent acts at a time (``agent_iter``), as PettingZoo's classic loop."""
    env = coopvln_env.env(budget=budget)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    turns = 0
    for agent in env.agent_iter():
        obs, reward, terminated, truncated, info = env.last()
        action = None if terminated or truncated else random_action(env, agent, obs, rng)
        env.step(action)  # a finished agent must be stepped with None
        turns += 1
    env.close()
    return turns


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--budget", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smoke", action="store_true", help="tiny sizes (a test runs this)")
    args = p.parse_args()
    episodes = 3 if args.smoke else args.episodes
    out = parallel_rollouts(episodes, args.budget, args.seed)
    out["aec_turns"] = aec_rollout(args.budget, args.seed)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
