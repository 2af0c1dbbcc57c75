"""The vectorized core: E episodes x N agents stepped at once in arrays.

The dynamics are written once, here, over a small array namespace (``VectorCoopVLN.xp``,
core/xp.py): this numpy core runs them with numpy, and the device-resident
:class:`~coopvln_env.core.torch_core.TorchVectorCoopVLN` (a subclass) runs the same methods with
torch, overriding only what must differ between a host and a device library (action checking,
message delivery, when a count is read back, buffer reuse); each override says why. The
PettingZoo ParallelEnv is a view of this core at E = 1. Observation and info semantics are
documented in docs/architecture.md.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector.utils import batch_space

from coopvln_env.agent_ids import agent_ids
from coopvln_env.config_fields import exact_int
from coopvln_env.core.actions import ActionChecker, check_episode_indices, check_options, check_seed
from coopvln_env.core.config import EnvConfig
from coopvln_env.core.instructions import agent_instruction_rows
from coopvln_env.core.tables import (
    GraphTables,
    StepTables,
    build_episode_tables,
    build_graph_tables,
    build_step_tables,
)
from coopvln_env.core.xp import NUMPY, frozen
from coopvln_env.errors import DataError
from coopvln_env.graph.geometry import NUM_HEADINGS, NUM_VIEWS, VIEW_ELEVATIONS, VIEW_HEADINGS
from coopvln_env.oracle import Oracle
from coopvln_env.task import SUCCESS_RADIUS_M
from coopvln_env.worlds import World, derived_table

CANDIDATE_BLOCK_LIMIT_BYTES = 32 << 20
"""Per-node (K, D) candidate blocks are kept (once per world) only up to this size: at real widths
they would add ~K/36 of the table to the process, and np.take streams rows at memcpy speed anyway."""


def graph_tables_for(world: World, max_candidates: int) -> GraphTables:
    """The flat graph tables of ``world`` at K = ``max_candidates``, built once per world and K."""
    return derived_table(
        world, ("graph_tables", max_candidates), lambda: build_graph_tables(world, max_candidates)
    )


def flat_feature_table(world: World, dtype: str | np.dtype = "float32") -> np.ndarray:
    """The world's features as one (R*36 + 1, D) table of ``dtype``: row ``r*36 + view``, then a zero row.

    The zero row is what padded candidate slots gather (``obs_mode="indices"`` points into this
    table). In the world's own storage dtype this is the world's table itself (a read-only view of
    `FeatureTable.flat_rows`, memory-mapped for ``.npy`` features): every core, ParallelEnv and
    trainer of the process reads that one copy. Another dtype is cast once per (world, dtype).
    """
    dtype = np.dtype(dtype)

    def build() -> np.ndarray:
        if world.features is None:
            raise DataError(f"world {world.name} was loaded without features")
        own = world.features.flat_rows()
        flat = own.view() if own.dtype == dtype else own.astype(dtype)
        flat.flags.writeable = False
        return flat

    return derived_table(world, ("flat_features", dtype.str), build)


def candidate_blocks(world: World, dtype: np.dtype, max_candidates: int, cand_rows: np.ndarray):
    """(G, K, D) candidate features per node, once per world, or None when over the size limit.

    A node's candidates do not depend on the agent's heading, so a step can gather one contiguous
    block per agent instead of K rows; worth it only for narrow features.
    """
    table = flat_feature_table(world, dtype)
    size = cand_rows.size * table.shape[1] * table.itemsize
    if size > CANDIDATE_BLOCK_LIMIT_BYTES:
        return None
    return derived_table(
        world, ("candidate_blocks", np.dtype(dtype).str, max_candidates), lambda: frozen(table[cand_rows])
    )


def _take(table: np.ndarray, rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``table[rows]`` written into ``out`` (same bytes as a fresh gather).

    ``mode="clip"`` because rows are in range by construction, and with ``out=`` numpy's default
    ``mode="raise"`` gathers into a temporary first (2x slower at real widths).
    """
    if out is None:
        return np.take(table, rows, axis=0, mode="clip")
    np.take(table, rows, axis=0, out=out.reshape(rows.shape + table.shape[1:]), mode="clip")
    return out


