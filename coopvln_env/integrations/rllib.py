"""RLlib (new API stack): a MultiAgentEnv that ends episodes correctly, and a PPO module that masks.

Two fixes over ``ParallelPettingZooEnv`` + the default module (docs/integrations.md):

- **Episode end.** RLlib's wrapper sets ``terminateds["__all__"] = all(terminateds)`` and the same
  for truncations, so when the last agents finish on one step, one by STOP and one by
  ``max_steps``, neither ``__all__`` is set, the episode never ends and the next ``step`` raises
  ``ActionError: step() called with no live agents``. :class:`CoopVLNMultiAgentEnv` sets ``__all__``
  exactly when the env has no live agent left.
- **Masks.** Each observation is ``{"observations": flat (F,), "action_mask": (K+3,)}``: the move
  mask then the send mask, the layout of the logits RLlib's distribution reads for the
  ``Dict(move, send)`` action. :class:`MaskedPPOTorchRLModule` adds ``log(mask)`` to those logits,
  so no padded slot and no send without budget is ever sampled.

ray and torch are imported only when the env or the module is first used.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from coopvln_env.errors import ConfigError
from coopvln_env.integrations.flat import count_illegal, flatten_observation, flatten_space
from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

ENV_NAME = "coopvln_rllib"


def episode_end_flags(terminations: dict, truncations: dict, live_agents: list[str]) -> tuple[bool, bool]:
    """RLlib's ``(terminateds["__all__"], truncateds["__all__"])`` for one step of the ParallelEnv.

    The episode is over exactly when no agent is live any more; it counts as terminated when
    every agent that finished on this step stopped, else as truncated (a mixed stop/timeout
    ends it too, where ``all()`` over either dict alone would not).
    """
    if live_agents:
        return False, False
    stopped_all = all(terminations.values())
    return stopped_all, not stopped_all


def _module_class():
    """Build :class:`MaskedPPOTorchRLModule` on first use (it subclasses RLlib's torch module)."""
    import torch
    from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
    from ray.rllib.core.columns import Columns
    from ray.rllib.utils.torch_utils import FLOAT_MIN

    def split(batch: dict) -> tuple[Any, dict]:
        obs = batch[Columns.OBS]
        if not isinstance(obs, dict):
            return None, batch
        return obs["action_mask"], {**batch, Columns.OBS: obs["observations"]}

    def masked(out: dict, mask) -> dict:
        if mask is not None:
            out[Columns.ACTION_DIST_INPUTS] = out[Columns.ACTION_DIST_INPUTS] + torch.clamp(
                torch.log(mask), min=FLOAT_MIN
            )
        return out

    class MaskedPPOTorchRLModule(DefaultPPOTorchRLModule):
        """PPO's default torch module on ``obs["observations"]``, with ``obs["action_mask"]`` on its logits."""

        def __init__(self, *, observation_space=None, **kwargs):
            self.masked_observation_space = observation_space
            if isinstance(observation_space, spaces.Dict):
                observation_space = observation_space["observations"]
            super().__init__(observation_space=observation_space, **kwargs)

        def setup(self):
            super().setup()  # builds the encoder for the flat Box
            if self.masked_observation_space is not None:
                self.observation_space = self.masked_observation_space

        def _forward(self, batch, **kwargs):
            mask, batch = split(batch)
            return masked(super()._forward(batch, **kwargs), mask)

        def _forward_train(self, batch, **kwargs):
            mask, batch = split(batch)
            return masked(super()._forward_train(batch, **kwargs), mask)

        def compute_values(self, batch, embeddings=None):
            return super().compute_values(split(batch)[1], embeddings)

    MaskedPPOTorchRLModule.__module__, MaskedPPOTorchRLModule.__qualname__ = (
        __name__,
        "MaskedPPOTorchRLModule",
    )
    return MaskedPPOTorchRLModule


def _env_class():
    """Build :class:`CoopVLNMultiAgentEnv` on first use (it subclasses RLlib's MultiAgentEnv)."""
    from ray.rllib.env.multi_agent_env import MultiAgentEnv

    class CoopVLNMultiAgentEnv(MultiAgentEnv):
        """coopvln as an RLlib MultiAgentEnv: flat masked observations, the ``Dict(move, send)`` action.

        Args:
            config: ParallelEnv options (RLlib's ``env_config``); ``message_source`` defaults to
                ``"observation"``, since RLlib's default module cannot sample a 512-d message well.
        """

        def __init__(self, config: dict | None = None):
            super().__init__()
            options = dict(config or {})
            options.setdefault("message_source", "observation")
            self.par_env = env = CoopVLNParallelEnv(**options)
            if "message" in env.core.action_checker.fields:
                raise ConfigError('the RLlib integration needs message_source="observation"')
            self.possible_agents = list(env.possible_agents)  # env order, not set order
            self.agents = list(self.possible_agents)
            flat, self._layout = flatten_space(env.core.single_observation_space)
            k1 = env.core.max_candidates + 1
            one_obs = spaces.Dict(
                {"observations": flat, "action_mask": spaces.Box(0.0, 1.0, (k1 + 2,), np.float32)}
            )
            self.observation_spaces = {a: one_obs for a in self.possible_agents}
            self.action_spaces = {a: env.core.single_action_space for a in self.possible_agents}
            self.observation_space = spaces.Dict(self.observation_spaces)
            self.action_space = spaces.Dict(self.action_spaces)

        def _convert(self, obs: dict) -> dict:
            return {
                a: {
                    "observations": flatten_observation(o, self._layout),
                    "action_mask": np.concatenate([o["move_mask"], o["send_mask"]]).astype(np.float32),
                }
                for a, o in obs.items()
            }

        def reset(self, *, seed=None, options=None):
            obs, infos = self.par_env.reset(seed=seed, options=options)
            self.agents = list(self.par_env.agents)
            return self._convert(obs), infos

        def step(self, action_dict):
            actions = {a: {k: int(v) for k, v in act.items()} for a, act in action_dict.items()}
            obs, rew, term, trunc, infos = self.par_env.step(actions)
            # RLlib requires every agent of a step's return (a finishing agent's last observation
            # too) to be in ``agents``; the finished ones leave it on the next step.
            self.agents = [a for a in self.possible_agents if a in obs]
            term["__all__"], trunc["__all__"] = episode_end_flags(term, trunc, list(self.par_env.agents))
            return self._convert(obs), rew, term, trunc, infos

        def render(self):
            return self.par_env.render()  # RLlib's wrapper passes an argument the env does not take

        def close(self):
            self.par_env.close()

    CoopVLNMultiAgentEnv.__module__, CoopVLNMultiAgentEnv.__qualname__ = __name__, "CoopVLNMultiAgentEnv"
    return CoopVLNMultiAgentEnv


def _callback_class():
    """Build :class:`IllegalMoveCounter` on first use (it subclasses RLlib's callback)."""
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class IllegalMoveCounter(RLlibCallback):
        """Logs ``illegal_moves`` (padded-slot moves plus sends with no budget) from the env's infos."""

        def on_episode_step(self, *, episode, metrics_logger=None, **kwargs):
            infos = episode.get_infos(-1)
            bad = count_illegal({a: i for a, i in infos.items() if isinstance(i, dict)})
            if metrics_logger is not None:
                metrics_logger.log_value("illegal_moves", bad, reduce="sum")

    IllegalMoveCounter.__module__, IllegalMoveCounter.__qualname__ = __name__, "IllegalMoveCounter"
    return IllegalMoveCounter


_LAZY = {
    "MaskedPPOTorchRLModule": _module_class,
    "CoopVLNMultiAgentEnv": _env_class,
    "IllegalMoveCounter": _callback_class,
}


def __getattr__(name: str):
    # The classes subclass RLlib's, so they are built on first access and cached as module
    # attributes: remote env runners unpickle them by reference to this module.
    if name in _LAZY:
        cls = _LAZY[name]()
        globals()[name] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_env(config: dict | None = None):
    """RLlib env creator: ``register_env(ENV_NAME, make_env)``."""
    return __getattr__("CoopVLNMultiAgentEnv")(config)


def register(name: str = ENV_NAME) -> str:
    """Register the env with Ray's registry under ``name`` and return the name."""
    from ray.tune.registry import register_env

    register_env(name, make_env)
    return name


def ppo_config(env_config: dict | None = None, *, hidden: tuple[int, ...] = (64, 64)):
    """A PPOConfig with one policy shared by every agent and the masked module; set the rest yourself.

    The caller chooses ``env_runners(num_env_runners=...)`` and ``training(...)``; with
    ``ray.init(address="auto")`` before ``build_algo()`` the env runners spread over a cluster.
    """
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    spec = RLModuleSpec(
        module_class=__getattr__("MaskedPPOTorchRLModule"),
        model_config=DefaultModelConfig(fcnet_hiddens=list(hidden), vf_share_layers=False),
    )
    return (
        PPOConfig()
        .environment(register(), env_config=dict(env_config or {}))
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *a, **k: "shared")
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={"shared": spec}))
        .callbacks(__getattr__("IllegalMoveCounter"))
    )
