"""Adapters for off-the-shelf MARL trainers, one module per trainer.

``flat`` (numpy only) turns the env into one ``Discrete((K+1)*2)`` action with a standard
``action_mask`` and a flat Box observation. ``rllib``, ``torchrl``, ``benchmarl`` and ``sb3`` hold
the fixes each trainer needs (docs/integrations.md); they import their trainer, and torch, only
inside their functions, so ``import coopvln_env`` stays torch-free.
"""

from __future__ import annotations

from coopvln_env.integrations.flat import (
    FlatDiscreteParallelEnv,
    count_illegal,
    flat_discrete_env,
    flatten_observation,
    flatten_space,
)

__all__ = [
    "FlatDiscreteParallelEnv",
    "count_illegal",
    "flat_discrete_env",
    "flatten_observation",
    "flatten_space",
]
