"""The flat-discrete view: one ``Discrete((K+1)*2)`` action, one ``action_mask``, a flat observation.

Action ``a`` means ``move = a // 2`` and ``send = a % 2``. ``action_mask[a]`` is
``move_mask[move] * send_mask[send]``, so a masked sampler can choose neither a padded slot nor a
send with no budget left. This is the layout BenchMARL, TorchRL and SB3's maskable algorithms
read with no glue (PettingZoo's classic envs use it too): each observation is
``{"observation": (F,) float32, "action_mask": (2*(K+1),) int8}``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coopvln_env.errors import ActionError, ConfigError
from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

MASK_KEYS = ("move_mask", "send_mask")


def flatten_space(space: spaces.Dict) -> tuple[spaces.Box, list[tuple[str, int, float]]]:
    """The flat Box of a Dict of Boxes, and its layout ``[(key, size, scale)]`` in key order.

    Integer fields (token ids, feature rows) are divided by their upper bound, so every entry of
    the flat vector is a float of moderate size that an MLP can take as it is.
    """
    layout = []
    for key, sub in space.spaces.items():
        if not isinstance(sub, spaces.Box):
            raise ConfigError(f"observation field {key!r} is {sub}, not a Box: cannot flatten it")
        integer = np.issubdtype(sub.dtype, np.integer) and key not in MASK_KEYS
        high = float(np.max(sub.high)) if integer else 1.0
        layout.append((key, int(np.prod(sub.shape)), high if high > 1.0 else 1.0))
    size = sum(n for _, n, _ in layout)
    return spaces.Box(-np.inf, np.inf, (size,), np.float32), layout


def flatten_observation(obs: Mapping[str, np.ndarray], layout: list[tuple[str, int, float]]) -> np.ndarray:
    """One agent's Dict observation as the flat float32 vector of :func:`flatten_space`."""
    parts = [np.asarray(obs[k], dtype=np.float32).reshape(-1) / s for k, _, s in layout]
    return np.concatenate(parts)


def count_illegal(infos: Mapping[str, Mapping]) -> int:
    """Moves into padded slots plus sends with no budget left, in one step's per-agent infos."""
    return sum(int(bool(i.get("illegal_move"))) + int(bool(i.get("send_blocked"))) for i in infos.values())


class FlatDiscreteParallelEnv(ParallelEnv):
    """A PettingZoo ParallelEnv over :class:`CoopVLNParallelEnv` with flat actions and observations.

    The wrapped env must have ``message_source="observation"`` (no continuous message in the
    action). Infos are the wrapped env's, unchanged, so ``illegal_move`` and ``send_blocked``
    still count what a policy got wrong.
    """

    def __init__(self, env: CoopVLNParallelEnv):
        if "message" in env.core.action_checker.fields:
            raise ConfigError(
                'the flat-discrete wrapper needs message_source="observation": a continuous message '
                "cannot be part of one Discrete action"
            )
        self.env = env
        self.possible_agents = list(env.possible_agents)
        self.agents: list[str] = []
        self.metadata = dict(env.metadata, name="coopvln_flat_v0")
        self.render_mode = env.render_mode
        self.num_moves = env.core.max_candidates + 1
        flat, self._layout = flatten_space(env.core.single_observation_space)
        n = 2 * self.num_moves
        self._action_space = spaces.Discrete(n)
        self._observation_space = spaces.Dict(
            {"observation": flat, "action_mask": spaces.Box(0, 1, (n,), np.int8)}
        )

    # PettingZoo requires the very same space object on every call.
    def observation_space(self, agent: str) -> spaces.Dict:
        self.env._check_agent(agent)
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Discrete:
        self.env._check_agent(agent)
        return self._action_space

    def _convert(self, obs: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, dict[str, np.ndarray]]:
        out = {}
        for a, o in obs.items():
            mask = (o["move_mask"][:, None] * o["send_mask"][None, :]).astype(np.int8).reshape(-1)
            out[a] = {"observation": flatten_observation(o, self._layout), "action_mask": mask}
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.env.agents)
        return self._convert(obs), infos

    def step(self, actions: Mapping[str, int]):
        nested = {}
        for a, act in actions.items():
            a_int = int(np.asarray(act).reshape(-1)[0]) if np.ndim(act) else int(act)
            if not 0 <= a_int < self._action_space.n:
                raise ActionError(f"{a}: action {a_int} outside [0, {self._action_space.n})")
            nested[a] = {"move": a_int // 2, "send": a_int % 2}
        obs, rew, term, trunc, infos = self.env.step(nested)
        self.agents = list(self.env.agents)
        return self._convert(obs), rew, term, trunc, infos

    def render(self):
        return self.env.render()

    def close(self) -> None:
        self.env.close()

    def state(self) -> np.ndarray:
        return self.env.state()


def flat_discrete_env(**options) -> FlatDiscreteParallelEnv:
    """``parallel_env(**options)`` behind the flat-discrete wrapper, with the options it needs.

    ``message_source`` defaults to ``"observation"`` here; pass ``absorbing=True`` for trainers
    that need a fixed set of agents (SuperSuit, SB3, BenchMARL, TorchRL).
    """
    options.setdefault("message_source", "observation")
    return FlatDiscreteParallelEnv(CoopVLNParallelEnv(**options))
