"""The base training configs of ``coopvln benchmark [--quick]``, ``reproduce`` and the suites
(the grids are the suites', :mod:`agents.benchmark.suites`)."""

from __future__ import annotations


def tiny_train_config():
    """Smaller than ``TrainConfig.quick()``: the whole ``reproduce --quick`` grid fits in ~3 minutes."""
    from agents.training import TrainConfig

    return TrainConfig.quick(
        num_envs=32,
        phase1_updates=50,
        phase2_episodes=256,
        gate_epochs=20,
        gate_batch=64,  # fewer epochs left the gate near p = 0.5, firing at every step
        phase3_updates=10,
        reinforce_updates=10,
        calibration_episodes=64,
        eval_episodes=None,
        threads=1,
    )


def benchmark_train_config(quick: bool):
    """``--quick``: :func:`tiny_train_config`; else ``TrainConfig.quick()`` without end-of-phase validation.

    (The benchmark evaluates every run itself; the trainer's own validation pass would only
    cost time.)
    """
    from agents.training import TrainConfig

    return tiny_train_config() if quick else TrainConfig.quick(eval_episodes=None)
