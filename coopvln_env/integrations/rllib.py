"""RLlib (new API stack): MultiAgentEnvs that end episodes correctly, and a PPO module that masks.

Two env paths, one module (docs/integrations.md):

- **Vectorized (the default of** :func:`ppo_config` **).** :class:`CoopVLNVectorMultiAgentEnv` is an
  RLlib ``VectorMultiAgentEnv`` of E episode slots over ONE :class:`~coopvln_env.core.VectorCoopVLN`:
  one env-runner step advances all E episodes in arrays. RLlib sees E sub-envs
  (:class:`CoopVLNSlotEnv`, ``env.envs[s]``), each one episode slot with the agent ids
  ``agent_0 .. agent_{N-1}``, and keeps one ``MultiAgentEpisode`` per slot, as for its own
  vectorization (``num_envs_per_env_runner``). RLlib's own vectorization of a ``MultiAgentEnv`` is
  ``SyncVectorMultiAgentEnv`` only (RLlib 2.61): E copies stepped one after another, each over an
  E = 1 core. :class:`CoopVLNEnvRunner` (a ``MultiAgentEnvRunner``) builds the vectorized env
  instead; finished slots restart on the next step, RLlib's ``"next_step"`` autoreset, which is the
  core's own ``autoreset``.
- **One episode.** :class:`CoopVLNMultiAgentEnv` wraps one ParallelEnv (``vectorized=False``;
  RLlib's ``SyncVectorMultiAgentEnv`` then steps ``num_envs`` copies).

What both fix over ``ParallelPettingZooEnv`` + the default module:

- **Episode end.** RLlib's wrapper sets ``terminateds["__all__"] = all(terminateds)`` and the same
  for truncations, so when the last agents finish on one step, one by STOP and one by
  ``max_steps``, neither ``__all__`` is set, the episode never ends and the next ``step`` raises
  ``ActionError: step() called with no live agents``. Both envs set ``__all__`` exactly when the
  episode (the slot) has no live agent left (:func:`episode_end_flags`).
- **Masks.** Each observation is ``{"observations": flat (F,), "action_mask": (K+3,)}``: the move
  mask then the send mask, the layout of the logits RLlib's distribution reads for the
  ``Dict(move, send)`` action. :class:`MaskedPPOTorchRLModule` adds ``log(mask)`` to those logits,
  so no padded slot and no send without budget is ever sampled.

**Tokens** (``message_source="token"``, V ids, T per message). The action is the env's own
``Dict(message=MultiDiscrete([V] * T), move, send)``, which RLlib samples as one categorical per
part, and ``action_mask`` has ``T*V + K+3`` entries in the order of those logits (the Dict's sorted
keys): per token every id while a send is possible, else id 0 only
(:func:`~coopvln_env.integrations.flat.token_id_mask`), then the move and send masks
(:func:`dict_action_mask`). The ids chosen are the env's ``message``, unchanged; the received ids
(``message_ids``) enter the flat observation one-hot, as in the flat-discrete view.

ray and torch are imported only when an env, the runner or the module is first used.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.errors import ActionError, ConfigError
from coopvln_env.integrations.batched import EpisodeRecord, EpisodeRecorder, FlatLayout, core_config
from coopvln_env.integrations.flat import count_illegal, flatten_observation, flatten_space, token_id_mask
from coopvln_env.pettingzoo_env import AGENT_INFO_KEYS, CoopVLNParallelEnv
from coopvln_env.worlds import WORLD_KEYS

ENV_NAME = "coopvln_rllib"
DEFAULT_NUM_ENVS = 64
"""E, the episode slots per env runner of the vectorized path when :func:`ppo_config` is not told."""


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


def token_shape(core: VectorCoopVLN) -> tuple[int, int] | None:
    """``(V, T)`` of a core with ``message_source="token"``, else None (no tokens in the action)."""
    return None if core.vocab_size is None else (core.vocab_size, core.msg_dim)


def dict_action_mask(
    move_mask: np.ndarray, send_mask: np.ndarray, tokens: tuple[int, int] | None = None
) -> np.ndarray:
    """(..., A) float32 mask of the ``Dict`` action, in the order of the logits RLlib's distribution
    reads for it (the Dict's sorted keys): ``message`` (T*V, with ``tokens`` = ``(V, T)`` only: per
    token every id while a send is possible, else id 0), ``move`` (K+1), ``send`` (2)."""
    parts = [move_mask, send_mask]
    if tokens is not None:
        parts.insert(0, token_id_mask(send_mask[..., 1] == 1, *tokens))
    return np.concatenate(parts, axis=-1).astype(np.float32)


def _agent_spaces(core: VectorCoopVLN, flat_size: int) -> tuple[spaces.Dict, spaces.Dict]:
    """One agent's RLlib observation space (flat vector and mask) and action space (the env's)."""
    tokens = token_shape(core)
    mask_size = core.max_candidates + 3 + (0 if tokens is None else tokens[0] * tokens[1])
    obs = spaces.Dict(
        {
            "observations": spaces.Box(-np.inf, np.inf, (flat_size,), np.float32),
            "action_mask": spaces.Box(0.0, 1.0, (mask_size,), np.float32),
        }
    )
    return obs, core.single_action_space


def _env_action(action: Mapping) -> dict:
    """The ParallelEnv's action of one agent's RLlib action: ints, the token ids an int64 array."""
    return {k: np.asarray(v, dtype=np.int64) if k == "message" else int(v) for k, v in action.items()}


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
        """coopvln as an RLlib MultiAgentEnv: flat masked observations, the ``Dict(move, send)`` action
        (``Dict(message, move, send)`` with tokens, see the module docstring).

        Args:
            config: ParallelEnv options (RLlib's ``env_config``); ``message_source`` defaults to
                ``"observation"``, since RLlib's default module cannot sample a 512-d message well;
                ``"token"`` adds the discrete message to the action.
        """

        def __init__(self, config: dict | None = None):
            super().__init__()
            options = dict(config or {})
            options.setdefault("message_source", "observation")
            self.par_env = env = CoopVLNParallelEnv(**options)
            self.tokens = token_shape(env.core)
            if "message" in env.core.action_checker.fields and self.tokens is None:
                raise ConfigError(
                    'the RLlib integration needs message_source="observation" or "token": RLlib\'s '
                    "default module cannot sample a continuous message well"
                )
            self.possible_agents = list(env.possible_agents)  # env order, not set order
            self.agents = list(self.possible_agents)
            flat, self._layout = flatten_space(env.core.single_observation_space)
            one_obs, one_action = _agent_spaces(env.core, flat.shape[0])
            self.observation_spaces = {a: one_obs for a in self.possible_agents}
            self.action_spaces = {a: one_action for a in self.possible_agents}
            self.observation_space = spaces.Dict(self.observation_spaces)
            self.action_space = spaces.Dict(self.action_spaces)

        def _convert(self, obs: dict) -> dict:
            return {
                a: {
                    "observations": flatten_observation(o, self._layout),
                    "action_mask": dict_action_mask(o["move_mask"], o["send_mask"], self.tokens),
                }
                for a, o in obs.items()
            }

        def reset(self, *, seed=None, options=None):
            obs, infos = self.par_env.reset(seed=seed, options=options)
            self.agents = list(self.par_env.agents)
            return self._convert(obs), infos

        def step(self, action_dict):
            actions = {a: _env_action(act) for a, act in action_dict.items()}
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


def _slot_env_class():
    """Build :class:`CoopVLNSlotEnv` on first use (it subclasses RLlib's MultiAgentEnv)."""
    from ray.rllib.env.multi_agent_env import MultiAgentEnv

    class CoopVLNSlotEnv(MultiAgentEnv):
        """One episode slot of a :class:`CoopVLNVectorMultiAgentEnv` (``vector_env.envs[slot]``).

        RLlib's env runner reads a sub-env's agent ids and spaces from it to open the slot's
        episodes; the slot is stepped by the vector env, with all the others. Called on its own
        (RLlib's env checker does), ``reset`` and ``step`` run a one-slot copy of the vector env
        on the same world, the same code at E = 1, so the shared batch is never disturbed;
        ``agents`` follows only those calls.
        """

        def __init__(self, parent, slot: int):
            super().__init__()
            self.slot = slot
            self._parent = parent
            self._solo = None
            self.possible_agents = list(parent.possible_agents)
            self.agents = list(self.possible_agents)
            self.observation_spaces = parent.single_observation_spaces
            self.action_spaces = parent.single_action_spaces
            self.observation_space = parent.single_observation_space
            self.action_space = parent.single_action_space

        def reset(self, *, seed=None, options=None):
            if self._solo is None:
                self._solo = self._parent.one_slot_copy()
            obs, infos = self._solo.reset(seed=seed, options=options)
            self.agents = list(obs[0])
            return obs[0], infos[0]

        def step(self, action_dict):
            if self._solo is None:
                raise ActionError("step() called before reset()")
            obs, rew, term, trunc, infos = self._solo.step([action_dict])
            self.agents = list(obs[0])
            return obs[0], rew[0], term[0], trunc[0], infos[0]

    CoopVLNSlotEnv.__module__, CoopVLNSlotEnv.__qualname__ = __name__, "CoopVLNSlotEnv"
    return CoopVLNSlotEnv


def _vector_env_class():
    """Build :class:`CoopVLNVectorMultiAgentEnv` on first use (it subclasses RLlib's VectorMultiAgentEnv)."""
    from ray.rllib.env.vector.vector_multi_agent_env import VectorMultiAgentEnv

    slot_env = __getattr__("CoopVLNSlotEnv")

    class CoopVLNVectorMultiAgentEnv(VectorMultiAgentEnv):
        """E episodes of coopvln as one RLlib ``VectorMultiAgentEnv``, stepped in arrays by one core.

        Slot ``s`` (``envs[s]``) runs one episode at a time with the agents ``agent_0 ..
        agent_{N-1}``; every list this env returns has one multi-agent dict per slot, as RLlib's
        ``SyncVectorMultiAgentEnv`` returns them, and each slot follows the one-episode env's
        rules: an agent is in a step's dicts while it is live and on the step it finishes
        (``terminated`` by STOP, ``truncated`` at ``max_steps``), then leaves; ``__all__`` is set on
        the step the slot's last agents finish (:func:`episode_end_flags`). A finished slot
        restarts on the next ``step`` (``"next_step"`` autoreset, RLlib's convention): that step
        returns the new episode's first observations, reward 0 and no done flag, and needs no
        actions for the slot (RLlib's runner opens a new episode for it and sends none).

        Args:
            num_envs: E, the episode slots.
            config: ParallelEnv options (RLlib's ``env_config``), ``world_obj`` for a loaded world;
                ``message_source`` defaults to ``"observation"``; ``"token"`` adds the discrete
                message to the action (as in :class:`CoopVLNMultiAgentEnv`).
            seed: the core's seed (episode draws); ``reset(seed=...)`` re-seeds it.

        ``recorder`` keeps the per-agent outcome of every finished episode
        (:meth:`pop_episodes`); ``illegal_moves`` counts padded-slot moves and sends without budget.
        """

        metadata = {"autoreset_mode": "next_step"}

        def __init__(self, num_envs: int = 1, config: Mapping | None = None, seed: int | None = None):
            super().__init__()
            options = dict(config or {})
            world_obj = options.pop("world_obj", None)
            world_obj, cfg = core_config(world_obj, **options)
            # RLlib's next-step autoreset is the core's own: a finished env restarts on the next
            # step, its agents idle in it.
            self.core = core = VectorCoopVLN(
                world_obj, num_envs=num_envs, config=dataclasses.replace(cfg, autoreset=True), seed=seed
            )
            self.tokens = token_shape(core)
            self._action_keys = {"move", "send"} | ({"message"} if self.tokens else set())
            extra = sorted(core.action_checker.fields - self._action_keys)
            if extra:
                raise ConfigError(
                    f"the vectorized RLlib env takes move, send and token message actions only, not {extra}"
                )
            self._one_slot_options = {
                **{k: v for k, v in options.items() if k not in WORLD_KEYS},
                "world_obj": world_obj,
            }
            self.num_envs, self.num_agents = core.num_envs, core.num_agents
            self.possible_agents = list(core.agents)
            self._index = {a: i for i, a in enumerate(self.possible_agents)}
            self.layout = FlatLayout.of(core, joint=False)  # the factored token action has no joint size
            one_obs, one_action = _agent_spaces(core, self.layout.size)
            self.single_observation_spaces = {a: one_obs for a in self.possible_agents}
            self.single_action_spaces = {a: one_action for a in self.possible_agents}
            self.single_observation_space = spaces.Dict(self.single_observation_spaces)
            self.single_action_space = spaces.Dict(self.single_action_spaces)
            self.envs = [slot_env(self, s) for s in range(self.num_envs)]
            self.recorder = EpisodeRecorder(self.num_envs, self.num_agents)
            self.illegal_moves = 0
            self._illegal_reported = 0
            self._started = False

        def one_slot_copy(self):
            """A one-slot env of the same options on the same world (what a slot's own calls step)."""
            return type(self)(1, self._one_slot_options)

        # ------------------------------------------------------------------ RLlib API
        def reset(self, *, seed=None, options=None):
            """Start a new episode in every slot; ``([obs per slot], [infos per slot])``."""
            if isinstance(seed, (list, tuple)):
                seed = seed[0]  # one core, one generator: the first seed seeds it
            obs, info = self.core.reset(seed=seed, options=options)
            self.recorder.start(slice(None))
            self._started = True
            everyone = np.ones((self.num_envs, self.num_agents), dtype=bool)
            out = self._dicts(obs, info, everyone, np.ones(self.num_envs, dtype=bool))
            return out[0], out[4]

        def step(self, actions: Sequence[Mapping | None]):
            """Step every slot; ``actions[s]`` maps each live agent of slot ``s`` to ``{"move", "send"}``
            (and ``"message"``, its T token ids, with tokens).

            Returns five lists of one dict per slot (observations, rewards, terminateds,
            truncateds, infos), the done dicts with ``"__all__"``.
            """
            if not self._started:
                raise ActionError("step() called before reset()")
            core, e, n = self.core, self.num_envs, self.num_agents
            was_active = core.active.reshape(e, n)  # the core builds a new array each step
            obs, rew, term, trunc, info = core.step(self._batch_actions(actions, was_active))
            fresh = info["reset"]  # the slots restarted by this step (they finished on the last)
            if fresh.any():
                self.recorder.start(np.flatnonzero(fresh))
            illegal = info["illegal_move"].astype(np.int64) + info["send_blocked"]
            self.illegal_moves += int(illegal.sum())
            self.recorder.add(rew, term, illegal)
            ended = was_active.any(axis=1) & ~info["active"].any(axis=1)
            if ended.any():
                self.recorder.close(core, np.flatnonzero(ended))
            return self._dicts(obs, info, was_active | fresh[:, None], fresh, rew, term, trunc, ended)

        def pop_illegal_moves(self) -> int:
            """Illegal moves plus sends without budget since the last call (what the callback logs)."""
            new, self._illegal_reported = self.illegal_moves - self._illegal_reported, self.illegal_moves
            return new

        def pop_episodes(self) -> list[EpisodeRecord]:
            """The per-agent outcomes of the episodes finished since the last call, in finishing order."""
            return self.recorder.pop()

        def close_extras(self, **kwargs):
            if hasattr(self, "core"):  # not when __init__ raised
                self.core.close()

        # ------------------------------------------------------------------ helpers
        def _batch_actions(self, actions, live: np.ndarray) -> dict[str, np.ndarray]:
            """The core's (E, N[, T]) action arrays of the per-slot action dicts."""
            e, n = self.num_envs, self.num_agents
            if len(actions) != e:
                raise ActionError(f"step() needs one action dict per slot ({e}), got {len(actions)}")
            move = np.full((e, n), self.core.STOP, dtype=np.int64)  # STOP: a no-op for the idle
            send = np.zeros((e, n), dtype=np.int64)
            given = np.zeros((e, n), dtype=bool)
            batch = {"move": move, "send": send}
            message = None
            if self.tokens is not None:  # id 0 for the idle, whose message never goes out
                message = batch["message"] = np.zeros((e, n, self.tokens[1]), dtype=np.int64)
            keys, index = self._action_keys, self._index
            for s, act in enumerate(actions):
                if not act:
                    continue
                for agent, a in act.items():
                    i = index.get(agent)
                    if i is None:
                        raise ActionError(f"slot {s}: action for unknown agent {agent!r}")
                    if not isinstance(a, Mapping) or set(a) != keys:
                        raise ActionError(f"slot {s}, {agent}: an action is {self._action_form()}, got {a!r}")
                    move[s, i], send[s, i], given[s, i] = a["move"], a["send"], True
                    if message is not None:
                        ids = np.asarray(a["message"])
                        if ids.shape != message.shape[2:]:
                            raise ActionError(
                                f"slot {s}, {agent}: message must be {message.shape[2]} token ids, got {ids!r}"
                            )
                        message[s, i] = ids  # the core checks the ids, naming the agent
            missing = live & ~given
            if missing.any():
                s, i = np.argwhere(missing)[0]
                raise ActionError(f"slot {s}: no action for live agent {self.possible_agents[i]}")
            return batch

        def _action_form(self) -> str:
            if self.tokens is None:
                return "{'move': int, 'send': int}"
            return f"{{'move': int, 'send': int, 'message': {self.tokens[1]} ids in [0, {self.tokens[0]})}}"

        def _dicts(self, obs, info, present, fresh, rew=None, term=None, trunc=None, ended=None):
            """The per-slot multi-agent dicts of one reset (``rew`` None) or step.

            ``present`` (E, N): who is in this step's dicts; ``fresh`` (E,): slots on a new episode's
            first observation (reward 0, no flag); ``ended`` (E,): slots whose last agents finished.
            """
            e, n = self.num_envs, self.num_agents
            b = e * n
            # Row views and per-agent tuples built at C speed; the loops below only pick them.
            flat = list(self.layout.flatten_numpy(obs).reshape(b, -1))
            mask = list(dict_action_mask(obs["move_mask"], obs["send_mask"], self.tokens).reshape(b, -1))
            columns = [info[k].reshape(b).tolist() for k in AGENT_INFO_KEYS]
            columns.append((~info["active"]).reshape(b).tolist())
            infos = list(zip(*columns))
            keys = (*AGENT_INFO_KEYS, "finished")
            ids, pres = self.possible_agents, present.reshape(b).tolist()
            stepped = rew is not None
            if stepped:
                rew_l, term_l, trunc_l = (
                    rew.reshape(b).tolist(),
                    term.reshape(b).tolist(),
                    trunc.reshape(b).tolist(),
                )
                fresh_l, end_l = fresh.tolist(), ended.tolist()
                stopped_all = (~(present & ~term).any(axis=1)).tolist()
            all_obs, all_rew, all_term, all_trunc, all_info = [], [], [], [], []
            for s in range(e):
                o_s, i_s = {}, {}
                r_s, t_s, u_s = {}, {}, {}
                for j in range(s * n, s * n + n):
                    if not pres[j]:
                        continue
                    a = ids[j - s * n]
                    o_s[a] = {"observations": flat[j], "action_mask": mask[j]}
                    i_s[a] = dict(zip(keys, infos[j]))
                    if stepped:
                        r_s[a], t_s[a], u_s[a] = rew_l[j], term_l[j], trunc_l[j]
                all_obs.append(o_s)
                all_info.append(i_s)
                if not stepped:
                    continue
                if fresh_l[s]:  # a new episode's first observation: nothing happened to it yet
                    r_s = dict.fromkeys(o_s, 0.0)
                    t_s, u_s = dict.fromkeys(o_s, False), dict.fromkeys(o_s, False)
                    t_s["__all__"] = u_s["__all__"] = False
                else:
                    t_s["__all__"] = end_l[s] and stopped_all[s]
                    u_s["__all__"] = end_l[s] and not stopped_all[s]
                all_rew.append(r_s)
                all_term.append(t_s)
                all_trunc.append(u_s)
            return all_obs, all_rew, all_term, all_trunc, all_info

    CoopVLNVectorMultiAgentEnv.__module__ = __name__
    CoopVLNVectorMultiAgentEnv.__qualname__ = "CoopVLNVectorMultiAgentEnv"
    return CoopVLNVectorMultiAgentEnv


def _connector_classes():
    """RLlib's two module-to-env pieces that find a sub-env's episode by its id, with a dict.

    In RLlib 2.61 ``ListifyDataForVectorEnv`` and ``UnBatchToIndividualItems`` look the episode of
    each (episode, agent) key up by a linear scan over all E episodes, once per column: O(E^2) per
    step, a third of a runner's time at E = 1024 (profiled). These are the same pieces, the same
    output, with the scan replaced by a lookup; :class:`CoopVLNEnvRunner` puts them in its
    pipeline in place of RLlib's.
    """
    from collections import defaultdict

    from ray.rllib.connectors.module_to_env import ListifyDataForVectorEnv, UnBatchToIndividualItems
    from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
    from ray.rllib.utils.spaces.space_utils import unbatch as unbatch_fn

    def first_index(episodes) -> dict:
        index: dict = {}
        for i, eps in enumerate(episodes):
            index.setdefault(eps.id_, i)  # the scan's answer: the first match
        return index

    class ListifyByEpisodeId(ListifyDataForVectorEnv):
        def __call__(self, *, rl_module, batch, episodes, explore=None, shared_data=None, **kwargs):
            if not episodes or not isinstance(episodes[0], MultiAgentEpisode):
                return super().__call__(
                    rl_module=rl_module,
                    batch=batch,
                    episodes=episodes,
                    explore=explore,
                    shared_data=shared_data,
                    **kwargs,
                )
            index, renamed = first_index(episodes), shared_data.get("old_episode_ids", {})
            for column in list(batch):
                new_column_data = [{} for _ in episodes]
                for (eps_id, agent_id, _), value in batch[column].items():
                    assert len(value) == 1
                    new_column_data[index.get(renamed.get(eps_id, eps_id), 0)][agent_id] = value[0]
                batch[column] = new_column_data
            return batch

    class UnBatchByEpisodeId(UnBatchToIndividualItems):
        def __call__(self, *, rl_module, batch, episodes, explore=None, shared_data=None, **kwargs):
            structure = shared_data.get("memorized_map_structure")
            if not isinstance(structure, dict):  # not the multi-agent case: RLlib's own code
                return super().__call__(
                    rl_module=rl_module,
                    batch=batch,
                    episodes=episodes,
                    explore=explore,
                    shared_data=shared_data,
                    **kwargs,
                )
            renamed = shared_data.get("vector_env_episodes_map", {})
            by_id = {}
            for eps in episodes:
                by_id.setdefault(eps.id_, eps)
            for module_id, module_data in batch.copy().items():
                if module_id not in structure:
                    raise KeyError(f"ModuleID={module_id} not found in `memorized_map_structure`!")
                for column, column_data in module_data.items():
                    column_data = unbatch_fn(column_data)
                    new_column_data = defaultdict(list)
                    for i, (eps_id, agent_id) in enumerate(structure[module_id]):
                        key = (eps_id, agent_id, module_id)
                        eps_id = renamed.get(eps_id, eps_id)
                        episode = by_id.get(eps_id)
                        if episode is None:
                            raise ValueError(f"No episode found that matches the ID={eps_id}.")
                        if episode.agent_episodes and not episode.is_done:
                            sa_episode = episode.agent_episodes.get(agent_id)
                            if sa_episode is None or sa_episode.is_done:
                                raise ValueError(
                                    f"Agent {agent_id!r} is missing or already done for episode "
                                    f"{episode.id_!r}, but only live agents should reach the "
                                    "module-to-env pipeline."
                                )
                        new_column_data[key].append(column_data[i])
                    module_data[column] = dict(new_column_data)
            return batch

    return {ListifyDataForVectorEnv: ListifyByEpisodeId, UnBatchToIndividualItems: UnBatchByEpisodeId}


def _runner_class():
    """Build :class:`CoopVLNEnvRunner` on first use (it subclasses RLlib's MultiAgentEnvRunner)."""
    from ray.rllib.callbacks.utils import make_callback
    from ray.rllib.env.env_context import EnvContext
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    vector_env = __getattr__("CoopVLNVectorMultiAgentEnv")
    faster = _connector_classes()

    class CoopVLNEnvRunner(MultiAgentEnvRunner):
        """RLlib's MultiAgentEnvRunner over a :class:`CoopVLNVectorMultiAgentEnv` of
        ``num_envs_per_env_runner`` slots, instead of ``num_envs_per_env_runner`` copies of a
        one-episode env in RLlib's ``SyncVectorMultiAgentEnv``; sampling, episodes, connectors and
        metrics are RLlib's. It builds the coopvln env from ``env_config`` whatever ``config.env``
        names. The env check (unless ``disable_env_checking``) runs on one slot: all slots are one
        core and one code path. Its module-to-env pipeline finds episodes by id with a dict
        (:func:`_connector_classes`), where RLlib's pieces scan all E episodes per agent.
        """

        def __init__(self, config, **kwargs):
            super().__init__(config=config, **kwargs)
            pieces = self._module_to_env.connectors if self._module_to_env is not None else []
            for i, piece in enumerate(pieces):
                if type(piece) in faster:
                    pieces[i] = faster[type(piece)](
                        input_observation_space=piece.input_observation_space,
                        input_action_space=piece.input_action_space,
                    )

        def make_env(self):
            if self.env is not None:
                self.env.close()
                self.env = None
            env_ctx = self.config.env_config
            if not isinstance(env_ctx, EnvContext):
                env_ctx = EnvContext(
                    env_ctx,
                    worker_index=self.worker_index,
                    num_workers=self.config.num_env_runners,
                    remote=self.config.remote_worker_envs,
                )
            self.env = vector_env(self.config.num_envs_per_env_runner, dict(env_ctx))
            self.num_envs = self.env.num_envs
            if not self.config.disable_env_checking:
                check_multiagent_environments(self.env.envs[0])
            self._needs_initial_reset = True
            make_callback(
                "on_environment_created",
                callbacks_objects=self._callbacks,
                callbacks_functions=self.config.callbacks_on_environment_created,
                kwargs=dict(env_runner=self, metrics_logger=self.metrics, env=self.env, env_context=env_ctx),
            )

    CoopVLNEnvRunner.__module__, CoopVLNEnvRunner.__qualname__ = __name__, "CoopVLNEnvRunner"
    return CoopVLNEnvRunner


def _callback_class():
    """Build :class:`IllegalMoveCounter` on first use (it subclasses RLlib's callback)."""
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class IllegalMoveCounter(RLlibCallback):
        """Logs ``illegal_moves`` (padded-slot moves plus sends with no budget): from each step's
        infos on the one-episode path, once per ``sample()`` from the vectorized env's count."""

        def on_episode_step(self, *, episode, env=None, metrics_logger=None, **kwargs):
            if hasattr(env, "pop_illegal_moves"):
                return  # the vectorized env counts them (on_sample_end)
            infos = episode.get_infos(-1)
            bad = count_illegal({a: i for a, i in infos.items() if isinstance(i, dict)})
            if metrics_logger is not None:
                metrics_logger.log_value("illegal_moves", bad, reduce="sum")

        def on_sample_end(self, *, env_runner=None, metrics_logger=None, **kwargs):
            env = getattr(env_runner, "env", None)
            if hasattr(env, "pop_illegal_moves") and metrics_logger is not None:
                metrics_logger.log_value("illegal_moves", env.pop_illegal_moves(), reduce="sum")

    IllegalMoveCounter.__module__, IllegalMoveCounter.__qualname__ = __name__, "IllegalMoveCounter"
    return IllegalMoveCounter


_LAZY = {
    "MaskedPPOTorchRLModule": _module_class,
    "CoopVLNMultiAgentEnv": _env_class,
    "CoopVLNSlotEnv": _slot_env_class,
    "CoopVLNVectorMultiAgentEnv": _vector_env_class,
    "CoopVLNEnvRunner": _runner_class,
    "IllegalMoveCounter": _callback_class,
}


def __getattr__(name: str):
    # The classes subclass RLlib's, so they are built on first access and cached as module
    # attributes: remote env runners unpickle them by reference to this module.
    if name in _LAZY:
        cls = globals().get(name)  # called directly too (below): build each class once
        if cls is None:
            cls = globals()[name] = _LAZY[name]()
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


def ppo_config(
    env_config: dict | None = None,
    *,
    hidden: tuple[int, ...] = (64, 64),
    vectorized: bool = True,
    num_envs: int | None = None,
):
    """A PPOConfig with one policy shared by every agent and the masked module; set the rest yourself.

    Args:
        env_config: ParallelEnv options; with ``message_source="token"`` the policy also picks each
            message's ids, masked like move and send (the module docstring).
        hidden: the MLP's hidden widths (policy and value nets alike).
        vectorized: each env runner steps one :class:`CoopVLNVectorMultiAgentEnv` of ``num_envs``
            episode slots (:class:`CoopVLNEnvRunner`); False: RLlib's ``SyncVectorMultiAgentEnv`` of
            ``num_envs`` one-episode :class:`CoopVLNMultiAgentEnv` copies.
        num_envs: ``num_envs_per_env_runner``; default :data:`DEFAULT_NUM_ENVS` vectorized, else 1.

    The caller chooses ``env_runners(num_env_runners=...)`` and ``training(...)``; with
    ``ray.init(address="auto")`` before ``build_algo()`` the env runners spread over a cluster.
    """
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    if num_envs is None:
        num_envs = DEFAULT_NUM_ENVS if vectorized else 1
    spec = RLModuleSpec(
        module_class=__getattr__("MaskedPPOTorchRLModule"),
        model_config=DefaultModelConfig(fcnet_hiddens=list(hidden), vf_share_layers=False),
    )
    runner = {"env_runner_cls": __getattr__("CoopVLNEnvRunner")} if vectorized else {}
    return (
        PPOConfig()
        .environment(register(), env_config=dict(env_config or {}))
        .env_runners(num_envs_per_env_runner=num_envs, **runner)
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *a, **k: "shared")
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={"shared": spec}))
        .callbacks(__getattr__("IllegalMoveCounter"))
    )
