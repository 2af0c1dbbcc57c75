"""MAPPO on coopvln with BenchMARL, from its own configs, through the task in coopvln_env.integrations.

``coopvln_env.integrations.benchmarl.task()`` is a BenchMARL task over the flat-discrete env
(one action = move x send, one ``action_mask``, absorbing agents); any discrete BenchMARL
algorithm runs on it (swap ``MappoConfig`` for ``IppoConfig``, ``QmixConfig``, ...).

    pip install "coopvln[benchmarl]" && pip install benchmarl==1.5.2 --no-deps
    python examples/benchmarl_mappo.py --smoke

Prints one JSON line: iterations, env_steps, illegal_moves, first and last loss.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig

from coopvln_env.integrations.benchmarl import task


class Recorder(Callback):
    """Counts illegal moves in every collected batch (from the env's infos) and keeps the losses."""

    def __init__(self):
        super().__init__()
        self.illegal, self.losses, self.iterations = 0, [], 0

    def on_batch_collected(self, batch):
        info = batch.get(("next", "agent", "info"))
        self.illegal += int(info["illegal_move"].sum() + info["send_blocked"].sum())
        self.iterations += 1

    def on_train_end(self, training_td, group):
        loss = sum(training_td[k].mean() for k in training_td.keys() if str(k).startswith("loss_"))
        self.losses.append(float(loss))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="2 tiny iterations")
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--frames", type=int, default=1000, help="env steps per iteration")
    args = p.parse_args()
    if args.smoke:
        args.iterations, args.frames = 2, 120
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_iters, cfg.max_n_frames = args.iterations, None
    cfg.on_policy_collected_frames_per_batch = args.frames
    cfg.on_policy_n_envs_per_worker = 2
    cfg.on_policy_n_minibatch_iters, cfg.on_policy_minibatch_size = 1, 60
    cfg.evaluation, cfg.loggers, cfg.create_json, cfg.checkpoint_interval = False, [], False, 0
    cfg.render, cfg.checkpoint_at_end = False, False
    cfg.save_folder = tempfile.mkdtemp(prefix="coopvln_benchmarl_")
    rec = Recorder()
    experiment = Experiment(
        task=task(budget=3),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
        callbacks=[rec],
    )
    t0 = time.perf_counter()
    experiment.run()
    summary = {
        "example": "benchmarl_mappo",
        "iterations": rec.iterations,
        "env_steps": int(experiment.total_frames),
        "illegal_moves": rec.illegal,
        "first_loss": rec.losses[0],
        "last_loss": rec.losses[-1],
        "seconds_per_iteration": round((time.perf_counter() - t0) / max(rec.iterations, 1), 2),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
