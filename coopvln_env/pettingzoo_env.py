"""The PettingZoo ParallelEnv: a per-agent view of the vectorized core at E = 1.

All dynamics live in :class:`coopvln_env.core.VectorCoopVLN`; this adapter only converts between
PettingZoo's per-agent dicts and the core's arrays, removes finished agents (unless
``absorbing=True``) and records trajectories in the R2R submission format.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coopvln_env.config_fields import exact_int
from coopvln_env.core.actions import check_options, require_fields
from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.errors import ActionError, ConfigError, UnknownAgentError
from coopvln_env.graph.geometry import NUM_VIEWS
from coopvln_env.worlds import WORLD_KEYS, World, world_from_flags

AGENT_INFO_KEYS = (
    "viewpoint",
    "step",
    "transmitted",
    "send_blocked",
    "transmissions_used",
    "illegal_move",
    "success",
    "distance_to_goal",
)
"""The core's infos that each agent's info dict carries as they are (besides ``finished``, which
is ``not active``); the RLlib envs build the same dicts."""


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
        "render_modes": ["human", "rgb_array", "ansi"],
        "is_parallelizable": True,
        "render_fps": 2,
    }

    def __init__(self, world_obj: World | None = None, render_mode: str | None = None, **options):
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
        self.core.reuse_observations = False  # PettingZoo callers own (and may keep) their observations
        self.possible_agents = list(self.core.agents)
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.oracle = ParallelOracle(self)
        self._done = np.zeros(len(self.possible_agents), dtype=bool)
        self._finished_flags: dict[str, tuple[bool, bool]] = {}
        self._traj: dict[str, list[list]] = {}
        self._sends: dict[str, list[tuple[int, int]]] = {}
        self._names = self.world.viewpoint_names
        self._last_node = self.core.node
        self._instr_index = {ep.instr_id: i for i, ep in enumerate(self.core.episodes)}
        # What a finished agent "does" in the core's batch: STOP, silent (a no-op for it).
        self._idle_action = {"move": self.core.STOP, "send": 0}
        if "message" in self.core.action_checker.fields:  # a vector, or token ids
            dtype = np.float32 if self.core.vocab_size is None else np.int64
            self._idle_action["message"] = np.zeros(self.core.msg_dim, dtype=dtype)
        if "to" in self.core.action_checker.fields:  # addressing="direct"
            self._idle_action["to"] = np.zeros(len(self.possible_agents), dtype=np.int8)
        self.state_space = self._state_space()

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
            raise UnknownAgentError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode: drawn from the seeded generator, or chosen with
        ``options={"episode_index": i}`` or ``options={"instr_id": "4332_1"}``."""
        options = check_options(options)
        if "instr_id" in options:
            iid = options.pop("instr_id")
            if not isinstance(iid, str) or iid not in self._instr_index:
                raise ConfigError(f"unknown instr_id {iid!r} in split {self.config.split!r}")
            options["episode_indices"] = [self._instr_index[iid]]
        elif "episode_index" in options:
            options["episode_indices"] = [exact_int(options.pop("episode_index"), "episode_index")]
        obs, info = self.core.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        self._done[:] = False
        self._finished_flags = {}
        self._traj = {a: [self._record(0, i)] for i, a in enumerate(self.agents)}
        self._sends = {a: [] for a in self.agents}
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

    _info_keys = (*AGENT_INFO_KEYS, "active")

    def step(self, actions: Mapping[str, Mapping]):
        if not self.agents:
            raise ActionError("step() called with no live agents: call reset() first")
        c = self.core
        was_active, was_talking = c.active, c.active & ~c.acting
        obs, rew, term, trunc, info = c.step(self._batch_actions(actions))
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
                    # The step it was sent at (talk rounds -R..-1), and the trajectory entry the
                    # sender stood on then.
                    at = (
                        int(c.talks[i]) - 1 - c.config.talk_rounds
                        if was_talking[i]
                        else int(info["step"][0, i]) - 1
                    )
                    self._sends[a].append((at, len(self._traj[a]) - 1 - int(moved[i])))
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

    def _batch_actions(self, actions: Mapping[str, Mapping]) -> dict[str, np.ndarray]:
        """Per-agent action dicts as the core's (1, N) batch; the core's ``step`` checks the values.

        A finished agent without an action (or with None) gets the idle action; one given for it is
        checked like any other (the core checks every agent's action too), then ignored by the core.
        """
        if not isinstance(actions, Mapping):
            raise ActionError(f"actions must be a dict of agent id -> action, got {type(actions).__name__}")
        for a in self.agents:
            if a not in actions:
                raise ActionError(f"no action for live agent {a}")
        checker = self.core.action_checker
        for a, act in actions.items():
            if a not in self._index:
                raise ActionError(f"action for unknown agent {a!r}; agents are {self.possible_agents}")
            if act is not None or a in self.agents:
                require_fields(act, checker.fields, f"{a}: action")
        rows = [self._idle_action if actions.get(a) is None else actions[a] for a in self.possible_agents]
        out = {}
        for f in checker.fields:
            values = [row[f] for row in rows]
            # Stacking promotes: a bool message beside a float one would become float, and a
            # string among numbers would be refused without the agent's name. Each agent's
            # value is checked for its own dtype first, naming the agent.
            for a, v in zip(self.possible_agents, values):
                _check_agent_dtype(a, f, v)
            out[f] = checker.stack(f, values)
        return out

    # ----------------------------------------------------------- extras
    def trajectories(self) -> list[dict]:
        """This episode's trajectory of each agent in the R2R submission format (one file per agent)."""
        ep = self.core.episode(0)
        return [{"agent": a, "instr_id": ep.instr_id, "trajectory": list(t)} for a, t in self._traj.items()]

    def sends(self, agent: str) -> list[tuple[int, int]]:
        """``agent``'s transmissions this episode: ``(step, index of its trajectory entry then)``;
        a send in talk round r (0-based, of R = ``talk_rounds``) has step ``r - R``, so -R..-1."""
        self._check_agent(agent)
        return list(self._sends.get(agent, []))

    def stopped(self, agent: str) -> bool:
        """Whether ``agent`` ended its episode with STOP (rather than running out of steps)."""
        self._check_agent(agent)
        return self._finished_flags.get(agent, (False, False))[0]

    def viewpoint_id(self, node: int) -> tuple[str, str]:
        """(scan, viewpoint id) of a global node id such as ``infos[agent]["viewpoint"]``."""
        return self.world.viewpoint_of(int(node))

    def _state_space(self) -> spaces.Box:
        """Bounds of :meth:`state`: node ids, view indices (0-35), transmissions used, steps taken."""
        n, cfg = len(self.possible_agents), self.config
        used_max = cfg.max_steps + cfg.talk_rounds if cfg.budget is None else cfg.budget
        high = np.concatenate(
            [
                np.full(n, self.world.num_nodes - 1),
                np.full(n, NUM_VIEWS - 1),
                np.full(n, used_max),
                np.full(n, cfg.max_steps),
            ]
        ).astype(np.float32)
        return spaces.Box(np.zeros_like(high), high, dtype=np.float32)

    def state(self) -> np.ndarray:
        """A global state for centralised critics: each agent's node id, view index, transmissions used
        and steps taken, in :attr:`state_space`."""
        c = self.core
        return np.concatenate([c.node, c.view, c.used, c.steps]).astype(np.float32)

    def render(self):
        """``rgb_array``: an (H, W, 3) uint8 plan; ``ansi``: the text summary; ``human``: that
        summary printed to stdout (the env has no window), returning None as PettingZoo asks."""
        if self.render_mode is None:
            return None
        from coopvln_env import rendering

        if self.render_mode == "human":
            print(rendering.render_ansi(self), flush=True)
            return None
        if self.render_mode == "ansi":
            return rendering.render_ansi(self)
        return rendering.render_rgb(self)

    def close(self) -> None:
        pass