def _take_tiled(table: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    """``np.tile(table[rows], m)`` along the last axis into ``out`` (angle features wider than 4)."""
    width = table.shape[-1]
    reps = out.shape[-1] // width
    if reps == 1:
        _take(table, rows, out)
        return
    tiled = out.reshape(rows.shape + table.shape[1:-1] + (reps, width))
    tiled[...] = np.take(table, rows, axis=0, mode="clip")[..., None, :]


class InfoField(NamedTuple):
    """One key of the infos both cores return (``VectorCoopVLN._infos`` builds them in this order)."""

    name: str
    per: str
    """``"agent"``: shape (E, N); ``"env"``: shape (E,)."""
    dtype: str
    state: bool
    """Whether the value is the core's own state array (so a handed-out view of it aliases the core:
    numpy's are read-only, the torch core hands out copies); False for values of one step only."""


INFO_FIELDS: tuple[InfoField, ...] = (
    InfoField("active", "agent", "bool", True),
    InfoField("episode_index", "env", "int64", True),
    InfoField("step", "agent", "int64", True),
    InfoField("viewpoint", "agent", "int64", True),
    InfoField("view_index", "agent", "int64", True),
    InfoField("transmitted", "agent", "bool", False),
    InfoField("send_blocked", "agent", "bool", False),
    InfoField("transmissions_used", "agent", "int64", True),
    InfoField("illegal_move", "agent", "bool", False),
    InfoField("success", "agent", "bool", True),
    InfoField("distance_to_goal", "agent", "float64", True),  # privileged: for evaluation only
    InfoField("reset", "env", "bool", True),  # in a step, the core's needs_reset
)
"""The infos of every ``reset`` and ``step`` of both cores: name, shape, dtype, aliasing."""


try:  # gymnasium >= 1.1 names the autoreset modes
    from gymnasium.vector import AutoresetMode

    _NEXT_STEP = AutoresetMode.NEXT_STEP
except ImportError:  # pragma: no cover - gymnasium 1.0
    _NEXT_STEP = "next_step"


class VectorCoopVLN:
    """Batched cooperative VLN: ``num_envs`` episodes of ``config.num_agents`` agents each.

    Args:
        world: a :class:`coopvln_env.worlds.World` with features.
        num_envs: E, the number of episodes stepped together.
        config: the environment options (:class:`EnvConfig`).
        seed: seed of the core's generator (episode draws); ``reset(seed=...)`` re-seeds it.
    """

    # Gymnasium's vector contract: a finished env is reset by the step after it ends.
    metadata = {"autoreset_mode": _NEXT_STEP}

    def __init__(
        self, world: World, num_envs: int = 1, config: EnvConfig | None = None, seed: int | None = None
    ):
        num_envs = exact_int(num_envs, "num_envs", low=1)
        seed = check_seed(seed)
        cfg = config or EnvConfig()
        if world.features is None:
            raise DataError(f"world {world.name} was loaded without features")
        self.world = world
        self.config = cfg
        self.num_envs = num_envs
        self.num_agents = n = cfg.num_agents
        self.agents = agent_ids(n)
        self.tables = t = graph_tables_for(world, cfg.max_candidates)
        self.episodes = world.episodes(cfg.split)
        if not self.episodes:
            raise DataError(f"split {cfg.split!r} of world {world.name} holds no episodes")
        self.episode_tables = build_episode_tables(
            world, t, self.episodes, n, cfg.instruction_len, cfg.partner_heading
        )
        # instruction_access other than "all": one token row per (episode, agent), see core/instructions.py.
        self._agent_instructions = agent_instruction_rows(
            world.vocab,
            [ep.instruction for ep in self.episodes],
            self.episode_tables.tokens,
            self.episode_tables.token_mask,
            n,
            cfg.instruction_access,
        )
        self.max_candidates = k = cfg.max_candidates
        self.STOP = k
        self._feature_table: np.ndarray | None = None  # built on first use: indices mode never needs it
        self.feature_dim = d = world.features.dim
        self.pad_row = len(world.features) * NUM_VIEWS
        missing = np.flatnonzero(t.feature_row < 0)
        used = np.unique(np.concatenate([self.episode_tables.start_node.ravel(), self.episode_tables.goal]))
        if np.isin(used, missing).any():
            raise DataError(f"features lack viewpoints used by split {cfg.split!r}")
        self._tokens = cfg.message_source == "token"
        # M: the message's width; with tokens, T ids (no float inbox is observed then).
        self.msg_dim = {"observation": d, "token": cfg.message_tokens}.get(cfg.message_source, cfg.msg_dim)
        self.vocab_size = cfg.vocab_size if self._tokens else None
        self.angle_feat_size = cfg.angle_feat_size
        self._budget = -1 if cfg.budget is None else cfg.budget
        self._talk_rounds = cfg.talk_rounds
        self._direct = cfg.addressing == "direct"
        self.single_observation_space = self._make_observation_space()
        self.single_action_space = self._make_action_space()
        # Gymnasium's vector contract: the batched spaces, (E, N, ...) like every array of step().
        self.observation_space = batch_space(batch_space(self.single_observation_space, n), num_envs)
        self.action_space = batch_space(batch_space(self.single_action_space, n), num_envs)
        self.action_checker = ActionChecker(
            self.agents,
            num_envs,
            k,
            self.msg_dim,
            with_message=cfg.message_source != "observation",
            with_recipients=self._direct,
            vocab_size=self.vocab_size,
        )
        self.np_random, self._seed = seeding.np_random(seed)
        self._next_sequential = 0
        self._alloc_state()
        self.oracle = Oracle(self)

    reuse_observations: bool = True
    """Fill the same observation arrays every step (valid until the next ``reset``/``step``, as in
    Gymnasium's vector envs): at real widths a fresh (E*N, K, D) array per step is mapped, faulted
    and zeroed by the kernel and costs ~1.8x the step. Set False for fresh arrays each step (the
    ParallelEnv does: PettingZoo callers own their observations)."""

    @property
    def feature_table(self) -> np.ndarray:
        """The read-only (R*36 + 1, D) table of ``config.feature_dtype`` that rows index (the world's
        own), as a plain ndarray: a row of a memory-mapped table would be an ``np.memmap`` itself,
        and the ParallelEnv hands rows of it out (:meth:`_agent_observations`)."""
        if self._feature_table is None:
            self._feature_table = np.asarray(flat_feature_table(self.world, self.config.feature_dtype))
        return self._feature_table

    # ----------------------------------------------------------------- spaces
    def _make_observation_space(self) -> spaces.Dict:
        cfg, k, d, n, a = (
            self.config,
            self.max_candidates,
            self.feature_dim,
            self.num_agents,
            self.angle_feat_size,
        )
        fdt = np.dtype(cfg.feature_dtype)
        rows = self.pad_row + 1
        s: dict[str, spaces.Space] = {}
        if cfg.obs_mode == "features":
            s["view"] = spaces.Box(-np.inf, np.inf, (d,), fdt)
            s["candidates"] = spaces.Box(-np.inf, np.inf, (k, d), fdt)
        else:
            s["view_row"] = spaces.Box(0, rows - 1, (1,), np.int64)
            s["candidate_rows"] = spaces.Box(0, rows - 1, (k,), np.int64)
        s["candidate_angles"] = spaces.Box(-1.0, 1.0, (k, a), np.float32)
        s["move_mask"] = spaces.Box(0, 1, (k + 1,), np.int8)
        s["send_mask"] = spaces.Box(0, 1, (2,), np.int8)
        s["instruction"] = spaces.Box(0, len(self.world.vocab) - 1, (cfg.instruction_len,), np.int64)
        s["instruction_mask"] = spaces.Box(0, 1, (cfg.instruction_len,), np.int8)
        if self._tokens:
            # One row of ids per partner; V (one past the last id) where nothing arrived.
            s["message_ids"] = spaces.Box(0, cfg.vocab_size, (n - 1, self.msg_dim), np.int64)
        else:
            s["message"] = spaces.Box(-np.inf, np.inf, (self.msg_dim,), np.float32)
        s["message_from"] = spaces.Box(0, 1, (n - 1,), np.int8)
        if self._direct and not self._tokens:  # message_ids is per partner already
            s["messages"] = spaces.Box(-np.inf, np.inf, (n - 1, self.msg_dim), np.float32)
        s["budget_left"] = spaces.Box(0.0, 1.0, (1,), np.float32)
        s["step_fraction"] = spaces.Box(0.0, 1.0, (1,), np.float32)
        if self._talk_rounds:
            s["talk_round"] = spaces.Box(0, 1, (1,), np.int8)
        if cfg.include_panorama:
            if cfg.obs_mode == "features":
                s["panorama"] = spaces.Box(-np.inf, np.inf, (NUM_VIEWS, d), fdt)
            else:
                s["panorama_rows"] = spaces.Box(0, rows - 1, (NUM_VIEWS,), np.int64)
            s["panorama_angles"] = spaces.Box(-1.0, 1.0, (NUM_VIEWS, a), np.float32)
        return spaces.Dict(s)

    def _make_action_space(self) -> spaces.Dict:
        s: dict[str, spaces.Space] = {
            "move": spaces.Discrete(self.max_candidates + 1),
            "send": spaces.Discrete(2),
        }
        if self.config.message_source == "action":
            s["message"] = spaces.Box(-np.inf, np.inf, (self.msg_dim,), np.float32)
        elif self._tokens:
            s["message"] = spaces.MultiDiscrete([self.config.vocab_size] * self.msg_dim)
        if self._direct:
            s["to"] = spaces.MultiBinary(self.num_agents)
        return spaces.Dict(s)

    # ------------------------------------------------------------------ state
    # Per-agent state is kept flat, shape (B,) with B = E*N (agent n of env e at e*N + n), so that a
    # step is a short, fixed list of gathers whatever E is. Infos hand out read-only views of these
    # arrays, which the core never mutates afterwards: a step builds new ones, _start copies first.
    # Everything from here to the end of _infos is written once, over ``self.xp`` (core/xp.py), and
    # is also the torch core's step; the methods it overrides say why they must differ.
    xp = NUMPY
    """The array operations of the step (:data:`coopvln_env.core.xp.NUMPY`; the torch core's own)."""

    def _alloc_state(self) -> None:
        xp, e, n = self.xp, self.num_envs, self.num_agents
        b = e * n
        self.lut: StepTables = self._step_tables().map(xp.upload)
        self.node, self.view = xp.zeros(b, xp.int64), xp.zeros(b, xp.int64)
        self.active, self.success = xp.zeros(b, xp.bool), xp.zeros(b, xp.bool)
        self.used, self.steps = xp.zeros(b, xp.int64), xp.zeros(b, xp.int64)
        self.talks = xp.zeros(b, xp.int64)  # talk rounds held so far (moves wait for talk_rounds)
        self.goal, self.goal_local = xp.zeros(b, xp.int64), xp.zeros(b, xp.int64)
        self.dist = xp.zeros(b, xp.float64)
        self.episode_index = xp.zeros(e, xp.int64)
        self.agent_episode = xp.zeros(b, xp.int64)
        self.needs_reset = xp.zeros(e, xp.bool)
        self._any_reset, self._reset_count = False, 0
        self._cand_block = self._candidate_block()
        shape = (e, n)
        per = {"agent": shape, "env": (e,)}
        self._info_layout = [(f.name, per[f.per], f.state) for f in INFO_FIELDS]
        self._obs_shape = {name: shape + s.shape for name, s in self.single_observation_space.spaces.items()}
        self._obs_buffers = self._make_obs_buffers()
        self._silent_inbox = xp.frozen(xp.zeros((e, n, self.msg_dim), xp.float32))
        self._silent_from = xp.frozen(xp.zeros((e, n, max(n - 1, 0)), xp.int8))
        # addressing="direct" only: the inbox as one row per partner (the mean is ``inbox``).
        rows = (e, n, max(n - 1, 0), self.msg_dim)
        self._silent_rows = xp.frozen(xp.zeros(rows, xp.float32)) if self._direct else None
        # message_source="token" only: the ids each receiver heard, per partner (V: none).
        ids = (e, n, max(n - 1, 0), self.msg_dim)
        self._silent_ids = xp.frozen(self._no_ids(ids)) if self._tokens else None
        self.inbox, self.inbox_from = self._silent_inbox, self._silent_from
        self.inbox_rows = self._silent_rows
        self.inbox_ids = self._silent_ids

    def _no_ids(self, shape: tuple[int, ...]):
        """An int64 array of ``shape`` filled with V, the "no message" id of ``message_ids``."""
        return self.xp.zeros(shape, self.xp.int64) + self.config.vocab_size

    def _step_tables(self) -> StepTables:
        """The look-up tables of the step, in numpy (both cores build them here)."""
        cfg = self.config
        return build_step_tables(
            self.tables,
            self.episode_tables,
            self._agent_instructions,
            num_envs=self.num_envs,
            num_agents=self.num_agents,
            pad_row=self.pad_row,
            budget=self._budget,
            max_steps=cfg.max_steps,
            talk_rounds=cfg.talk_rounds,
            success_reward=cfg.rewards.success,
            failure_reward=cfg.rewards.failure,
        )

    def _candidate_block(self) -> np.ndarray | None:
        """The (G, K, D) candidate features per node the observation gathers from, or None."""
        if self.config.obs_mode != "features":
            return None
        return candidate_blocks(
            self.world, np.dtype(self.config.feature_dtype), self.max_candidates, self.lut.cand_rows
        )

    @property
    def _step_features(self):
        """The feature table the step gathers from, in the step's array library."""
        return self.feature_table

    def _draw_episodes(self, count: int) -> np.ndarray:
        p = len(self.episodes)
        if self.config.episode_order == "sequential":
            idx = (self._next_sequential + np.arange(count)) % p
            self._next_sequential = int((self._next_sequential + count) % p)
            return idx
        return self.np_random.integers(0, p, size=count)

    def _start(self, envs, episode_idx) -> None:
        """Place the agents of ``envs`` at the starts of ``episode_idx`` (both (count,) int arrays)."""
        xp, lut, n = self.xp, self.lut, self.num_agents
        envs, idx = xp.asarray(envs, xp.int64), xp.asarray(episode_idx, xp.int64)
        ag = (envs[:, None] * n + xp.arange(n)).reshape(-1)
        self.episode_index = xp.put(self.episode_index, envs, idx)
        self.node = xp.put(self.node, ag, xp.take(lut.start_node, idx).reshape(-1))
        self.view = xp.put(self.view, ag, xp.take(lut.start_view, idx).reshape(-1))
        self.goal = xp.put(self.goal, ag, xp.repeat(xp.take(lut.goal, idx), n))
        self.active = xp.put(self.active, ag, True)
        self.success = xp.put(self.success, ag, False)
        self.used = xp.put(self.used, ag, 0)
        self.steps = xp.put(self.steps, ag, 0)
        if self._talk_rounds:
            self.talks = xp.put(self.talks, ag, 0)
        self.goal_local = xp.take(lut.local, self.goal)
        start_dist = xp.take(
            lut.distances, xp.take(lut.row_base, xp.take(self.node, ag)) + xp.take(self.goal_local, ag)
        )
        self.dist = xp.put(self.dist, ag, start_dist)
        # No inbox to clear: a step delivers into a fresh inbox, and agents of an env that is being
        # reset were inactive in that step, so nothing reached them.
        self.agent_episode = xp.repeat(self.episode_index, n)
        self.needs_reset = xp.put(self.needs_reset, envs, False)
        # Every env that needed a reset is started here (reset starts all, a step all resetting ones).
        self._any_reset, self._reset_count = False, 0

    def reset(self, seed: int | None = None, options: Mapping | None = None):
        """Start every env on a new episode; returns ``(observations, infos)``."""
        reset_infos = self._restart(seed, options)
        return self._observe(), self._infos(*reset_infos)

    def _restart(self, seed: int | None, options: Mapping | None) -> tuple:
        """:meth:`reset` without its outputs: starts every env, and returns the step infos of a
        reset (nothing transmitted, blocked or illegal; every env reset) for :meth:`_infos` or
        :meth:`_info_values`. The ParallelEnv resets through here, as it steps through
        :meth:`_transition`."""
        seed, options = check_seed(seed), check_options(options)
        if seed is not None:
            self.np_random, self._seed = seeding.np_random(seed)
            self._next_sequential = 0
        idx = options.pop("episode_indices", None)
        if options:
            # Gymnasium callers pass free-form options (PettingZoo's own tests do); say which we ignore.
            warnings.warn(
                f"ignoring unknown reset option(s) {sorted(options)}; known: ['episode_indices']",
                stacklevel=3,  # the caller of reset
            )
        if idx is None:
            idx = self._draw_episodes(self.num_envs)
        else:
            idx = check_episode_indices(idx, self.num_envs, len(self.episodes), self.config.split)
        self._start(np.arange(self.num_envs), idx)
        self.inbox, self.inbox_from = self._silent_inbox, self._silent_from
        self.inbox_rows = self._silent_rows
        self.inbox_ids = self._silent_ids
        xp, b = self.xp, self.num_envs * self.num_agents
        none = xp.zeros(b, xp.bool)  # fresh: the infos are handed out
        return none, none, none, xp.ones(self.num_envs, xp.bool)

    def reset_at(self, env_indices, episode_indices=None) -> dict:
        """Start new episodes in the envs ``env_indices`` only (VMAS's ``reset_at``); the others go on.

        Their inbox is cleared (their last step may have delivered a message, which must not reach
        the next episode). Returns the observations of every env, the restarted ones at their
        starts. For batched trainers with ``autoreset=False``, which reset finished envs themselves.

        Args:
            env_indices: (count,) env indices (host ints, or a tensor on the torch core's device).
            episode_indices: (count,) episodes of the split to start, else drawn from the core's
                generator (as ``reset`` draws them).
        """
        xp = self.xp
        envs = xp.asarray(env_indices, xp.int64)
        count = int(envs.shape[0])
        if count:
            if episode_indices is None:
                episode_indices = self._draw_episodes(count)
            else:
                episode_indices = check_episode_indices(
                    episode_indices, count, len(self.episodes), self.config.split
                )
            self._start(envs, np.asarray(episode_indices, dtype=np.int64))
            self.inbox = xp.put(self.inbox, envs, 0)
            self.inbox_from = xp.put(self.inbox_from, envs, 0)
            if self.inbox_rows is not None:
                self.inbox_rows = xp.put(self.inbox_rows, envs, 0)
            if self.inbox_ids is not None:
                self.inbox_ids = xp.put(self.inbox_ids, envs, self.config.vocab_size)
        return self._observe()

    # ------------------------------------------------------------------- step
    def step(self, actions: Mapping):
        """Advance every env one step; returns ``(obs, rewards, terminated, truncated, infos)``.

        ``actions`` is ``{"move": (E, N), "send": (E, N)[, "message": (E, N, M)][, "to": (E, N, N)]}``
        (with ``message_source="token"``, ``"message": (E, N, T)`` token ids), checked by
        :class:`~coopvln_env.core.actions.ActionChecker`. Every returned array is batch-first with
        shape (E, N, ...); infos are read-only.
        """
        return self._advance(*self.action_checker.check(actions))

    @property
    def acting(self):
        """(B,) the agents whose next step is a move: active and past the talk rounds."""
        if not self._talk_rounds:
            return self.active
        return self.active & (self.talks >= self._talk_rounds)

    def _advance(self, move, send, msg, to=None):
        """``step`` after validation: flat (B,) int64 move and send, (E, N, M) float32 message
        ((E, N, T) int64 token ids with tokens) or None, (E, N, N) bool recipients (sender,
        recipient) or None (broadcast)."""
        xp, shape = self.xp, (self.num_envs, self.num_agents)
        rewards, is_stop, timed_out, step_infos = self._transition(move, send, msg, to)
        return (
            self._observe(),
            xp.astype(rewards, xp.float32).reshape(shape),
            is_stop.reshape(shape),
            timed_out.reshape(shape),
            self._infos(*step_infos),
        )

    def _transition(self, move, send, msg, to=None):
        """The dynamics of one step (arguments as :meth:`_advance`), without its outputs.

        Returns flat (B,) float64 rewards, the STOP and timeout flags, and this step's own infos
        (transmitted, send_blocked, illegal_move, (E,) reset) for :meth:`_infos`. The ParallelEnv
        steps through here and reads its per-agent dicts from these flat arrays, skipping the
        batched packaging (reshapes, read-only views) it would only unpack again.
        """
        xp, lut = self.xp, self.lut
        cfg, k, n, e = self.config, self.max_candidates, self.num_agents, self.num_envs
        self._resolve_resets()
        resetting = self.needs_reset
        active = self.active
        if self._any_reset:
            active = active & ~xp.repeat(resetting, n)  # agents of an env being reset do not act
        node = self.node
        # In a talk round an agent is active but takes no move: K is its no-op, any other move illegal.
        talking = active & (self.talks < self._talk_rounds) if self._talk_rounds else None
        acting = active if talking is None else active & ~talking
        is_stop = (move == k) & acting
        going = active & ~is_stop
        walking = going if talking is None else going & ~talking
        is_move = (move < xp.take(lut.degree, node)) & walking
        illegal = walking ^ is_move
        if talking is not None:
            talk_move = talking & (move != k)
            illegal = illegal | talk_move
        if cfg.illegal_move == "raise" and xp.is_any(illegal):
            if talking is not None and xp.is_any(talk_move):  # the error path: a second read is fine
                raise self.action_checker.error(
                    "move", xp.to_host(talk_move), f"must be {k} (the no-op) in a talk round"
                )
            raise self.action_checker.error(
                "move", xp.to_host(illegal), "is masked (a padded candidate slot)"
            )
        # Communication: what an agent sends describes its state before it moves.
        wants = (send == 1) & self._may_talk(active)
        transmitted = wants if self._budget < 0 else wants & (self.used < self._budget)
        self.used = self.used + transmitted
        if cfg.message_source == "observation":
            rows = xp.take(lut.feature_row, node) + self.view
            msg = xp.astype(xp.take(self._step_features, rows), xp.float32).reshape(e, n, -1)
        if n > 1 and self._tokens:
            self._deliver_tokens(transmitted, msg, to)
        elif n > 1:
            self._deliver(transmitted.reshape(e, n), msg, to)
            if self._direct:
                self.inbox_rows = xp.if_any(transmitted, lambda: self._partner_rows(msg), self._silent_rows)
        # Moves.
        flat = node * k + xp.minimum(move, k - 1)
        self.node = new_node = xp.where(is_move, xp.take(lut.neighbors, flat), node)
        self.view = xp.where(is_move, xp.take(lut.point_ids, flat), self.view)
        self.steps = steps = self.steps + acting  # moves only: a talk round is not a step
        if talking is not None:
            self.talks = self.talks + talking
        new_dist = xp.take(lut.distances, xp.take(lut.row_base, new_node) + self.goal_local)
        success = is_stop & (new_dist < SUCCESS_RADIUS_M)
        r = cfg.rewards
        rewards = (self.dist - new_dist) * xp.scaled(active, r.progress)
        rewards = xp.if_any(
            is_stop,
            lambda: rewards + xp.where(success, lut.reward_success, lut.reward_failure) * is_stop,
            rewards,
        )
        self.success = self.success | success
        if r.message_cost:
            rewards = rewards - xp.scaled(transmitted, r.message_cost)
        self.dist = new_dist
        timed_out = (steps >= cfg.max_steps) & going
        self.active = going ^ timed_out
        if self._any_reset:
            count = self._reset_count
            self._start(xp.first_true(resetting, count), self._draw_episodes(count))
        if cfg.autoreset:
            self.needs_reset = ~xp.any(self.active.reshape(e, n), 1)
            self._count_resets()
        # Blocked: wanted to send and did not; transmitted implies wanted, so that is an exclusive or.
        return rewards, is_stop, timed_out, (transmitted, wants ^ transmitted, illegal, resetting)

    def _resolve_resets(self) -> None:
        """Nothing to do: the numpy core counts the finished envs when the step that finishes them
        ends (:meth:`_count_resets`); the torch core defers that read (see its override)."""

    def _count_resets(self) -> None:
        """How many envs the next step restarts, counted on the host at once (free for numpy)."""
        self._reset_count = int(np.count_nonzero(self.needs_reset))
        self._any_reset = self._reset_count > 0

    def _deliver(self, transmitted: np.ndarray, msg: np.ndarray, to: np.ndarray | None = None) -> None:
        """Put this step's transmissions in every receiver's inbox for its next observation.

        ``to`` (E, sender, recipient) bool routes each transmission under ``addressing="direct"``
        (None: to every partner). Separate per library: this one tests on the host whether anything
        was sent and copies only the sent messages (under a budget most slots are silent), and
        averages with numpy's float32 matmul; a device core must not branch on the data, and
        torch's matmul rounds differently.
        """
        n = self.num_agents
        if to is not None and n == 2:
            transmitted = transmitted & to[:, [0, 1], [1, 0]]  # whether it goes to the one partner
        if not np.count_nonzero(transmitted):
            self.inbox, self.inbox_from = self._silent_inbox, self._silent_from
            return
        if n == 2:
            # Each agent hears its partner: the sender order reversed, zeros where nothing was sent.
            heard = transmitted[:, ::-1, None]
            self.inbox_from = heard.astype(np.int8)
            if self.num_envs == 1:  # one select beats the gather below at a single episode
                self.inbox = np.where(heard, msg[:, ::-1], np.float32(0.0))
                return
            # Copy only the messages that were sent: under a budget most slots are silent.
            inbox = np.zeros((self.num_envs, 2, self.msg_dim), dtype=np.float32)
            env_i, sender = np.nonzero(transmitted)
            inbox[env_i, 1 - sender] = msg[env_i, sender]
            self.inbox = inbox
            return
        # Receivers average the messages that reached them (self excluded).
        lut = self.lut
        heard = transmitted[:, None, :] & lut.partner_mask[None]  # (E, recv, send)
        if to is not None:
            heard &= to.transpose(0, 2, 1)
        w = heard.astype(np.float32)
        self.inbox_from = np.take_along_axis(
            w, np.broadcast_to(lut.partner_index, w.shape[:2] + (n - 1,)), 2
        ).astype(np.int8)
        count = w.sum(axis=2, keepdims=True)
        self.inbox = np.matmul(w / np.maximum(count, 1.0), msg.astype(np.float32, copy=False))

    def _partner_rows(self, msg):
        """(E, N, N-1, M) each receiver's inbox as one row per partner (partners in
        ``message_from`` order; zeros where that partner's message did not reach it), for
        ``addressing="direct"``. Written over ``xp``: a select, exact in every library."""
        xp, e, n = self.xp, self.num_envs, self.num_agents
        rows = xp.take(msg.reshape(e * n, -1), self.lut.partner_rows)  # (B, N-1, M)
        heard = (self.inbox_from != 0).reshape(e * n, n - 1)
        return xp.where(heard[:, :, None], rows, 0.0).reshape(e, n, n - 1, -1)

    def _deliver_tokens(self, transmitted, tokens, to=None) -> None:
        """This step's token ids into each receiver's ``message_ids`` row of each partner (V where
        nothing arrived) and ``message_from``: the float inbox's routing (``to`` (E, sender,
        recipient) under ``addressing="direct"``), without averaging. Written over ``xp``: ids
        are copied, never summed, so one select is exact in every library."""
        xp, lut, e, n = self.xp, self.lut, self.num_envs, self.num_agents
        partners = lut.partner_rows  # (B, N-1) flat slots of each receiver's partners
        arrived = xp.take(transmitted, partners)
        if to is not None:  # sender p reaches receiver r when to[e, p, r]
            arrived = arrived & xp.take(to.reshape(-1), partners * n + lut.agent_of_slot[:, None])
        self.inbox_from = xp.astype(arrived, xp.int8).reshape(e, n, n - 1)
        ids = xp.take(tokens.reshape(e * n, -1), partners)  # (B, N-1, T)
        ids = xp.where(arrived[:, :, None], ids, self.config.vocab_size)
        self.inbox_ids = ids.reshape(e, n, n - 1, -1)

    def _may_talk(self, active):
        """(B,) agents allowed to transmit: the active ones, and with ``finished_can_send`` every
        agent of an env that still has an active agent (a stopped scout keeps guiding)."""
        if not self.config.finished_can_send:
            return active
        n = self.num_agents
        return self.xp.repeat(self.xp.any(active.reshape(self.num_envs, n), 1), n)

    # ------------------------------------------------------------ observation
    def _observe(self) -> dict:
        xp, lut, cfg, k = self.xp, self.lut, self.config, self.max_candidates
        e, n = self.num_envs, self.num_agents
        shape = (e, n)
        # The gathers index with (E, N) rows, so that each result has its (E, N, ...) shape at once.
        node, view, active = self.node.reshape(shape), self.view.reshape(shape), self.active
        base = xp.take(lut.feature_row, node)
        heading_bin = view % NUM_HEADINGS
        # Reused arrays (numpy only, see _make_obs_buffers), or none: then the fills gather fresh ones.
        obs = dict(self._obs_buffers) if self.reuse_observations else {}
        fill = self._fill
        if cfg.obs_mode == "features":
            table = self._step_features
            fill(obs, "view", table, base + view)
            if self._cand_block is not None:
                fill(obs, "candidates", self._cand_block, node)
            else:
                fill(obs, "candidates", table, xp.take(lut.cand_rows, node))
        else:
            self._fill_sum(obs, "view_row", base, view)
            fill(obs, "candidate_rows", lut.cand_rows, node)
        self._fill_tiled(obs, "candidate_angles", lut.cand_angles, node * NUM_HEADINGS + heading_bin)
        fill(obs, "move_mask", lut.move_mask, node)
        # A finished agent can only STOP (a no-op), and so can one in a talk round (a no-op there too).
        acting = self.acting
        mm = xp.mask_rows(obs["move_mask"].reshape(e * n, k + 1), acting, lut.inactive_mask)
        obs["move_mask"] = mm.reshape(e, n, k + 1)
        talk = self._may_talk(active)
        can_send = talk if self._budget < 0 else talk & (self.used < self._budget)
        obs["send_mask"] = xp.take(lut.send_rows, xp.as_index(can_send.reshape(shape)))
        rows = (
            self.agent_episode
            if self._agent_instructions is None
            else self.agent_episode * n + lut.agent_of_slot
        ).reshape(shape)
        obs["instruction"] = xp.take(lut.tokens, rows)
        obs["instruction_mask"] = xp.take(lut.token_mask, rows)
        if self._tokens:
            obs["message_ids"] = self.inbox_ids
        else:
            obs["message"] = self.inbox
        obs["message_from"] = self.inbox_from
        if self._direct and not self._tokens:
            obs["messages"] = self.inbox_rows
        used = self.used if self._budget > 0 else lut.zero_rows
        fill(obs, "budget_left", lut.budget_left, used.reshape(shape))
        fill(obs, "step_fraction", lut.step_fraction, self.steps.reshape(shape))
        if self._talk_rounds:
            fill(obs, "talk_round", lut.talk_flag, xp.as_index((active & ~acting).reshape(shape)))
        if cfg.include_panorama:
            if cfg.obs_mode == "features":
                fill(obs, "panorama", self._step_features, base[..., None] + lut.view_offsets)
            else:
                self._fill_sum(obs, "panorama_rows", base[..., None], lut.view_offsets)
            self._fill_tiled(obs, "panorama_angles", lut.pano_angles, heading_bin)
        return obs

    def _agent_observations(self, agents: Sequence[int]) -> list[dict]:
        """The observation of each agent of ``agents`` at E = 1, numpy core only: what
        :meth:`_observe` gathers for it, as the rows of the step tables themselves.

        The ParallelEnv's step reads its per-agent dicts from here: at one episode a gather and the
        per-agent split of its (1, N, ...) result cost a call each per key, a row of a table costs
        one index. Rows of the tables are read-only views (the numpy tables are uploaded read-only,
        and so is the feature table), so they may be shared between steps; what is computed (rows
        of indices mode, a panorama, tiled angles, a fancy gather) is fresh. Same keys in the same
        order, same values, dtypes and shapes as ``_observe``'s rows
        (tests/test_parallel_env_fast_path.py holds them equal bit for bit).
        """
        lut, cfg, n = self.lut, self.config, self.num_agents
        node, view, steps = self.node.tolist(), self.view.tolist(), self.steps.tolist()
        used = self.used.tolist() if self._budget > 0 else [0] * n
        active, acting = self.active.tolist(), self.acting.tolist()
        talk = self._may_talk(self.active)
        may_send = (talk if self._budget < 0 else talk & (self.used < self._budget)).tolist()
        episode = int(self.episode_index[0])
        features = cfg.obs_mode == "features"
        table, block = self._step_features, self._cand_block
        reps = self.angle_feat_size // lut.cand_angles.shape[-1]
        per_agent_text = self._agent_instructions is not None
        out = []
        for i in agents:
            g, v = node[i], view[i]
            base, heading_bin = int(lut.feature_row[g]), v % NUM_HEADINGS
            obs: dict = {}
            if features:
                obs["view"] = table[base + v]
                obs["candidates"] = block[g] if block is not None else table[lut.cand_rows[g]]
            else:
                obs["view_row"] = np.array([base + v], dtype=np.int64)
                obs["candidate_rows"] = lut.cand_rows[g]
            angles = lut.cand_angles[g * NUM_HEADINGS + heading_bin]
            obs["candidate_angles"] = angles if reps == 1 else np.tile(angles, (1, reps))
            obs["move_mask"] = lut.move_mask[g] if acting[i] else lut.inactive_mask
            obs["send_mask"] = lut.send_rows[int(may_send[i])]
            row = episode * n + i if per_agent_text else episode
            obs["instruction"] = lut.tokens[row]
            obs["instruction_mask"] = lut.token_mask[row]
            if self._tokens:
                obs["message_ids"] = self.inbox_ids[0, i]
            else:
                obs["message"] = self.inbox[0, i]
            obs["message_from"] = self.inbox_from[0, i]
            if self._direct and not self._tokens:
                obs["messages"] = self.inbox_rows[0, i]
            obs["budget_left"] = lut.budget_left[used[i]]
            obs["step_fraction"] = lut.step_fraction[steps[i]]
            if self._talk_rounds:
                obs["talk_round"] = lut.talk_flag[int(active[i] and not acting[i])]
            if cfg.include_panorama:
                if features:
                    obs["panorama"] = table[base + lut.view_offsets]
                else:
                    obs["panorama_rows"] = base + lut.view_offsets
                pano = lut.pano_angles[heading_bin]
                obs["panorama_angles"] = pano if reps == 1 else np.tile(pano, (1, reps))
            out.append(obs)
        return out

    # The three fills write into the numpy core's reused arrays when there are some, and otherwise
    # build fresh arrays over xp (the ParallelEnv's numpy core, and always the torch core). Their
    # rows are (E, N[, ...]), so a gather's result is the observation's (E, N, ...) shape as it is.
    def _fill(self, obs: dict, name: str, table, rows) -> None:
        """``obs[name] = table[rows]``: into its reused array, or a fresh gather."""
        out = obs.get(name)
        if out is None:
            obs[name] = self.xp.take(table, rows)
        else:
            _take(table, rows, out)

    def _fill_sum(self, obs: dict, name: str, a, b) -> None:
        """``obs[name] = a + b`` as (E, N, ...), for row numbers in indices mode."""
        out = obs.get(name)
        if out is None:
            obs[name] = (a + b).reshape(self._obs_shape[name])
        else:
            np.add(a, b, out=out.reshape(np.broadcast_shapes(a.shape, b.shape)))

    def _fill_tiled(self, obs: dict, name: str, table, rows) -> None:
        """Angle features, tiled to ``angle_feat_size`` along the last axis (``np.tile``)."""
        out = obs.get(name)
        if out is None:
            obs[name] = self.xp.tile_last(self.xp.take(table, rows), self.angle_feat_size // table.shape[-1])
        else:
            _take_tiled(table, rows, out)

    def _make_obs_buffers(self) -> dict[str, np.ndarray]:
        """One (E, N, ...) array per observation key that ``_observe`` fills in place.

        The instruction, message and send keys are built by their own code and are not here.
        """
        skip = (
            "instruction",
            "instruction_mask",
            "message",
            "message_ids",
            "message_from",
            "messages",
            "send_mask",
        )
        return {
            name: np.empty(self._obs_shape[name], dtype=space.dtype)
            for name, space in self.single_observation_space.spaces.items()
            if name not in skip
        }

    def _infos(self, transmitted, blocked, illegal, reset) -> dict:
        """The infos of :data:`INFO_FIELDS`, handed out by ``xp.hand_out`` (numpy: read-only views;
        several alias the core's state: writing ``viewpoint`` would move agents)."""
        values = self._info_values(transmitted, blocked, illegal, reset)
        hand_out = self.xp.hand_out
        return {name: hand_out(v, shape, state) for (name, shape, state), v in zip(self._info_layout, values)}

    def _info_values(self, transmitted, blocked, illegal, reset) -> tuple:
        """The values of :data:`INFO_FIELDS`, in its order, as the flat (B,) / (E,) arrays they are
        (the core's own state where ``InfoField.state``): what :meth:`_infos` hands out."""
        return (
            self.active,
            self.episode_index,
            self.steps,
            self.node,
            self.view,
            transmitted,
            blocked,
            self.used,
            illegal,
            self.success,
            self.dist,
            reset,
        )

    # ---------------------------------------------------------------- helpers
    def episode(self, env: int = 0):
        """The Episode env ``env`` is running."""
        return self.episodes[int(self.episode_index[env])]

    def close(self) -> None:
        """Nothing to release (the core holds numpy arrays only); part of Gymnasium's vector contract."""

    def heading_of(self, view_index: int) -> tuple[float, float]:
        """(heading, elevation) in radians of a view index, for trajectory records."""
        return float(VIEW_HEADINGS[view_index]), float(VIEW_ELEVATIONS[view_index])
