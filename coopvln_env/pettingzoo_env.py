"""The PettingZoo ParallelEnv: a per-agent view of the vectorized core at E = 1.

All dynamics live in :class:`coopvln_env.core.VectorCoopVLN`; this adapter only converts between
PettingZoo's per-agent dicts and the core's arrays, removes finished agents (unless
``absorbing=True``) and records trajectories in the R2R submission format.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from pettingzoo import ParallelEnv

from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.errors import ActionError, ConfigError

WORLD_KEYS = ("world", "world_seed", "connectivity_dir", "r2r_dir", "features")


@functools.lru_cache(maxsize=4)
def _cached_world(world, world_seed, connectivity_dir, r2r_dir, features, feature_dtype):
    from coopvln_env.worlds import load_world

    return load_world(
        world,
        world_seed=world_seed,
        connectivity_dir=connectivity_dir,
        r2r_dir=r2r_dir,
        features=features,
        feature_dtype=feature_dtype,
    )


def world_from_flags(feature_dtype: str = "float32", **flags):
    """Load (once per process and flag set) the world named by the world flags."""
    unknown = set(flags) - set(WORLD_KEYS)
    if unknown:
        raise ConfigError(f"unknown world option(s) {sorted(unknown)}; known: {list(WORLD_KEYS)}")
    norm = {
        k: (str(Path(v).resolve()) if k in ("connectivity_dir", "r2r_dir") and v is not None else v)
        for k, v in flags.items()
    }
    if norm.get("features") is not None and norm["features"] != "geometric":
        norm["features"] = str(Path(norm["features"]).resolve())
    return _cached_world(
        norm.get("world"),
        int(norm.get("world_seed", 0)),
        norm.get("connectivity_dir"),
        norm.get("r2r_dir"),
        norm.get("features"),
        feature_dtype,
    )


class CoopVLNParallelEnv(ParallelEnv):
    """Cooperative VLN with a per-agent transmission budget, as a PettingZoo ParallelEnv.

    Args:
        world_obj: an already loaded :class:`coopvln_env.worlds.World` (else the world flags are used).
        render_mode: ``"rgb_array"`` or ``"ansi"``.
        **options: world flags (``world``, ``world_seed``, ``connectivity_dir``, ``r2r_dir``,
            ``features``) and every :class:`EnvConfig` field. Unknown keys are a ConfigError.
    """

    metadata = {
        "name": "coopvln_v0",
        "render_modes": ["rgb_array", "ansi"],
        "is_parallelizable": True,
        "render_fps": 2,
    }

    def __init__(self, world_obj=None, render_mode: str | None = None, **options):
        world_flags = {k: options.pop(k) for k in WORLD_KEYS if k in options}
        cfg = EnvConfig.from_kwargs(**{"autoreset": False, **options})
        if cfg.autoreset:
            raise ConfigError("autoreset is a vectorized-core option; the ParallelEnv is reset by its caller")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode={render_mode!r}; choose one of {self.metadata['render_modes']}")
        if world_obj is None:
            world_obj = world_from_flags(cfg.feature_dtype, **world_flags)
        elif world_flags:
            raise ConfigError("pass either a loaded world or world flags, not both")
        self.world = world_obj
        self.config = cfg
        self.render_mode = render_mode
        self.core = VectorCoopVLN(world_obj, num_envs=1, config=cfg)
        self.possible_agents = list(self.core.agents)
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.oracle = ParallelOracle(self)
        self._done = np.zeros(len(self.possible_agents), dtype=bool)
        self._finished_flags: dict[str, tuple[bool, bool]] = {}
        self._traj: dict[str, list[list]] = {}
        self._sent_steps: dict[str, list[int]] = {}
        self._moves_before: dict[str, dict[int, int]] = {}
        self._names = self.world.viewpoint_names
        self._action_fields = frozenset(self.core.single_action_space.spaces)
        self._with_message = "message" in self._action_fields
        self._last_node = self.core.node
        self._instr_index = {ep.instr_id: i for i, ep in enumerate(self.core.episodes)}
        self._idle_moves = np.full(len(self.possible_agents), self.core.STOP, dtype=np.int64)

    # PettingZoo requires the very same space object on every call.
    def observation_space(self, agent: str):
        self._check_agent(agent)
        return self.core.single_observation_space

    def action_space(self, agent: str):
        self._check_agent(agent)
        return self.core.single_action_space

    @property
    def feature_table(self) -> np.ndarray:
        """(R*36 + 1, D) rows addressed by the indices-mode observations; the last row is zeros."""
        return self.core.feature_table

    def _check_agent(self, agent: str) -> None:
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode: drawn from the seeded generator, or chosen with
        ``options={"episode_index": i}`` or ``options={"instr_id": "4332_1"}``."""
        options = dict(options or {})
        if "instr_id" in options:
            iid = options.pop("instr_id")
            if iid not in self._instr_index:
                raise ConfigError(f"unknown instr_id {iid!r} in split {self.config.split!r}")
            options["episode_indices"] = [self._instr_index[iid]]
        elif "episode_index" in options:
            options["episode_indices"] = [int(options.pop("episode_index"))]
        obs, info = self.core.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        self._done[:] = False
        self._finished_flags = {}
        self._traj = {a: [self._record(0, i)] for i, a in enumerate(self.agents)}
        self._sent_steps = {a: [] for a in self.agents}
        self._moves_before: dict[str, dict[int, int]] = {a: {} for a in self.agents}
        self._last_node = info["viewpoint"][0]
        return self._split_obs(obs), self._split_info(info, self.agents)

    def _record(self, env: int, i: int) -> list:
        c = self.core
        j = env * c.num_agents + i
        h, e = c.heading_of(int(c.view[j]))
        return [self._names[int(c.node[j])], h, e]

    def _split_obs(self, obs: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        return {a: {k: v[0, self._index[a]] for k, v in obs.items()} for a in self.agents}

    def _split_info(self, info: dict[str, np.ndarray], agents: list[str]) -> dict[str, dict]:
        cols = {k: info[k][0].tolist() for k in self._info_keys}
        out = {}
        for a in agents:
            i = self._index[a]
            out[a] = {
                "viewpoint": cols["viewpoint"][i],  # global node id: env.viewpoint_id(i) names it
                "step": cols["step"][i],
                "transmitted": cols["transmitted"][i],
                "send_blocked": cols["send_blocked"][i],
                "transmissions_used": cols["transmissions_used"][i],
                "illegal_move": cols["illegal_move"][i],
                "success": cols["success"][i],
                "finished": not cols["active"][i],
                "distance_to_goal": cols["distance_to_goal"][i],  # privileged: evaluation only
            }
        return out

    _info_keys = (
        "viewpoint",
        "step",
        "transmitted",
        "send_blocked",
        "transmissions_used",
        "illegal_move",
        "success",
        "active",
        "distance_to_goal",
    )

    def step(self, actions: Mapping[str, Mapping]):
        if not self.agents:
            raise ActionError("step() called with no live agents: call reset() first")
        c = self.core
        move, send, msg = self._parse_actions(actions)
        was_active = c.active
        try:
            obs, rew, term, trunc, info = c._step_validated(move, send, msg)
        except ActionError as e:
            raise ActionError(str(e).replace(" (env 0)", "")) from None
        live = self.agents
        moved = was_active & (info["viewpoint"][0] != self._last_node)
        self._last_node = info["viewpoint"][0]
        sent = info["transmitted"][0]
        if moved.any() or sent.any():
            for a in live:
                i = self._index[a]
                if moved[i]:  # one trajectory entry per viewpoint change (DTW counts repeats)
                    self._traj[a].append(self._record(0, i))
                if sent[i]:
                    self._sent_steps[a].append(int(info["step"][0, i]) - 1)
                    # Index of the trajectory entry the sender stood on when it sent (for rendering).
                    self._moves_before[a][int(info["step"][0, i]) - 1] = (
                        len(self._traj[a]) - 1 - int(moved[i])
                    )
        rew_l, term_l, trunc_l = rew[0].tolist(), term[0].tolist(), trunc[0].tolist()
        rewards, terminations, truncations = {}, {}, {}
        hold = self.config.absorbing and bool(c.active.any())
        for a in live:
            i = self._index[a]
            rewards[a] = rew_l[i]
            if term_l[i] or trunc_l[i]:
                self._finished_flags[a] = (term_l[i], trunc_l[i])
            if hold:
                terminations[a] = truncations[a] = False
            else:
                terminations[a], truncations[a] = self._finished_flags.get(a, (False, False))
        observations = self._split_obs(obs)
        infos = self._split_info(info, live)
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def _parse_actions(self, actions: Mapping[str, Mapping]):
        """Check each live agent's action against the action space and pack the core's arrays."""
        c = self.core
        n = len(self.possible_agents)
        move = self._idle_moves.copy()
        send = np.zeros(n, dtype=np.int64)
        msg = np.zeros((1, n, c.msg_dim), dtype=np.float32) if self._with_message else None
        for a in self.agents:
            if a not in actions:
                raise ActionError(f"no action for live agent {a}")
        fields = self._action_fields
        for a, act in actions.items():
            i = self._index.get(a)
            if i is None:
                raise ActionError(f"action for unknown agent {a!r}; agents are {self.possible_agents}")
            if a not in self.agents:
                continue  # PettingZoo lets callers pass actions for agents that are gone
            if type(act) is not dict and not isinstance(act, Mapping):
                raise ActionError(
                    f"{a}: action must be a dict with keys {sorted(fields)}, got {type(act).__name__}"
                )
            if act.keys() != fields:
                raise ActionError(
                    f"{a}: action needs fields {sorted(fields)}; missing {sorted(fields - set(act))}, "
                    f"unexpected {sorted(set(act) - fields)}"
                )
            m, s = _as_int(act["move"], a, "move"), _as_int(act["send"], a, "send")
            if not 0 <= m <= c.K:
                raise ActionError(f"{a}: action field 'move'={m} is outside [0, {c.K}]")
            if s != 0 and s != 1:
                raise ActionError(f"{a}: action field 'send'={s} is outside [0, 1]")
            move[i], send[i] = m, s
            if msg is not None:
                v = act["message"]
                if not isinstance(v, np.ndarray) or v.dtype.kind != "f":
                    v = np.asarray(v)
                    if v.dtype.kind not in "fiu":
                        raise ActionError(f"{a}: action field 'message' must be numeric, got dtype {v.dtype}")
                if v.shape != (c.msg_dim,):
                    raise ActionError(
                        f"{a}: action field 'message' must have shape ({c.msg_dim},), got {v.shape}"
                    )
                msg[0, i] = v
        if msg is not None and not np.isfinite(msg).all():
            bad = self.possible_agents[int(np.flatnonzero(~np.isfinite(msg[0]).all(axis=1))[0])]
            raise ActionError(f"{bad}: action field 'message' holds NaN or inf")
        return move, send, msg

    # ----------------------------------------------------------- extras
    def trajectories(self) -> list[dict]:
        """This episode's trajectory of each agent in the R2R submission format (one file per agent)."""
        ep = self.core.episode(0)
        return [{"agent": a, "instr_id": ep.instr_id, "trajectory": list(t)} for a, t in self._traj.items()]

    def viewpoint_id(self, node: int) -> tuple[str, str]:
        """(scan, viewpoint id) of a global node id such as ``infos[agent]["viewpoint"]``."""
        return self.world.viewpoint_of(int(node))

    def state(self) -> np.ndarray:
        """A global state for centralised critics: each agent's node id, view index, steps and budget used."""
        c = self.core
        return np.concatenate([c.node, c.view, c.used, c.steps]).astype(np.float32)

    def render(self):
        if self.render_mode is None:
            return None
        from coopvln_env import rendering

        if self.render_mode == "ansi":
            return rendering.render_ansi(self)
        return rendering.render_rgb(self)

    def close(self) -> None:
        pass


def _as_int(x, agent: str, field: str) -> int:
    if type(x) is int or isinstance(x, np.integer):
        return int(x)
    a = np.asarray(x)
    if a.shape not in ((), (1,)):
        raise ActionError(f"{agent}: action field {field!r} must be a scalar, got shape {a.shape}")
    v = a.reshape(()).item()
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        if not np.isfinite(v) or v != int(v):
            raise ActionError(f"{agent}: action field {field!r} must be an integer, got {v!r}")
        return int(v)
    if not isinstance(v, int):
        raise ActionError(f"{agent}: action field {field!r} must be an integer, got {type(v).__name__}")
    return v


class ParallelOracle:
    """Per-agent teacher actions and distances for the ParallelEnv (privileged)."""

    def __init__(self, env: CoopVLNParallelEnv) -> None:
        self._env = env

    def teacher_action(self, agent: str) -> int:
        """Move index of the next hop on a shortest path to the goal; STOP (K) at the goal."""
        return int(self._env.core.oracle.teacher_moves()[0, self._env._index[agent]])

    def distance_to_goal(self, agent: str) -> float:
        return float(self._env.core.dist[self._env._index[agent]])
