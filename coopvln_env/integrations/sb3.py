"""Stable-Baselines3: parameter-shared VecEnvs with masks, batched over the core or through SuperSuit.

Two paths, one layout (each agent is one SB3 env slot, one ``Discrete((K+1)*2)`` action, a flat
Box observation, ``action_masks()`` for sb3-contrib's ``MaskablePPO``):

- **Batched** (:func:`make_batched_vec_env`, the default): :class:`CoopVLNVecEnv` steps one
  vectorized core of E episodes (``num_envs = E * N``) through the Gymnasium view
  :class:`~coopvln_env.integrations.gym_vector.CoopVLNVectorEnv`: E*N transitions per call and no
  per-agent dicts. How a finished agent's slot idles until its episode restarts is described there.
- **SuperSuit** (:func:`make_vec_env`): one ParallelEnv per copy, vectorised by SuperSuit.

With ``message_source="token"`` the paths differ in the action only: the batched VecEnv's is
``MultiDiscrete([2(K+1), V, ..., V])`` (move x send, then each token; ``action_masks()`` the
concatenated per-dimension masks, as ``MaskablePPO`` reads them), SuperSuit's the flat view's joint
``Discrete(2(K+1) * V**T)`` (:mod:`coopvln_env.integrations.flat`).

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


def _batched_vec_env_class():
    from stable_baselines3.common.vec_env import VecEnv

    class CoopVLNVecEnv(VecEnv):
        """SB3 VecEnv of E*N agent slots over one vectorized core (see the module docstring).

        Each ``step_wait`` returns ``(obs (E*N, F), rewards (E*N,), dones (E*N,), infos)``: a slot is
        done when its agent finishes and again when its idle stretch ends (the episode restarts
        at once; ``infos[i]["terminal_observation"]`` is the slot's last observation, and
        ``"TimeLimit.truncated"`` marks a finish by ``max_steps``). At the agent's own finish its
        info holds ``"episode": {"r", "l"}`` (the agent's return and steps) and ``"is_success"``, so
        SB3's ``ep_info_buffer`` logs agent-episodes and never idle stretches.
        ``illegal_moves`` counts moves into padded slots plus sends with no budget left.
        """

        def __init__(self, venv):
            self.venv = venv
            self.single_observation_space = venv.single_observation_space["observation"]
            super().__init__(venv.num_envs, self.single_observation_space, venv.single_action_space)
            self.masks = np.ones((venv.num_envs, venv.mask_size), dtype=bool)
            self.illegal_moves = 0
            self._actions = None

        def reset(self):
            seed = self._seeds[0]
            options = self._options[0] or None
            obs, self.masks = self.venv.reset_arrays(seed=seed, options=options)
            self._reset_seeds()
            self._reset_options()
            return obs

        def step_async(self, actions) -> None:
            self._actions = actions

        def step_wait(self):
            s = self.venv.step_arrays(self._actions)
            self.masks = s.action_mask
            info = s.infos
            self.illegal_moves += int(info["illegal_move"].sum() + info["send_blocked"].sum())
            infos = [{} for _ in range(self.num_envs)]
            finished, truncated = s.agent_finished, s.truncated
            for slot, last in zip(s.final_slots.tolist(), s.final_observation):
                entry = infos[slot]
                entry["terminal_observation"] = last
                entry["TimeLimit.truncated"] = bool(truncated[slot])
                if finished[slot]:
                    entry["episode"] = {"r": float(info["agent_return"][slot]), "l": int(info["step"][slot])}
                    entry["is_success"] = bool(info["success"][slot])
            return s.observation, s.reward, s.terminated | s.truncated, infos

        def action_masks(self) -> np.ndarray:
            """(E*N, A) bool masks of the last observations (sb3-contrib's MaskablePPO reads them)."""
            return self.masks

        def close(self) -> None:
            self.venv.close()

        # The slots share one core: attributes and methods are the VecEnv's, answered per slot.
        def get_attr(self, attr_name, indices=None):
            target = self if attr_name == "action_masks" else self.venv
            value = getattr(target, attr_name)
            return [value] * len(list(self._get_indices(indices)))

        def set_attr(self, attr_name, value, indices=None) -> None:
            setattr(self.venv, attr_name, value)

        def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
            idx = list(self._get_indices(indices))
            if method_name == "action_masks":
                return list(self.masks[idx])
            result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
            return [result] * len(idx)

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(list(self._get_indices(indices)))

    CoopVLNVecEnv.__module__, CoopVLNVecEnv.__qualname__ = __name__, "CoopVLNVecEnv"
    return CoopVLNVecEnv


def __getattr__(name: str):
    # Built on first access (it subclasses SB3's VecEnv) and cached here, so it pickles by reference.
    if name == "CoopVLNVecEnv":
        globals()[name] = cls = _batched_vec_env_class()
        return cls
    if name == "MaskedVecEnv":
        globals()[name] = cls = _masked_vec_env_class()
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_batched_vec_env(num_episodes: int = 1, seed: int | None = None, **options):
    """One vectorized core of ``num_episodes`` episodes as an SB3 VecEnv of ``num_episodes * N`` slots.

    Args:
        num_episodes: E, episodes stepped together in arrays.
        seed: the core's seed (SB3's ``seed()`` before ``reset()`` re-seeds it).
        **options: world flags and EnvConfig fields (``message_source`` defaults to ``"observation"``;
            ``"token"`` makes the action ``MultiDiscrete([2(K+1), V, ..., V])`` with concatenated
            masks, see :mod:`coopvln_env.integrations.gym_vector`).
    """
    from coopvln_env.integrations.gym_vector import CoopVLNVectorEnv

    return __getattr__("CoopVLNVecEnv")(CoopVLNVectorEnv(num_episodes, seed=seed, **options))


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
    return __getattr__("MaskedVecEnv")(venv)
