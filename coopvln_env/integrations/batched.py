"""What the batched trainer adapters share: building the core, resetting some of its episodes, the
flat-discrete layout of its observations and the per-agent episode records.

The batched adapters (:mod:`coopvln_env.integrations.torchrl_batched` for TorchRL and BenchMARL,
:mod:`coopvln_env.integrations.gym_vector` for Gymnasium and SB3) step one
:class:`~coopvln_env.core.VectorCoopVLN` (or its torch twin) of E episodes x N agents, with
``autoreset=False``: they restart finished episodes themselves, at once, with
:func:`reset_episodes`. The action is the flat-discrete one of
:mod:`coopvln_env.integrations.flat` (``a = 2 * move + send``, one ``Discrete((K+1)*2)`` with one
mask), and the observation the same flat float32 vector as there, so a policy trained on one
adapter reads the other's observations. With ``message_source="token"`` the TorchRL adapter takes
the flat view's joint move x send x token action, and the Gymnasium/SB3 one a ``MultiDiscrete``
``[2(K+1), V, ..., V]`` (see :class:`FlatLayout`).

This module is numpy only; the array library of a torch core is reached through ``core.xp``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.errors import ConfigError
from coopvln_env.integrations.flat import (
    check_joint_size,
    flatten_space,
    joint_mask,
    one_hot,
    split_joint_action,
    token_codes,
)
from coopvln_env.worlds import WORLD_KEYS, World, world_from_flags


def make_core(num_envs: int, world_obj: World | None = None, seed: int | None = None, **options):
    """A numpy :class:`VectorCoopVLN` for a batched adapter: ``autoreset=False`` and, by default,
    ``message_source="observation"`` (a continuous message cannot be part of a Discrete action;
    ``"token"`` is accepted too).

    Args:
        num_envs: E, the episodes stepped together.
        world_obj: a loaded world (else the world flags among ``options`` load one).
        seed: the core's seed (episode draws).
        **options: world flags and :class:`EnvConfig` fields, as for the ParallelEnv.
    """
    world_obj, cfg = core_config(world_obj, **options)
    return VectorCoopVLN(world_obj, num_envs=num_envs, config=cfg, seed=seed)


def core_config(world_obj: World | None = None, **options) -> tuple[World, EnvConfig]:
    """The world and :class:`EnvConfig` of :func:`make_core` (the torch core's factory uses them too)."""
    world_flags = {k: options.pop(k) for k in WORLD_KEYS if k in options}
    options.setdefault("message_source", "observation")
    options.pop("absorbing", None)  # a ParallelEnv option: the batched adapters always absorb
    if options.get("autoreset", False):
        raise ConfigError("the batched adapters reset finished episodes themselves: autoreset must be False")
    cfg = EnvConfig.from_kwargs(**{**options, "autoreset": False})
    if cfg.message_source not in DISCRETE_SOURCES:
        raise ConfigError(
            'the batched adapters need message_source="observation" or "token": a continuous message '
            "cannot be part of a discrete action"
        )
    if world_obj is None:
        world_obj = world_from_flags(cfg.feature_dtype, **world_flags)
    elif world_flags:
        raise ConfigError("pass either a loaded world or world flags, not both")
    return world_obj, cfg


def check_core(core: VectorCoopVLN) -> None:
    """Refuse a core the batched adapters cannot drive (autoreset on, or a message in the action)."""
    if core.config.autoreset:
        raise ConfigError(
            "the batched adapters reset finished episodes themselves: build the core with autoreset=False"
        )
    if core.config.message_source not in DISCRETE_SOURCES:
        raise ConfigError('the batched adapters need message_source="observation" or "token"')


DISCRETE_SOURCES = ("observation", "token")
"""The message sources the batched adapters drive (a continuous message has no discrete action)."""


def reset_episodes(core: VectorCoopVLN, envs, episode_indices=None) -> dict:
    """Start new episodes in the envs ``envs`` of ``core`` (the others go on untouched): the core's
    :meth:`~coopvln_env.core.VectorCoopVLN.reset_at`; returns every env's observations."""
    return core.reset_at(envs, episode_indices)


@dataclass(frozen=True)
class FlatLayout:
    """Where each observation field sits in the flat vector, and the flat action's size.

    ``fields`` is ``[(key, start, stop, scale, classes)]`` in the order of :func:`flatten_space`
    (integer fields divided by their upper bound, received token ids one-hot over ``classes``),
    so the flat vector is the flat-discrete wrapper's. ``num_actions`` is the joint
    ``2(K+1) * V**T`` of that wrapper (``2(K+1)`` without tokens); ``vocab_size`` (V, or None
    without tokens) and ``message_tokens`` (T) describe the token part.
    """

    size: int
    num_actions: int
    fields: list[tuple[str, int, int, float, int]] = field(default_factory=list)
    num_moves: int = 0
    vocab_size: int | None = None
    message_tokens: int = 0

    @classmethod
    def of(cls, core: VectorCoopVLN, joint: bool = True) -> FlatLayout:
        """The layout of ``core``; ``joint=False`` skips the joint action's size check (an adapter
        with a factored token action)."""
        flat, layout = flatten_space(core.single_observation_space)
        fields, start = [], 0
        for f in layout:
            fields.append((f.key, start, start + f.size, f.scale, f.classes))
            start += f.size
        moves = core.max_candidates + 1
        v, t = core.vocab_size, core.msg_dim if core.vocab_size is not None else 0
        if v is None:
            num_actions = 2 * moves
        elif joint:
            num_actions = check_joint_size(moves, v, t)
        else:
            num_actions = 2 * moves * token_codes(v, t)
        return cls(int(flat.shape[0]), num_actions, fields, moves, v, t)

    @property
    def codes(self) -> int:
        """V**T token combinations per move x send (1 without tokens)."""
        return token_codes(self.vocab_size, self.message_tokens)

    def flatten_numpy(self, obs: dict, out: np.ndarray | None = None) -> np.ndarray:
        """The (E, N, F) float32 observation of the core's (E, N, ...) numpy ``obs``."""
        e, n = obs["move_mask"].shape[:2]
        if out is None:
            out = np.empty((e, n, self.size), dtype=np.float32)
        for key, a, b, scale, classes in self.fields:
            part = out[..., a:b]
            if classes:
                part[...] = one_hot(obs[key].reshape(e, n, -1), classes).reshape(e, n, b - a)
                continue
            part[...] = obs[key].reshape(e, n, b - a)
            if scale != 1.0:
                part *= np.float32(1.0 / scale)
        return out


def action_mask_numpy(obs: dict, codes: int = 1) -> np.ndarray:
    """(E, N, 2(K+1) * codes) bool: ``mask[..., (2*move + send) * codes + c] = move_mask[move] &
    send_mask[send]`` for every token code ``c`` (``codes`` = V**T, 1 without tokens), except that
    with no send possible only code 0 is legal (:func:`~coopvln_env.integrations.flat.joint_mask`)."""
    move, send = obs["move_mask"].view(np.bool_), obs["send_mask"].view(np.bool_)
    e, n = move.shape[:2]
    mask = (move[..., :, None] & send[..., None, :]).reshape(e, n, -1)
    return mask if codes == 1 else joint_mask(mask, send[..., 1], codes)


def split_action(action, codes: int = 1):
    """``(move, send)`` of flat-discrete actions (numpy arrays or tensors alike); with tokens
    (``codes`` = V**T) the joint action's ``(move, send, code)`` (:func:`split_joint_action`)."""
    if codes == 1:
        return action // 2, action % 2
    return split_joint_action(action, codes)


@dataclass
class EpisodeRecord:
    """One finished episode of one env: the per-agent outcome (the ParallelEnv's final infos)."""

    episode_index: int
    success: list[bool]
    steps: list[int]
    transmissions: list[int]
    distance_to_goal: list[float]
    stopped: list[bool]
    returns: list[float]
    illegal_moves: int

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class EpisodeRecorder:
    """Per-agent returns and illegal moves accumulated on the host, and the episodes that finished.

    Kept by the numpy adapters, and by the torch one on request (it reads the core's state back).
    Finished episodes are kept as arrays, one chunk per step; :meth:`pop` builds the records.
    """

    FIELDS = (
        "episode_index",
        "success",
        "steps",
        "transmissions",
        "distance_to_goal",
        "stopped",
        "returns",
        "illegal_moves",
    )

    def __init__(self, num_envs: int, num_agents: int):
        self.returns = np.zeros((num_envs, num_agents))
        self.illegal = np.zeros(num_envs, dtype=np.int64)
        self.stopped = np.zeros((num_envs, num_agents), dtype=bool)
        self._chunks: list[tuple[np.ndarray, ...]] = []

    def start(self, envs) -> None:
        self.returns[envs] = 0.0
        self.illegal[envs] = 0
        self.stopped[envs] = False

    def add(self, rewards, stopped, illegal) -> None:
        self.returns += rewards
        self.stopped |= stopped
        self.illegal += illegal.sum(axis=1)

    def close(self, core: VectorCoopVLN, envs: np.ndarray) -> None:
        """Keep the episodes of ``envs`` ((count,) host ints), which just ended, from the core's state."""
        n = core.num_agents
        to_host = core.xp.to_host
        envs = np.asarray(envs)
        agent = (envs[:, None] * n + np.arange(n)).reshape(-1)

        def per_agent(a):
            return np.asarray(to_host(a))[agent].reshape(-1, n)

        self._chunks.append(
            (
                np.asarray(to_host(core.episode_index))[envs],
                per_agent(core.success),
                per_agent(core.steps),
                per_agent(core.used),
                per_agent(core.dist),
                self.stopped[envs],
                self.returns[envs],
                self.illegal[envs],
            )
        )

    def pop_arrays(self) -> dict[str, np.ndarray]:
        """The episodes finished since the last pop, as arrays: (count,) or (count, N) per field."""
        chunks, self._chunks = self._chunks, []
        if not chunks:
            n = self.returns.shape[1]
            empty = (
                (np.zeros(0, np.int64),)
                + tuple(np.zeros((0, n)) for _ in range(6))
                + (np.zeros(0, np.int64),)
            )
            chunks = [empty]
        return {name: np.concatenate(parts) for name, parts in zip(self.FIELDS, zip(*chunks))}

    def pop(self) -> list[EpisodeRecord]:
        """The episodes finished since the last pop, one record each, in the order they finished."""
        a = self.pop_arrays()
        cols = {k: v.tolist() for k, v in a.items()}
        return [
            EpisodeRecord(
                int(cols["episode_index"][i]),
                [bool(x) for x in cols["success"][i]],
                [int(x) for x in cols["steps"][i]],
                [int(x) for x in cols["transmissions"][i]],
                cols["distance_to_goal"][i],
                [bool(x) for x in cols["stopped"][i]],
                cols["returns"][i],
                int(cols["illegal_moves"][i]),
            )
            for i in range(len(cols["episode_index"]))
        ]
