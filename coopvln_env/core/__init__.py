"""The vectorized core: the single implementation of the dynamics, batch-first."""

from __future__ import annotations

from coopvln_env.agent_ids import agent_ids
from coopvln_env.core.config import EnvConfig, RewardConfig
from coopvln_env.core.vector_env import VectorCoopVLN

__all__ = ["EnvConfig", "RewardConfig", "VectorCoopVLN", "agent_ids"]
