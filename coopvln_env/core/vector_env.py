"""The vectorized core: E episodes x N agents stepped at once in arrays.

This is the single implementation of the dynamics; the PettingZoo ParallelEnv is a view of it
at E = 1. Observation and info semantics are documented in docs/architecture.md.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector.utils import batch_space

from coopvln_env.agent_ids import agent_ids
from coopvln_env.config_fields import exact_int
from coopvln_env.core.actions import ActionChecker, check_episode_indices, check_options, check_seed
from coopvln_env.core.config import EnvConfig
from coopvln_env.core.instructions import agent_instruction_rows
from coopvln_env.core.tables import GraphTables, build_episode_tables, build_graph_tables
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
        world, ("candidate_blocks", np.dtype(dtype).str, max_candidates), lambda: _frozen(table[cand_rows])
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


def _gather(table: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``table[rows]``: fancy indexing has less overhead on a few rows, ``np.take`` streams many faster."""
    return table[rows] if rows.size < 512 else np.take(table, rows, axis=0)


def _frozen(a: np.ndarray) -> np.ndarray:
    """Mark an array that observations share as read-only, so no caller can corrupt the env."""
    a.flags.writeable = False
    return a


def _read_only(a: np.ndarray, shape) -> np.ndarray:
    """A read-only view of ``a`` in ``shape`` (the array itself stays writable for the core)."""
    view = a.reshape(shape)
    view.setflags(write=False)  # cheaper than assigning view.flags.writeable
    return view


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
        self._feature_row = np.where(t.feature_row < 0, 0, t.feature_row)
        self.msg_dim = d if cfg.message_source == "observation" else cfg.msg_dim
        self.angle_feat_size = cfg.angle_feat_size
        self._budget = -1 if cfg.budget is None else cfg.budget
        self._partner_mask = ~np.eye(n, dtype=bool)
        self._partner_index = np.array(
            [[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64
        ).reshape(n, n - 1)
        self.single_observation_space = self._make_observation_space()
        self.single_action_space = self._make_action_space()
        # Gymnasium's vector contract: the batched spaces, (E, N, ...) like every array of step().
        self.observation_space = batch_space(batch_space(self.single_observation_space, n), num_envs)
        self.action_space = batch_space(batch_space(self.single_action_space, n), num_envs)
        self.action_checker = ActionChecker(
            self.agents, num_envs, k, self.msg_dim, with_message=cfg.message_source == "action"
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
        """The read-only (R*36 + 1, D) table of ``config.feature_dtype`` that rows index (the world's own)."""
        if self._feature_table is None:
            self._feature_table = flat_feature_table(self.world, self.config.feature_dtype)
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
        s["message"] = spaces.Box(-np.inf, np.inf, (self.msg_dim,), np.float32)
        s["message_from"] = spaces.Box(0, 1, (n - 1,), np.int8)
        s["budget_left"] = spaces.Box(0.0, 1.0, (1,), np.float32)
        s["step_fraction"] = spaces.Box(0.0, 1.0, (1,), np.float32)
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
        return spaces.Dict(s)

    # ------------------------------------------------------------------ state
    # Per-agent state is kept flat, shape (B,) with B = E*N (agent n of env e at e*N + n), so that a
    # step is a short, fixed list of gathers whatever E is. Infos hand out read-only views of these
    # arrays, which the core never mutates afterwards: a step builds new ones, _start copies first.
    def _alloc_state(self) -> None:
        e, n = self.num_envs, self.num_agents
        b = e * n
        t = self.tables
        self.node = np.zeros(b, dtype=np.int64)
        self.view = np.zeros(b, dtype=np.int64)
        self.active = np.zeros(b, dtype=bool)
        self.success = np.zeros(b, dtype=bool)
        self.used = np.zeros(b, dtype=np.int64)
        self.steps = np.zeros(b, dtype=np.int64)
        self.goal = np.zeros(b, dtype=np.int64)
        self.goal_local = np.zeros(b, dtype=np.int64)
        self.dist = np.zeros(b)
        self.episode_index = np.zeros(e, dtype=np.int64)
        self.agent_episode = np.zeros(b, dtype=np.int64)
        self.needs_reset = np.zeros(e, dtype=bool)
        self._any_reset = False
        self._false = np.zeros(b, dtype=bool)
        # Static gathers: flat neighbour and view-index tables per candidate slot.
        k = self.max_candidates
        self._nbr_flat = t.neighbors.reshape(-1)
        self._pid_flat = t.point_ids.reshape(-1)
        self._cand_rows = np.where(
            t.move_mask[:, :k] == 1, self._feature_row[:, None] + t.point_ids, self.pad_row
        )
        self._cand_block = (
            candidate_blocks(self.world, np.dtype(self.config.feature_dtype), k, self._cand_rows)
            if self.config.obs_mode == "features"
            else None
        )
        self._obs_buffers = self._make_obs_buffers()
        self._obs_shape = {name: a.shape for name, a in self._obs_buffers.items()}
        self._view_offsets = np.arange(NUM_VIEWS)
        self._inactive_mask = np.zeros(k + 1, dtype=np.int8)
        self._inactive_mask[k] = 1
        self._send_rows = np.array([[1, 0], [1, 1]], dtype=np.int8)  # indexed by "may send now"
        # Lookup tables for the scalar observations (cheaper than arithmetic on tiny arrays).
        budget = max(self._budget, 0)
        if self._budget > 0:
            self._budget_left = ((budget - np.arange(budget + 1)) / budget).astype(np.float32)[:, None]
        else:
            self._budget_left = np.full((1, 1), 1.0 if self._budget < 0 else 0.0, dtype=np.float32)
        self._step_fraction = (np.arange(self.config.max_steps + 1) / self.config.max_steps).astype(
            np.float32
        )[:, None]
        self._silent_inbox = _frozen(np.zeros((e, n, self.msg_dim), dtype=np.float32))
        self._silent_from = _frozen(np.zeros((e, n, max(n - 1, 0)), dtype=np.int8))
        self.inbox, self.inbox_from = self._silent_inbox, self._silent_from

    def _draw_episodes(self, count: int) -> np.ndarray:
        p = len(self.episodes)
        if self.config.episode_order == "sequential":
            idx = (self._next_sequential + np.arange(count)) % p
            self._next_sequential = int((self._next_sequential + count) % p)
            return idx
        return self.np_random.integers(0, p, size=count)

    def _start(self, envs: np.ndarray, episode_idx: np.ndarray) -> None:
        """Place the agents of ``envs`` at the starts of ``episode_idx``."""
        n, t = self.num_agents, self.tables
        ag = (envs[:, None] * n + np.arange(n)).ravel()
        self.episode_index = self.episode_index.copy()
        self.episode_index[envs] = episode_idx
        for name, value in (
            ("node", self.episode_tables.start_node[episode_idx].ravel()),
            ("view", self.episode_tables.start_view[episode_idx].ravel()),
            ("goal", np.repeat(self.episode_tables.goal[episode_idx], n)),
            ("active", True),
            ("success", False),
            ("used", 0),
            ("steps", 0),
        ):
            arr = getattr(self, name).copy()
            arr[ag] = value
            setattr(self, name, arr)
        self.goal_local = t.local[self.goal]
        self.dist = self.dist.copy()
        self.dist[ag] = t.distances[t.row_base[self.node[ag]] + self.goal_local[ag]]
        # No inbox to clear: a step delivers into a fresh inbox, and agents of an env that is being
        # reset were inactive in that step, so nothing reached them.
        self.agent_episode = np.repeat(self.episode_index, n)
        self.needs_reset = self.needs_reset.copy()
        self.needs_reset[envs] = False
        self._any_reset = bool(self.needs_reset.any())

    def reset(self, seed: int | None = None, options: Mapping | None = None):
        """Start every env on a new episode; returns ``(observations, infos)``."""
        seed, options = check_seed(seed), check_options(options)
        if seed is not None:
            self.np_random, self._seed = seeding.np_random(seed)
            self._next_sequential = 0
        idx = options.pop("episode_indices", None)
        if options:
            # Gymnasium callers pass free-form options (PettingZoo's own tests do); say which we ignore.
            warnings.warn(
                f"ignoring unknown reset option(s) {sorted(options)}; known: ['episode_indices']",
                stacklevel=2,
            )
        if idx is None:
            idx = self._draw_episodes(self.num_envs)
        else:
            idx = check_episode_indices(idx, self.num_envs, len(self.episodes), self.config.split)
        self._start(np.arange(self.num_envs), idx)
        self.inbox, self.inbox_from = self._silent_inbox, self._silent_from
        f = self._false
        return self._observe(), self._infos(f, f, f, np.ones(self.num_envs, dtype=bool))

    # ------------------------------------------------------------------- step
    def step(self, actions: Mapping):
        """Advance every env one step; returns ``(obs, rewards, terminated, truncated, infos)``.

        ``actions`` is ``{"move": (E, N), "send": (E, N)[, "message": (E, N, M)]}``, checked by
        :class:`~coopvln_env.core.actions.ActionChecker`. Every returned array is batch-first with
        shape (E, N, ...); infos are read-only.
        """
        return self._advance(*self.action_checker.check(actions))

    def _advance(self, move: np.ndarray, send: np.ndarray, msg: np.ndarray | None):
        """``step`` after validation: flat (B,) int64 move and send, (E, N, M) float32 message or None."""
        cfg, t, k, n = self.config, self.tables, self.max_candidates, self.num_agents
        resetting = self.needs_reset
        active = self.active
        if self._any_reset:
            active = active & ~np.repeat(resetting, n)  # agents of an env being reset do not act
        node = self.node
        is_stop = (move == k) & active
        going = active & ~is_stop
        is_move = (move < t.degree[node]) & going
        illegal = going ^ is_move
        if cfg.illegal_move == "raise" and np.count_nonzero(illegal):
            raise self.action_checker.error("move", illegal, "is masked (a padded candidate slot)")
        # Communication: what an agent sends describes its state before it moves.
        wants = (send == 1) & self._may_talk(active)
        transmitted = wants if self._budget < 0 else wants & (self.used < self._budget)
        self.used = self.used + transmitted
        if cfg.message_source == "observation":
            msg = (
                self.feature_table[self._feature_row[node] + self.view]
                .astype(np.float32)
                .reshape(self.num_envs, n, -1)
            )
        if n > 1:
            self._deliver(transmitted.reshape(self.num_envs, n), msg)
        # Moves.
        flat = node * k + np.minimum(move, k - 1)
        self.node = new_node = np.where(is_move, self._nbr_flat[flat], node)
        self.view = np.where(is_move, self._pid_flat[flat], self.view)
        self.steps = steps = self.steps + active
        new_dist = t.distances[t.row_base[new_node] + self.goal_local]
        success = is_stop & (new_dist < SUCCESS_RADIUS_M)
        r = cfg.rewards
        rewards = (self.dist - new_dist) * (r.progress * active)
        if np.count_nonzero(is_stop):
            rewards += np.where(success, r.success, r.failure) * is_stop
            self.success = self.success | success
        if r.message_cost:
            rewards -= r.message_cost * transmitted
        self.dist = new_dist
        timed_out = (steps >= cfg.max_steps) & going
        self.active = going ^ timed_out
        if self._any_reset:
            self._start(np.flatnonzero(resetting), self._draw_episodes(int(resetting.sum())))
        if cfg.autoreset:
            self.needs_reset = ~self.active.reshape(self.num_envs, n).any(axis=1)
            self._any_reset = bool(self.needs_reset.any())
        shape = (self.num_envs, n)
        obs = self._observe()
        infos = self._infos(transmitted, wants & ~transmitted, illegal, resetting)
        return (
            obs,
            rewards.astype(np.float32).reshape(shape),
            is_stop.reshape(shape),
            timed_out.reshape(shape),
            infos,
        )

    def _deliver(self, transmitted: np.ndarray, msg: np.ndarray) -> None:
        """Put this step's transmissions in every receiver's inbox for its next observation."""
        n = self.num_agents
        if not np.count_nonzero(transmitted):
            self.inbox, self.inbox_from = self._silent_inbox, self._silent_from
            return
        if n == 2:
            # Copy only the messages that were sent: under a budget most slots are silent.
            self.inbox_from = transmitted[:, ::-1, None].astype(np.int8)
            inbox = np.zeros((self.num_envs, 2, self.msg_dim), dtype=np.float32)
            env_i, sender = np.nonzero(transmitted)
            inbox[env_i, 1 - sender] = msg[env_i, sender]
            self.inbox = inbox
            return
        # Receivers average the messages that reached them (self excluded).
        w = (transmitted[:, None, :] & self._partner_mask[None]).astype(np.float32)  # (E, recv, send)
        self.inbox_from = np.take_along_axis(
            w, np.broadcast_to(self._partner_index, w.shape[:2] + (n - 1,)), 2
        ).astype(np.int8)
        count = w.sum(axis=2, keepdims=True)
        self.inbox = np.matmul(w / np.maximum(count, 1.0), msg.astype(np.float32, copy=False))

    def _may_talk(self, active: np.ndarray) -> np.ndarray:
        """(B,) agents allowed to transmit: the active ones, and with ``finished_can_send`` every
        agent of an env that still has an active agent (a stopped scout keeps guiding)."""
        if not self.config.finished_can_send:
            return active
        n = self.num_agents
        return np.repeat(active.reshape(self.num_envs, n).any(axis=1), n)

    # ------------------------------------------------------------ observation
    def _observe(self) -> dict[str, np.ndarray]:
        cfg, t, k = self.config, self.tables, self.max_candidates
        e, n = self.num_envs, self.num_agents
        node, view, active = self.node, self.view, self.active
        base = self._feature_row[node]
        heading_bin = view % NUM_HEADINGS
        # Reused arrays, or (ParallelEnv) none: then _fill gathers fresh ones, faster at E = 1.
        obs = dict(self._obs_buffers) if self.reuse_observations else {}
        fill = self._fill
        b = e * n
        if cfg.obs_mode == "features":
            fill(obs, "view", self.feature_table, base + view)
            if self._cand_block is not None:
                fill(obs, "candidates", self._cand_block, node)
            else:
                fill(obs, "candidates", self.feature_table, _take(self._cand_rows, node))
        else:
            self._fill_sum(obs, "view_row", base, view)
            fill(obs, "candidate_rows", self._cand_rows, node)
        self._fill_tiled(obs, "candidate_angles", t.cand_angles, node * NUM_HEADINGS + heading_bin)
        fill(obs, "move_mask", t.move_mask, node)
        mm = obs["move_mask"].reshape(b, k + 1)
        if np.count_nonzero(active) != active.size:
            mm[~active] = self._inactive_mask  # a finished agent can only STOP (a no-op)
        talk = self._may_talk(active)
        can_send = talk if self._budget < 0 else talk & (self.used < self._budget)
        obs["send_mask"] = self._send_rows.take(can_send.view(np.int8), axis=0).reshape(e, n, 2)
        if self._agent_instructions is None:
            obs["instruction"] = _gather(self.episode_tables.tokens, self.agent_episode).reshape(e, n, -1)
            obs["instruction_mask"] = _gather(self.episode_tables.token_mask, self.agent_episode).reshape(
                e, n, -1
            )
        else:
            rows = self.agent_episode * n + np.tile(np.arange(n), e)
            obs["instruction"] = _gather(self._agent_instructions[0], rows).reshape(e, n, -1)
            obs["instruction_mask"] = _gather(self._agent_instructions[1], rows).reshape(e, n, -1)
        obs["message"] = self.inbox
        obs["message_from"] = self.inbox_from
        if self._budget > 0:
            fill(obs, "budget_left", self._budget_left, self.used)
        else:
            fill(obs, "budget_left", self._budget_left, np.zeros(b, dtype=np.int64))
        fill(obs, "step_fraction", self._step_fraction, self.steps)
        if cfg.include_panorama:
            if cfg.obs_mode == "features":
                fill(obs, "panorama", self.feature_table, base[:, None] + self._view_offsets)
            else:
                self._fill_sum(obs, "panorama_rows", base[:, None], self._view_offsets)
            self._fill_tiled(obs, "panorama_angles", t.pano_angles, heading_bin)
        return obs

    def _fill(self, obs: dict, name: str, table: np.ndarray, rows: np.ndarray) -> None:
        """``obs[name] = table[rows]`` as (E, N, ...): into its reused array, or a fresh gather."""
        out = obs.get(name)
        if out is None:
            obs[name] = _gather(table, rows).reshape(self._obs_shape[name])
        else:
            _take(table, rows, out)

    def _fill_sum(self, obs: dict, name: str, a: np.ndarray, b: np.ndarray) -> None:
        """``obs[name] = a + b`` as (E, N, ...), for row numbers in indices mode."""
        out = obs.get(name)
        if out is None:
            obs[name] = (a + b).reshape(self._obs_shape[name])
        else:
            np.add(a, b, out=out.reshape(np.broadcast_shapes(a.shape, b.shape)))

    def _fill_tiled(self, obs: dict, name: str, table: np.ndarray, rows: np.ndarray) -> None:
        """Angle features, tiled to ``angle_feat_size`` along the last axis (``np.tile``)."""
        if name not in obs:
            obs[name] = np.empty(self._obs_shape[name], dtype=np.float32)
        _take_tiled(table, rows, obs[name])

    def _make_obs_buffers(self) -> dict[str, np.ndarray]:
        """One (E, N, ...) array per observation key that ``_observe`` fills in place.

        The instruction, message and send keys are built by their own code and are not here.
        """
        shape = (self.num_envs, self.num_agents)
        skip = ("instruction", "instruction_mask", "message", "message_from", "send_mask")
        return {
            name: np.empty(shape + space.shape, dtype=space.dtype)
            for name, space in self.single_observation_space.spaces.items()
            if name not in skip
        }

    def _infos(self, transmitted, blocked, illegal, reset) -> dict[str, np.ndarray]:
        """Read-only views: several alias the core's state (writing ``viewpoint`` would move agents)."""
        shape = (self.num_envs, self.num_agents)
        return {
            "active": _read_only(self.active, shape),
            "episode_index": _read_only(self.episode_index, self.num_envs),
            "step": _read_only(self.steps, shape),
            "viewpoint": _read_only(self.node, shape),
            "view_index": _read_only(self.view, shape),
            "transmitted": _read_only(transmitted, shape),
            "send_blocked": _read_only(blocked, shape),
            "transmissions_used": _read_only(self.used, shape),
            "illegal_move": _read_only(illegal, shape),
            "success": _read_only(self.success, shape),
            "distance_to_goal": _read_only(self.dist, shape),  # privileged: for evaluation only
            "reset": _read_only(reset, self.num_envs),
        }

    # ---------------------------------------------------------------- helpers
    def episode(self, env: int = 0):
        """The Episode env ``env`` is running."""
        return self.episodes[int(self.episode_index[env])]

    def close(self) -> None:
        """Nothing to release (the core holds numpy arrays only); part of Gymnasium's vector contract."""

    def heading_of(self, view_index: int) -> tuple[float, float]:
        """(heading, elevation) in radians of a view index, for trajectory records."""
        return float(VIEW_HEADINGS[view_index]), float(VIEW_ELEVATIONS[view_index])
