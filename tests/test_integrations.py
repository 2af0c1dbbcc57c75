"""Other trainers consume the env as they are: TorchRL's PettingZooWrapper and SuperSuit's vector env.

(RLlib needs ``FlattenObservations(multi_agent=True)``; its 700 MB install stays out of the test
extra, so that test runs only where ray is installed.)
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from coopvln_env.pettingzoo_env import CoopVLNParallelEnv


def test_torchrl_wrapper_specs_and_rollout(corridor_world):
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = PettingZooWrapper(
            CoopVLNParallelEnv(corridor_world, split="val_unseen", absorbing=True), use_mask=True, seed=0
        )
        check_env_specs(env)
        td = env.rollout(10)
    assert td["agent", "observation", "candidates"].shape[1:] == (2, 15, 8)
    assert set(td["agent", "action"].keys()) == {"move", "send", "message"}


def test_supersuit_vector_env_with_absorbing_agents(corridor_world):
    ss = pytest.importorskip("supersuit")
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", absorbing=True)
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    obs, _ = venv.reset(seed=0)
    assert obs["candidates"].shape == (2, 15, 8)
    for _ in range(30):
        acts = {
            "move": np.full(2, 15),
            "send": np.zeros(2, dtype=np.int64),
            "message": np.zeros((2, 512), np.float32),
        }
        obs, rew, term, trunc, _ = venv.step(acts)
        assert rew.shape == (2,)


def test_rllib_flattened_observations(corridor_world):
    pytest.importorskip("ray.rllib")
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    env = ParallelPettingZooEnv(CoopVLNParallelEnv(corridor_world, split="val_unseen", absorbing=True))
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"agent_0", "agent_1"}
