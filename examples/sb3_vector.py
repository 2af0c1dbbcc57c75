"""PPO on coopvln with Stable-Baselines3, one policy shared by every agent, masked.

By default over the vectorized core (E*N agent slots per call); ``--one-episode`` takes the
one-episode path instead: SuperSuit over one ParallelEnv per copy
(``coopvln_env.integrations.sb3.make_vec_env``), the flat-discrete env (one action = move x
send, absorbing agents) with each agent one env slot. ``coopvln bench trainers`` compares their
collection speed.

``coopvln_env.integrations.sb3.make_batched_vec_env(E)`` is an SB3 ``VecEnv`` over one
vectorized core of E episodes: each agent of each episode is one env slot (one policy shared by
every agent), ``num_envs = E * N``, and a step collects E*N transitions in arrays, with no
SuperSuit and no per-agent dicts. A finished agent's slot is done at its finish, then idles with
only STOP legal until its episode restarts (coopvln_env/integrations/gym_vector.py says how).
With sb3-contrib installed the example trains ``MaskablePPO``, which reads the masks through
``action_masks()``; without it, plain PPO (which ignores masks: expect illegal moves).

    pip install "coopvln[sb3]"
    python examples/sb3_vector.py --smoke [--one-episode]

Prints one JSON line: iterations, env_steps, illegal_moves, first and last loss,
seconds_per_iteration and env_steps_per_second of collection (agent slot steps).
"""

from __future__ import annotations

import argparse
import json
import time

from stable_baselines3.common.callbacks import BaseCallback

from coopvln_env.integrations.sb3 import make_batched_vec_env, make_vec_env


class LossRecorder(BaseCallback):
    """Collects the training loss SB3 logs after each rollout's update, and the collection time."""

    def __init__(self):
        super().__init__()
        self.losses: list[float] = []
        self.collect_seconds, self._t = 0.0, 0.0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        self._t = time.perf_counter()
        loss = self.model.logger.name_to_value.get("train/loss")
        if loss is not None:
            self.losses.append(float(loss))

    def _on_rollout_end(self) -> None:
        self.collect_seconds += time.perf_counter() - self._t


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="3 tiny iterations")
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument(
        "--num-envs", type=int, default=64, help="episodes stepped together (x N agents = SB3 envs)"
    )
    p.add_argument("--n-steps", type=int, default=32, help="steps per SB3 env per iteration")
    p.add_argument(
        "--one-episode",
        action="store_true",
        help="SuperSuit over one ParallelEnv per copy (--num-envs copies) instead of the vectorized core",
    )
    args = p.parse_args()
    if args.smoke:
        args.iterations, args.num_envs, args.n_steps = 3, 8, 16
    try:
        from sb3_contrib import MaskablePPO as Algo
    except ImportError:  # plain PPO trains too, but cannot apply the masks
        from stable_baselines3 import PPO as Algo
    if args.one_episode:
        venv = make_vec_env(args.num_envs, budget=3)
    else:
        venv = make_batched_vec_env(args.num_envs, seed=0, budget=3)
    batch = min(256, args.n_steps * venv.num_envs)
    model = Algo("MlpPolicy", venv, n_steps=args.n_steps, batch_size=batch, n_epochs=2, seed=0, verbose=0)
    rec = LossRecorder()
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.iterations * args.n_steps * venv.num_envs, callback=rec)
    rec._on_rollout_start()  # the last update's loss
    seconds = time.perf_counter() - t0
    summary = {
        "example": "sb3_vector",
        "path": "one-episode (SuperSuit)" if args.one_episode else "batched",
        "algorithm": Algo.__name__,
        "iterations": len(rec.losses),
        "env_steps": int(model.num_timesteps),
        "illegal_moves": venv.illegal_moves,
        "first_loss": rec.losses[0],
        "last_loss": rec.losses[-1],
        "seconds_per_iteration": round(seconds / max(len(rec.losses), 1), 2),
        "env_steps_per_second": round(model.num_timesteps / max(rec.collect_seconds, 1e-9), 1),
        "num_envs": venv.num_envs,
    }
    if not args.one_episode:  # the batched env records every finished episode
        episodes = venv.venv.recorder.pop_arrays()
        summary["episodes"] = int(episodes["episode_index"].size)
        summary["success_rate"] = (
            round(float(episodes["success"].mean()), 3) if episodes["success"].size else None
        )
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
