"""SuperSuit + Stable-Baselines3: the vectorised env with parameter sharing and masks.

SuperSuit needs a fixed set of agents (``absorbing=True``: its vector env refuses a varying
number, and ``black_death_v3`` refuses Dict observations) and SB3 needs one Box observation and
one Discrete action: the flat-discrete view gives both. Each agent becomes one SB3 env (one
shared policy); :class:`MaskedVecEnv` keeps the ``action_mask`` out of the observation and
answers sb3-contrib's ``action_masks()`` with it, so ``MaskablePPO`` samples only legal actions.
"""

from __future__ import annotations

import numpy as np

from coopvln_env.errors import ConfigError
from coopvln_env.integrations.flat import flat_discrete_env


def _masked_vec_env_class():
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class MaskedVecEnv(VecEnvWrapper):
        """SB3 VecEnv of flat observations; ``action_masks()`` gives the masks of the last observations."""

        def __init__(self, venv):
            space = venv.observation_space
            super().__init__(venv, observation_space=space["observation"])
            self.masks = np.ones((venv.num_envs, venv.action_space.n), dtype=bool)
            self.illegal_moves = 0  # padded-slot moves plus blocked sends, from the env's infos

        def _split(self, obs):
            self.masks = np.asarray(obs["action_mask"], dtype=bool)
            return np.asarray(obs["observation"], dtype=np.float32)

        def seed(self, seed=None):
            # SuperSuit's SB3 wrapper has no seed(); its vector env is seeded through reset.
            self._seed = seed
            return [seed] * self.num_envs

        def reset(self):
            seed, self._seed = getattr(self, "_seed", None), None
            return self._split(self.venv.venv.reset(seed=seed)[0] if seed is not None else self.venv.reset())

        def step_wait(self):
            obs, rew, done, infos = self.venv.step_wait()
            self.illegal_moves += sum(
                int(bool(i.get("illegal_move"))) + int(bool(i.get("send_blocked"))) for i in infos
            )
            return self._split(obs), rew, done, infos

        def action_masks(self) -> np.ndarray:
            return self.masks

        def has_attr(self, attr_name) -> bool:
            return attr_name == "action_masks" or hasattr(self.venv, attr_name)

        # sb3-contrib asks a VecEnv through get_attr / env_method; answer for the whole batch.
        def get_attr(self, attr_name, indices=None):
            if attr_name == "action_masks":
                return [self.action_masks] * self.num_envs
            return self.venv.get_attr(attr_name, indices)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            if method_name == "action_masks":
                return list(self.masks)
            return self.venv.env_method(method_name, *args, indices=indices, **kwargs)

    MaskedVecEnv.__module__, MaskedVecEnv.__qualname__ = __name__, "MaskedVecEnv"
    return MaskedVecEnv


def make_vec_env(num_copies: int = 1, **options):
    """``num_copies`` flat-discrete envs as one SB3 VecEnv of ``num_copies * num_agents`` agent slots.

    Args:
        num_copies: copies of the env stepped together (SuperSuit's ``concat_vec_envs_v1``).
        **options: ParallelEnv options; ``absorbing=False`` is refused (SuperSuit needs fixed agents).
    """
    if options.get("absorbing", True) is not True:
        raise ConfigError("SuperSuit needs absorbing=True: its vector env refuses a varying number of agents")
    import supersuit as ss

    env = flat_discrete_env(**{**options, "absorbing": True})
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, num_copies, num_cpus=0, base_class="stable_baselines3")
    return _masked_vec_env_class()(venv)
