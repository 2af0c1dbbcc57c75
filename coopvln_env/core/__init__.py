"""The vectorized core, batch-first: the dynamics, written once over an array namespace (core/xp.py).

:class:`VectorCoopVLN` runs them in numpy; ``coopvln_env.core.torch_core.TorchVectorCoopVLN``
(imported on request only: it imports torch) runs the same code in torch on a device.
"""

from __future__ import annotations

from coopvln_env.agent_ids import agent_ids
from coopvln_env.core.config import EnvConfig, RewardConfig
from coopvln_env.core.vector_env import VectorCoopVLN

__all__ = ["EnvConfig", "RewardConfig", "VectorCoopVLN", "agent_ids"]
