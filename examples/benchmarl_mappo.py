"""MAPPO on coopvln with BenchMARL, from its own configs, through the task in coopvln_env.integrations.

``coopvln_env.integrations.benchmarl.task()`` is a BenchMARL task over the flat-discrete env
(one action = move x send, one ``action_mask``, absorbing agents); any discrete BenchMARL
algorithm runs on it (``--algorithm mappo | ippo | qmix``, or any other config). By default the
task is batched: BenchMARL's ``on_policy_n_envs_per_worker`` episodes step in one vectorized core
(group ``"agents"``, as VMAS's tasks); ``--one-episode`` uses the ParallelEnv through
``PettingZooWrapper`` instead (group ``"agent"``, vectorised by BenchMARL with a ``SerialEnv``).

    pip install "coopvln[benchmarl]" && pip install benchmarl==1.5.2 --no-deps
    python examples/benchmarl_mappo.py --smoke

Prints one JSON line: iterations, env_steps, illegal_moves, first and last loss,
seconds_per_iteration and env_steps_per_second of collection (frames, i.e. episode-steps).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

from benchmarl.algorithms import IppoConfig, MappoConfig, QmixConfig
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig

from coopvln_env.integrations.benchmarl import task

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig, "qmix": QmixConfig}


class Recorder(Callback):
    """Counts illegal moves in every collected batch (from the env's infos), keeps the losses and
    times the collection (from the end of one update to the next batch)."""

    def __init__(self, group: str):
        super().__init__()
        self.group = group
        self.illegal, self.losses, self.iterations = 0, [], 0
        self.collect_seconds, self._mark = 0.0, time.perf_counter()

    def on_setup(self):
        self._mark = time.perf_counter()

    def on_batch_collected(self, batch):
        self.collect_seconds += time.perf_counter() - self._mark
        info = batch.get(("next", self.group, "info"))
        self.illegal += int(info["illegal_move"].sum() + info["send_blocked"].sum())
        self.iterations += 1

    def on_train_end(self, training_td, group):
        loss = sum(training_td[k].mean() for k in training_td.keys() if str(k).startswith("loss"))
        self.losses.append(float(loss))
        self._mark = time.perf_counter()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="2 tiny iterations")
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--frames", type=int, default=1024, help="env steps per iteration")
    p.add_argument("--num-envs", type=int, default=64, help="episodes stepped together")
    p.add_argument("--algorithm", choices=sorted(ALGORITHMS), default="mappo")
    p.add_argument("--one-episode", action="store_true", help="the PettingZooWrapper path instead")
    args = p.parse_args()
    if args.smoke:
        args.iterations, args.frames, args.num_envs = 2, 128, 16
    if args.one_episode:
        args.num_envs = min(args.num_envs, 2)  # a SerialEnv of ParallelEnvs: one episode at a time
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_iters, cfg.max_n_frames = args.iterations, None
    cfg.on_policy_collected_frames_per_batch = args.frames
    cfg.on_policy_n_envs_per_worker = cfg.off_policy_n_envs_per_worker = args.num_envs
    cfg.on_policy_n_minibatch_iters, cfg.on_policy_minibatch_size = 1, 64
    cfg.off_policy_collected_frames_per_batch = args.frames
    cfg.off_policy_n_optimizer_steps, cfg.off_policy_train_batch_size = 1, 64
    cfg.off_policy_init_random_frames = 0
    cfg.evaluation, cfg.loggers, cfg.create_json, cfg.checkpoint_interval = False, [], False, 0
    cfg.render, cfg.checkpoint_at_end = False, False
    cfg.save_folder = tempfile.mkdtemp(prefix="coopvln_benchmarl_")
    rec = Recorder("agent" if args.one_episode else "agents")
    experiment = Experiment(
        task=task(batched=not args.one_episode, budget=3),
        algorithm_config=ALGORITHMS[args.algorithm].get_from_yaml(),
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
        "env_steps_per_second": round(int(experiment.total_frames) / max(rec.collect_seconds, 1e-9), 1),
        "algorithm": args.algorithm,
        "path": "one_episode" if args.one_episode else "batched",
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
