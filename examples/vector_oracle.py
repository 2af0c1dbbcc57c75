"""The vectorized core driven by the oracle: E episodes x N agents stepped in arrays.

    python examples/vector_oracle.py [--num-envs 256] [--steps 200] [--smoke]

This is the interface batched trainers use: observations are dicts of (E, N, ...) arrays,
actions are (E, N) arrays, finished envs reset themselves on the next step (Gymnasium's
next-step autoreset, ``infos["reset"]``). The oracle (privileged, never part of an
observation) gives each agent the next move on a shortest path to its goal, so every
episode should succeed; the script prints agent-steps per second.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from coopvln_env import load_world
from coopvln_env.core import EnvConfig, VectorCoopVLN


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--obs-mode", choices=("features", "indices"), default="features")
    p.add_argument("--smoke", action="store_true", help="tiny sizes (a test runs this)")
    args = p.parse_args()
    num_envs, steps = (16, 30) if args.smoke else (args.num_envs, args.steps)

    world = load_world()  # the embedded procedural world; see real_r2r_geometric.py for real data
    config = EnvConfig(split="train", budget=3, obs_mode=args.obs_mode, message_source="observation")
    core = VectorCoopVLN(world, num_envs=num_envs, config=config, seed=0)
    obs, infos = core.reset(seed=0)
    n = config.num_agents
    finished = succeeded = 0
    start = time.perf_counter()
    for _ in range(steps):
        actions = {
            "move": core.oracle.teacher_moves(),  # (E, N) int64
            "send": np.ones((num_envs, n), np.int64),  # ask every step; the env enforces the budget
        }
        was_active = infos["active"].copy()
        obs, rewards, terminated, truncated, infos = core.step(actions)
        ended = was_active & ~infos["active"] & ~infos["reset"][:, None]
        finished += int(ended.sum())
        succeeded += int((ended & infos["success"]).sum())
    seconds = time.perf_counter() - start
    print(
        json.dumps(
            {
                "num_envs": num_envs,
                "steps": steps,
                "agent_steps_per_s": round(num_envs * n * steps / seconds),
                "agents_finished": finished,
                "oracle_success_rate": round(succeeded / max(finished, 1), 3),
            }
        )
    )


if __name__ == "__main__":
    main()
