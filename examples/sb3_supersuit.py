"""PPO on coopvln with SuperSuit + Stable-Baselines3: one policy shared by every agent, masked.

The one-episode path (one ParallelEnv per copy); ``examples/sb3_vector.py`` is the batched one,
over the vectorized core, which collects much faster.

``coopvln_env.integrations.sb3.make_vec_env`` chains the flat-discrete env (one action = move x
send, absorbing agents) through SuperSuit into an SB3 VecEnv where each agent is one env slot.
With sb3-contrib installed the example trains ``MaskablePPO``, which reads the env's action
masks; without it, plain PPO (which ignores masks: expect illegal moves).

    pip install "coopvln[sb3]"
    python examples/sb3_supersuit.py --smoke

Prints one JSON line: iterations, env_steps, illegal_moves, first and last loss,
seconds_per_iteration and env_steps_per_second of collection (agent slot steps).
"""

from __future__ import annotations

import argparse
import json
import time

from stable_baselines3.common.callbacks import BaseCallback

from coopvln_env.integrations.sb3 import make_vec_env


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
    p.add_argument("--copies", type=int, default=4, help="env copies (x 2 agents = SB3 envs)")
    p.add_argument("--n-steps", type=int, default=128, help="steps per SB3 env per iteration")
    args = p.parse_args()
    if args.smoke:
        args.iterations, args.copies, args.n_steps = 3, 2, 32
    try:
        from sb3_contrib import MaskablePPO as Algo
    except ImportError:  # plain PPO trains too, but cannot apply the masks
        from stable_baselines3 import PPO as Algo
    venv = make_vec_env(args.copies, budget=3)
    model = Algo("MlpPolicy", venv, n_steps=args.n_steps, batch_size=64, n_epochs=2, seed=0, verbose=0)
    rec = LossRecorder()
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.iterations * args.n_steps * venv.num_envs, callback=rec)
    rec._on_rollout_start()  # the last update's loss
    seconds = time.perf_counter() - t0
    summary = {
        "example": "sb3_supersuit",
        "algorithm": Algo.__name__,
        "iterations": len(rec.losses),
        "env_steps": int(model.num_timesteps),
        "illegal_moves": venv.illegal_moves,
        "first_loss": rec.losses[0],
        "last_loss": rec.losses[-1],
        "seconds_per_iteration": round(seconds / max(len(rec.losses), 1), 2),
        "env_steps_per_second": round(model.num_timesteps / max(rec.collect_seconds, 1e-9), 1),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
