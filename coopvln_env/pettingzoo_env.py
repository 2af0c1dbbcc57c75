"""The PettingZoo ParallelEnv: a per-agent view of the vectorized core at E = 1.

All dynamics live in :class:`coopvln_env.core.VectorCoopVLN`; this adapter only converts between
PettingZoo's per-agent dicts and the core's arrays, removes finished agents (unless
``absorbing=True``) and records trajectories in the R2R submission format. A step is the core's
step without the batched packaging that the per-agent dicts would only unpack again: the common
action form is checked with plain comparisons (``_plain_actions``; any other form takes the
core's checker), the core's ``_transition`` runs as in ``VectorCoopVLN.step``, the flat info
arrays (``_info_values``) are read as host lists once, and each agent's observation is built from
rows of the core's tables (``_agent_observations``) instead of a batched gather split per agent;
``reset`` likewise (``_restart``). tests/test_parallel_env_fast_path.py holds it equal to the
core's ``step`` and ``reset`` at E = 1 and E = 4, bit for bit.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coopvln_env.config_fields import exact_int
from coopvln_env.core.actions import check_options, require_fields
from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import INFO_FIELDS, VectorCoopVLN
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
        self._finished_flags: dict[str, tuple[bool, bool]] = {}
        self._traj: dict[str, list[list]] = {}
        self._sends: dict[str, list[tuple[int, int]]] = {}
        self._names = self.world.viewpoint_names
        self._last_node: list[int] = []  # each agent's node after the last reset or step
        # Where the core's flat info values (VectorCoopVLN._info_values) hold _info_keys.
        names = [f.name for f in INFO_FIELDS]
        self._info_columns = [names.index(k) for k in self._info_keys]
        self._instr_index = {ep.instr_id: i for i, ep in enumerate(self.core.episodes)}
        # What a finished agent "does" in the core's batch: STOP, silent (a no-op for it).
        self._idle_action = {"move": self.core.STOP, "send": 0}
        if "message" in self.core.action_checker.fields:  # a vector, or token ids
            dtype = np.float32 if self.core.vocab_size is None else np.int64
            self._idle_action["message"] = np.zeros(self.core.msg_dim, dtype=dtype)
        if "to" in self.core.action_checker.fields:  # addressing="direct"
            self._idle_action["to"] = np.zeros(len(self.possible_agents), dtype=np.int8)
        self.state_space = self._state_space()
        # The fields of the common case that _plain_actions checks without the batched checker:
        # move and send, and a float message vector (not token ids, not recipients).
        fields = self.core.action_checker.fields
        plain = fields == {"move", "send"} or (
            fields == {"move", "send", "message"} and self.core.vocab_size is None
        )
        self._plain_fields = fields if plain else None
        self._message_shape = (self.core.msg_dim,)
        self._batched_message_shape = (1, len(self.possible_agents), self.core.msg_dim)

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
        # The core's reset without its batched packaging, as step (see there).
        c = self.core
        values = c._info_values(*c._restart(seed, options))
        self.agents = list(self.possible_agents)
        self._finished_flags = {}
        cols = [values[j].tolist() for j in self._info_columns]
        nodes, views = cols[0], c.view.tolist()
        self._traj = {a: [self._record(nodes[i], views[i])] for i, a in enumerate(self.agents)}
        self._sends = {a: [] for a in self.agents}
        self._last_node = nodes
        observations = dict(zip(self.agents, c._agent_observations(range(len(self.agents)))))
        return observations, self._split_info(cols, self.agents)

    def _record(self, node: int, view: int) -> list:
        """A trajectory entry: the viewpoint id, heading and elevation of an agent at ``node`` facing ``view``."""
        h, e = self.core.heading_of(view)
        return [self._names[node], h, e]

    def _split_info(self, cols: list[list], agents: list[str]) -> dict[str, dict]:
        """Per-agent info dicts from ``cols``, the host lists of :attr:`_info_keys` over the N agents."""
        viewpoint, step, transmitted, blocked, used, illegal, success, dist, active = cols
        out = {}
        for a in agents:
            i = self._index[a]
            out[a] = {
                "viewpoint": viewpoint[i],  # global node id: env.viewpoint_id(i) names it
                "step": step[i],
                "transmitted": transmitted[i],
                "send_blocked": blocked[i],
                "transmissions_used": used[i],
                "illegal_move": illegal[i],
                "success": success[i],
                "finished": not active[i],
                "distance_to_goal": dist[i],  # privileged: evaluation only
            }
        return out

    _info_keys = (*AGENT_INFO_KEYS, "active")

    def step(self, actions: Mapping[str, Mapping]):
        if not self.agents:
            raise ActionError("step() called with no live agents: call reset() first")
        c = self.core
        was_active = c.active.tolist()
        was_talking = (c.active & ~c.acting).tolist() if c.config.talk_rounds else None
        # The core's step without its batched packaging (see VectorCoopVLN._transition): the same
        # check and the same transition, then this step's observations and flat infos.
        checked = self._plain_actions(actions)
        if checked is None:  # anything else: the batched checker, whose errors name what is wrong
            checked = c.action_checker.check(self._batch_actions(actions))
        rew, term, trunc, step_infos = c._transition(*checked)
        values = c._info_values(*step_infos)
        cols = [values[j].tolist() for j in self._info_columns]
        live = self.agents
        nodes, steps, sent = cols[0], cols[1], cols[2]
        last, self._last_node = self._last_node, nodes
        views = None
        for a in live:
            i = self._index[a]
            moved = was_active[i] and nodes[i] != last[i]
            if moved:  # one trajectory entry per viewpoint change (DTW counts repeats)
                if views is None:
                    views = c.view.tolist()
                self._traj[a].append(self._record(nodes[i], views[i]))
            if sent[i]:
                # The step it was sent at (talk rounds -R..-1), and the trajectory entry the
                # sender stood on then.
                talked = was_talking is not None and was_talking[i]
                at = int(c.talks[i]) - 1 - c.config.talk_rounds if talked else steps[i] - 1
                self._sends[a].append((at, len(self._traj[a]) - 1 - int(moved)))
        rew_l = rew.astype(np.float32).tolist()  # float32, as the core's step returns them
        term_l, trunc_l = term.tolist(), trunc.tolist()
        rewards, terminations, truncations = {}, {}, {}
        hold = self.config.absorbing and any(cols[-1])
        for a in live:
            i = self._index[a]
            rewards[a] = rew_l[i]
            if term_l[i] or trunc_l[i]:
                self._finished_flags[a] = (term_l[i], trunc_l[i])
            if hold:
                terminations[a] = truncations[a] = False
            else:
                terminations[a], truncations[a] = self._finished_flags.get(a, (False, False))
        observations = dict(zip(live, c._agent_observations([self._index[a] for a in live])))
        infos = self._split_info(cols, live)
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def _plain_actions(self, actions: object):
        """The checked (move, send, message, None) of the common case, or None for the general path.

        The common case is what samplers and policies hand in: a dict with an action for every
        agent that has one (finished ones may be left out or None), each a dict of exactly the
        action's fields, with Python int ``move`` in [0, K] and ``send`` in {0, 1} and a finite
        float32 ``message`` of shape (M,). Everything is checked here with plain comparisons, which
        is cheaper at one episode than building the batch and checking it; anything else (other
        types, bad values, unknown agents) returns None, and the batched checker then accepts it
        or raises its error. tests/test_parallel_env_fast_path.py holds both paths equal.
        """
        fields = self._plain_fields
        if fields is None or type(actions) is not dict:
            return None
        k, live, idle = self.core.max_candidates, self.agents, self._idle_action
        with_message = "message" in fields
        message = np.empty(self._batched_message_shape, np.float32) if with_message else None
        moves, sends, found = [], [], 0
        for i, a in enumerate(self.possible_agents):
            act = actions.get(a)
            if act is None:
                if a in actions:
                    found += 1
                if a in live:
                    return None  # the checker names the live agent without an action
                act = idle
            else:
                found += 1
                if type(act) is not dict or act.keys() != fields:
                    return None
            m, s = act["move"], act["send"]
            if type(m) is not int or type(s) is not int or not 0 <= m <= k or not 0 <= s <= 1:
                return None
            moves.append(m)
            sends.append(s)
            if with_message:
                v = act["message"]
                if type(v) is not np.ndarray or v.dtype != np.float32 or v.shape != self._message_shape:
                    return None
                message[0, i] = v
        if found != len(actions):
            return None  # an action for an unknown agent
        if with_message and np.count_nonzero(np.isfinite(message)) != message.size:
            return None
        return np.array(moves, dtype=np.int64), np.array(sends, dtype=np.int64), message, None

    def _batch_actions(self, actions: Mapping[str, Mapping]) -> dict[str, np.ndarray]:
        """Per-agent action dicts as the core's (1, N) batch; ``ActionChecker.check`` checks the values.

        A finished agent without an action (or with None) gets the idle action; one given for it is
        checked like any other (the core checks every agent's action too), then ignored by the core.
        """
        if type(actions) is not dict and not isinstance(actions, Mapping):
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
            kinds = _FIELD_KINDS.get(f, ("", ""))[0]
            for a, v in zip(self.possible_agents, values):
                if type(v) is not int and not (type(v) is np.ndarray and v.dtype.kind in kinds):
                    _check_agent_dtype(a, f, v)  # (a plain int, or an array of an accepted kind, passes)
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
