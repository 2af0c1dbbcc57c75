"""coopvln-v0: bandwidth-constrained cooperative VLN on the Matterport3D navigation graph.

Entry points, PettingZoo style: ``parallel_env(**options)`` (a ParallelEnv), ``env(**options)``
(the AEC form through ``parallel_to_aec``) and ``raw_env`` (the ParallelEnv class).

Version History
---------------
- v0: first release. Observations, actions, rewards and termination as in docs/environment.md.
  Any change to them bumps the version.
"""

from __future__ import annotations

from pettingzoo.utils.conversions import parallel_to_aec

from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

raw_env = CoopVLNParallelEnv


def parallel_env(**options) -> CoopVLNParallelEnv:
    """The ParallelEnv; ``options`` are world flags and EnvConfig fields (see docs/environment.md)."""
    return CoopVLNParallelEnv(**options)


def env(**options):
    """The AEC form of the same environment (agents act in turn; PettingZoo's ``parallel_to_aec``)."""
    return parallel_to_aec(parallel_env(**options))
