"""The training configs and grids of ``coopvln benchmark [--quick]`` and ``coopvln reproduce``."""

from __future__ import annotations

from typing import Any

from agents.benchmark.spec import BenchmarkSpec
from agents.benchmark.suites import PAPER_GRIDS, PAPER_QUICK_GRIDS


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


def reproduce_specs(
    world: dict[str, Any], *, quick: bool, seeds: tuple[int, ...] | None, threads: int
) -> list[BenchmarkSpec]:
    """The grids ``reproduce`` runs into one directory (each also evaluates ``baseline``).

    main: the paper's policies and the message controls at B = 1, 3, 5, unlimited (Tables 2-4,
    the claims); no-comm: B = 0 (Table 1's "No Comm"); ablation: REINFORCE and plain BCE
    (at B = 3 with ``--quick``, every budget otherwise); open loop: Table 1 beside the closed loop.
    The grids are the ``paper`` suite's (:data:`agents.benchmark.suites.PAPER_GRIDS`); without
    ``--suite`` they run on val_seen and val_unseen with seeds 0-2 (``--quick``: 0-1) and the
    training config without a recipe tag, as ``coopvln reproduce`` always has.
    """
    train = benchmark_train_config(quick).to_dict()
    seeds = seeds or ((0, 1) if quick else (0, 1, 2))
    common: dict[str, Any] = dict(
        world=world,
        train=train,
        seeds=seeds,
        splits=("val_seen", "val_unseen"),
        max_episodes=100 if quick else None,
        threads=threads,
    )
    grids = PAPER_QUICK_GRIDS if quick else PAPER_GRIDS
    return [
        BenchmarkSpec(policies=g.policies, budgets=g.budgets, protocols=g.protocols, **common) for g in grids
    ]
