"""A Gymnasium ``VectorEnv`` view of the core for parameter-shared training: one slot per agent x episode.

:class:`CoopVLNVectorEnv` steps one :class:`~coopvln_env.core.VectorCoopVLN` of E episodes x N
agents; its ``num_envs`` is E*N, slot ``e*N + n`` being agent ``n`` of episode ``e``. Every
slot has the flat-discrete action and observation of :mod:`coopvln_env.integrations.flat`, so
one policy is shared by every agent. SB3's ``VecEnv`` over it is
:func:`coopvln_env.integrations.sb3.make_batched_vec_env`.

**A finished agent whose episode goes on.** The core keeps a finished agent in the batch,
absorbing: only STOP (without send) is legal, and it earns nothing. Its slot therefore gets an
observation every step, and its transitions are:

1. the agent's own episode ends at its finish: ``terminated`` at its STOP, ``truncated`` at
   ``max_steps``, with ``infos["final_obs"]`` (the absorbing observation) and, in
   :class:`~coopvln_env.integrations.sb3` terms, an ``"episode"`` record of the agent's return
   and length;
2. it then idles, with the STOP-only mask, reward 0 and neither flag, until the last agent of its
   episode finishes; that step ends the idle stretch with ``terminated=True`` (an idle state is
   worth exactly 0, so nothing is bootstrapped through it into the next episode);
3. the episode is restarted in the same step (Gymnasium's same-step autoreset): the returned
   observation is the new episode's first, the last one is in ``infos["final_obs"]``.

A masked sampler (``MaskablePPO``) thus only ever picks STOP for an idle slot, which the core
ignores: no illegal move, no step counted, no transmission, so the per-agent metrics (``steps``,
``success``, ``transmissions_used``, the episode records of :attr:`CoopVLNVectorEnv.recorder`)
are exactly the ParallelEnv's. An agent that finishes last has an idle stretch of length 0.

**Tokens** (``message_source="token"``, V ids, T per message): the action becomes
``MultiDiscrete([2(K+1), V, ..., V])``, ``[2*move + send, token_1, ..., token_T]`` (the tokens are
ignored when ``send`` is 0), and ``action_mask`` the concatenation of the per-dimension masks,
``2(K+1) + T*V`` entries (the move x send mask, then for each token all ones while a send is
possible, else id 0 only: the tokens of a message that cannot go out stay out of a masked
sampler's log-probability), the layout
sb3-contrib's ``MaskablePPO`` reads for a ``MultiDiscrete`` action. The observation is the flat
view's (received ids one-hot).

Example:
    >>> from coopvln_env.integrations.gym_vector import CoopVLNVectorEnv
    >>> env = CoopVLNVectorEnv(4, budget=3)
    >>> obs, infos = env.reset(seed=0)
    >>> env.num_envs, obs["observation"].shape[0], env.metadata["autoreset_mode"].value
    (8, 8, 'SameStep')
    >>> import numpy as np
    >>> masks = obs["action_mask"].astype(bool)
    >>> actions = np.array([np.flatnonzero(m)[-1] for m in masks])
    >>> obs, rew, term, trunc, infos = env.step(actions)
    >>> rew.shape, int(infos["illegal_move"].sum())
    ((8,), 0)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.errors import ActionError
from coopvln_env.integrations.batched import (
    EpisodeRecorder,
    FlatLayout,
    action_mask_numpy,
    check_core,
    make_core,
    reset_episodes,
)
from coopvln_env.integrations.flat import token_id_mask


class SlotStep(NamedTuple):
    """One step of every slot, as flat arrays (what both the Gymnasium and the SB3 API build on)."""

    observation: np.ndarray
    """(B, F) float32, B = E*N: the next observation (a restarted episode's first)."""
    action_mask: np.ndarray
    """(B, A) bool."""
    reward: np.ndarray
    """(B,) float32."""
    terminated: np.ndarray
    """(B,) bool: the agent STOPped, or its idle stretch ended (see the module docstring)."""
    truncated: np.ndarray
    """(B,) bool: the agent ran out of steps."""
    final_slots: np.ndarray
    """(count,) slots that ended this step (``terminated | truncated``), in ascending order."""
    final_observation: np.ndarray
    """(count, F) their last observations, before any restart."""
    final_mask: np.ndarray
    """(count, A) bool, the masks of those observations."""
    agent_finished: np.ndarray
    """(B,) bool: the agent itself finished this step (not an idle stretch ending)."""
    infos: dict[str, np.ndarray]
    """Per-slot (B,) arrays: ``illegal_move``, ``send_blocked``, ``transmitted``, ``success``,
    ``active``, ``episode_index``, ``step``, and ``agent_return`` (the agent's return so far)."""


class CoopVLNVectorEnv(VectorEnv):
    """coopvln as a Gymnasium ``VectorEnv`` of E*N agent slots (see the module docstring).

    Args:
        num_episodes: E, the episodes stepped together (``num_envs`` is E x N).
        world_obj: a loaded world, else the world flags among ``options``.
        seed: the core's seed; ``reset(seed=...)`` re-seeds it.
        core: an already built core (``autoreset=False``, ``message_source="observation"`` or
            ``"token"``) instead of ``num_episodes``, ``world_obj`` and ``options``.
        **options: world flags and :class:`~coopvln_env.core.EnvConfig` fields.

    Observations are ``{"observation": (E*N, F) float32, "action_mask": (E*N, A) int8}`` with
    ``A = 2(K+1)``; actions ``(E*N,)`` ints ``2*move + send``. With tokens, actions are
    ``(E*N, 1+T)`` ints ``[2*move + send, token_1..token_T]`` and ``A = 2(K+1) + T*V`` (see the
    module docstring). Infos are one dict of (E*N,) arrays, with ``final_obs`` / ``_final_obs``
    for the slots that ended (Gymnasium's same-step convention).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_episodes: int = 1,
        world_obj=None,
        seed: int | None = None,
        core: VectorCoopVLN | None = None,
        **options,
    ):
        if core is None:
            core = make_core(num_episodes, world_obj, seed=seed, **options)
        check_core(core)
        self.core = core
        self.num_episodes, self.num_agents = core.num_envs, core.num_agents
        self.num_envs = core.num_envs * core.num_agents
        self.layout = layout = FlatLayout.of(core, joint=False)
        moves_sends = 2 * layout.num_moves
        v, t = layout.vocab_size, layout.message_tokens
        self.tokens = v is not None
        self.mask_size = moves_sends + (t * v if self.tokens else 0)
        """A: the width of ``action_mask`` (the sum of the action's dimension sizes)."""
        self.single_observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-np.inf, np.inf, (layout.size,), np.float32),
                "action_mask": spaces.Box(0, 1, (self.mask_size,), np.int8),
            }
        )
        if self.tokens:
            self.single_action_space = spaces.MultiDiscrete([moves_sends] + [v] * t)
            self._nvec = np.asarray(self.single_action_space.nvec, dtype=np.int64)
        else:
            self.single_action_space = spaces.Discrete(moves_sends)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.recorder = EpisodeRecorder(core.num_envs, core.num_agents)
        self.render_mode = None
        self._started = False

    # --------------------------------------------------------------- flat arrays
    def reset_arrays(self, seed: int | None = None, options: Mapping | None = None):
        """Restart every episode; ``(observation (B, F), action_mask (B, A) bool)``."""
        obs, _ = self.core.reset(seed=seed, options=options)
        self.recorder.start(slice(None))
        self._started = True
        return self._flat(obs)

    def _flat(self, obs: dict) -> tuple[np.ndarray, np.ndarray]:
        b = self.num_envs
        return self.layout.flatten_numpy(obs).reshape(b, -1), self._mask(obs, b)

    def _mask(self, obs: dict, b: int) -> np.ndarray:
        """(b, A) bool action masks of the core's observations of b slots."""
        mask = action_mask_numpy(obs).reshape(b, -1)
        if self.tokens:  # per token: every id while a send is possible, else id 0 only
            can_send = obs["send_mask"].reshape(b, 2)[:, 1] == 1
            ids = token_id_mask(can_send, self.layout.vocab_size, self.layout.message_tokens)
            mask = np.concatenate([mask, ids], axis=1)
        return mask

    def _core_action(self, actions) -> dict[str, np.ndarray]:
        """The core's batched action of ``actions`` ((B,) ints, or (B, 1+T) with tokens)."""
        e, n = self.num_episodes, self.num_agents
        a = np.asarray(actions)
        width = 1 + self.layout.message_tokens if self.tokens else 1
        shape_ok = a.shape == (self.num_envs, width) if self.tokens else a.size == self.num_envs
        if a.dtype.kind not in "iu" or not shape_ok:
            what = f"{self.num_envs} x {width}" if self.tokens else f"{self.num_envs}"
            raise ActionError(
                f"actions must be {what} integers (one row per agent slot), got {a.dtype} of shape {a.shape}"
            )
        if not self.tokens:
            a = a.reshape(e, n).astype(np.int64, copy=False)
            if a.min() < 0 or a.max() >= 2 * self.layout.num_moves:
                raise ActionError(
                    f"actions must lie in [0, {2 * self.layout.num_moves}), got {a.min()}..{a.max()}"
                )
            return {"move": a // 2, "send": a % 2}
        a = a.reshape(e, n, width).astype(np.int64, copy=False)
        outside = (a < 0) | (a >= self._nvec)
        if outside.any():
            slot, dim = np.argwhere(outside.reshape(-1, width))[0]
            raise ActionError(
                f"slot {slot}: action entry {dim} is {a.reshape(-1, width)[slot, dim]}, outside "
                f"[0, {self._nvec[dim]})"
            )
        return {"move": a[..., 0] // 2, "send": a[..., 0] % 2, "message": a[..., 1:]}

    def step_arrays(self, actions) -> SlotStep:
        """Step every slot with ``actions`` ((B,) ints ``2*move + send``; with tokens (B, 1+T)
        ``[2*move + send, token_1..token_T]``); see :class:`SlotStep`."""
        if not self._started:
            raise ActionError("step() called before reset()")
        core, e, n = self.core, self.num_episodes, self.num_agents
        action = self._core_action(actions)
        was_active = core.active.reshape(e, n)  # the core builds a new array each step
        obs, rew, term, trunc, info = core.step(action)
        active = info["active"]
        env_done = ~active.any(axis=1)
        agent_finished = term | trunc
        terminated = term | (~was_active & env_done[:, None])
        illegal = info["illegal_move"] | info["send_blocked"]
        self.recorder.add(rew, term, illegal)
        flat, mask = self._flat(obs)
        ended = (terminated | trunc).reshape(-1)
        final_slots = np.flatnonzero(ended)
        final_obs, final_mask = flat[final_slots], mask[final_slots]
        infos = {
            "illegal_move": info["illegal_move"].reshape(-1).copy(),
            "send_blocked": info["send_blocked"].reshape(-1).copy(),
            "transmitted": info["transmitted"].reshape(-1).copy(),
            "success": info["success"].reshape(-1).copy(),
            "active": active.reshape(-1).copy(),
            "episode_index": np.repeat(info["episode_index"], n),
            "step": info["step"].reshape(-1).copy(),
            "agent_return": self.recorder.returns.reshape(-1).astype(np.float32),
        }
        done_envs = np.flatnonzero(env_done)
        if done_envs.size:
            self.recorder.close(core, done_envs)
            fresh = reset_episodes(core, done_envs)
            self.recorder.start(done_envs)
            sub = {k: v[done_envs] for k, v in fresh.items()}
            rows = (done_envs[:, None] * n + np.arange(n)).reshape(-1)
            flat[rows] = self.layout.flatten_numpy(sub).reshape(rows.size, -1)
            mask[rows] = self._mask(sub, rows.size)
        return SlotStep(
            flat,
            mask,
            rew.reshape(-1),
            terminated.reshape(-1),
            trunc.reshape(-1).copy(),
            final_slots,
            final_obs,
            final_mask,
            agent_finished.reshape(-1),
            infos,
        )

    # ------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Restart every episode; ``(observations, infos)`` (a list of seeds uses the first)."""
        if isinstance(seed, (list, tuple)):
            seed = seed[0]
        flat, mask = self.reset_arrays(seed=seed, options=options)
        n = self.num_agents
        infos = {"episode_index": np.repeat(np.asarray(self.core.episode_index), n)}
        return {"observation": flat, "action_mask": mask.view(np.int8)}, infos

    def step(self, actions):
        s = self.step_arrays(actions)
        infos = dict(s.infos)
        if s.final_slots.size:
            final = np.full(self.num_envs, None, dtype=object)
            for slot, o, m in zip(s.final_slots.tolist(), s.final_observation, s.final_mask):
                final[slot] = {"observation": o, "action_mask": m.view(np.int8)}
            flags = np.zeros(self.num_envs, dtype=bool)
            flags[s.final_slots] = True
            infos["final_obs"], infos["_final_obs"] = final, flags
        obs = {"observation": s.observation, "action_mask": s.action_mask.view(np.int8)}
        return obs, s.reward, s.terminated, s.truncated, infos

    def close_extras(self, **kwargs) -> None:
        self.core.close()