class ParallelOracle:
    """Per-agent teacher actions and distances for the ParallelEnv (privileged)."""

    def __init__(self, env: CoopVLNParallelEnv) -> None:
        self._env = env

    def teacher_action(self, agent: str) -> int:
        """Move index of the next hop on a shortest path to the goal; STOP (K) at the goal."""
        return int(self._env.core.oracle.teacher_moves()[0, self._env._index[agent]])

    def distance_to_goal(self, agent: str) -> float:
        return float(self._env.core.dist[self._env._index[agent]])


_FIELD_KINDS = {
    "move": ("biuf", "integers"),
    "send": ("biuf", "integers"),
    "message": ("iuf", "numbers"),  # a float vector, or (message_source="token") token ids
    "to": ("biuf", "integers"),  # addressing="direct": 0/1 recipient flags
}
"""The dtype kinds each action field accepts per agent: what the core's check accepts (whole
floats and bools for moves and sends; a message is numeric, never bool)."""


def _check_agent_dtype(agent: str, name: str, value: object) -> None:
    if name not in _FIELD_KINDS:  # another field (a recipient mask): the core's check decides
        return
    kinds, what = _FIELD_KINDS[name]
    dtype = getattr(value, "dtype", None)
    if dtype is None:
        if isinstance(value, (int, float)):
            return  # plain Python numbers: the core checks the values
        else:
            try:
                dtype = np.asarray(value).dtype
            except (TypeError, ValueError):  # ragged: the shape check names the agent
                return
    if np.dtype(dtype).kind not in kinds:
        raise ActionError(f"{agent}: action field {name!r} must hold {what}, got dtype {dtype}")
