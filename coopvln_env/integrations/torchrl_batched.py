"""A batched TorchRL ``EnvBase`` over the vectorized core, laid out as VMAS's TorchRL env is.

Import this module only when you want it (``from coopvln_env.integrations.torchrl_batched
import CoopVLNTorchEnv``, or :func:`coopvln_env.integrations.torchrl.make_batched_env`): the
class subclasses TorchRL's ``EnvBase`` when the module is imported, so it imports torch and
torchrl at the top, and nothing else in ``coopvln_env`` imports it.

:class:`CoopVLNTorchEnv` steps E episodes of N agents at once, over the numpy
:class:`~coopvln_env.core.VectorCoopVLN` (CPU) or the device-resident
:class:`~coopvln_env.core.torch_core.TorchVectorCoopVLN` (any torch device), with
``batch_size=[E]`` and one agent group ``"agents"`` whose leaves stack the agents:

======================================  ==============  ============================================
key                                     shape           meaning
======================================  ==============  ============================================
``("agents", "observation")``           [E, N, F]       the flat-discrete view's float32 vector
``("agents", "action_mask")``           [E, N, A] bool  ``A = 2(K+1)``: legal ``2*move + send``
``("agents", "action")``                [E, N]          Categorical(A), masked like the entry above
``("agents", "reward")``                [E, N, 1]       the core's per-agent reward
``("agents", "done" | "terminated" |    [E, N, 1]       per agent, set when its episode ends: an
"truncated")``                                          agent that STOPped is terminated, one that
                                                        ran out of steps truncated
``"done"`` / ``"terminated"`` /         [E, 1]          the episode: done when no agent is active;
``"truncated"``                                         terminated if every agent STOPped,
                                                        truncated if one ran out of steps
``("agents", "info", key)``             [E, N] bool     ``illegal_move``, ``send_blocked``,
                                                        ``transmitted``, ``success``, ``active``
======================================  ==============  ============================================

A finished agent whose episode goes on stays in the batch (absorbing): its mask allows only
STOP without a send, it earns 0, ``("agents", "info", "active")`` is False, and its done flags
wait for the episode's end (TorchRL resets what is done, and an agent cannot be restarted alone).
Finished episodes are restarted by TorchRL's partial resets (``"_reset"`` masks, as collectors
and ``rollout`` send them): only those envs start new episodes. ``message_source`` is
``"observation"`` (the env broadcasts the sender's view feature) by default. With ``"token"``
(V ids, T per message) the action is the flat view's joint ``Categorical(2(K+1) * V**T)``,
``(2*move + send) * V**T + c`` with ``c`` the tokens in base V, first token most significant
(:mod:`coopvln_env.integrations.flat`: one action entry, as BenchMARL requires), its mask each
move x send entry repeated V**T times (code 0 only while no send is possible); the received ids
are one-hot in ``observation``.

``episodes`` (numpy core, or ``record_episodes=True``) keeps one
:class:`~coopvln_env.integrations.batched.EpisodeRecord` per finished episode: its episode index
and each agent's success, steps, transmissions, final distance, return and illegal moves.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.errors import ActionError
from coopvln_env.integrations.batched import (
    EpisodeRecorder,
    FlatLayout,
    action_mask_numpy,
    check_core,
    core_config,
    make_core,
    reset_episodes,
)
from coopvln_env.integrations.flat import split_joint_action, token_radix

GROUP = "agents"
OBSERVATION_KEY = (GROUP, "observation")
MASK_KEY = (GROUP, "action_mask")
ACTION_KEY = (GROUP, "action")
REWARD_KEY = (GROUP, "reward")
INFO_KEYS = ("illegal_move", "send_blocked", "transmitted", "success", "active")


def _host_tensor(a: np.ndarray) -> torch.Tensor:
    """A tensor of a numpy array the core handed out (read-only views are copied, they are small)."""
    return torch.from_numpy(a if a.flags.writeable else a.copy())


class CoopVLNTorchEnv(EnvBase):
    """coopvln as a batched TorchRL env of E episodes (see the module docstring).

    Args:
        core: a :class:`VectorCoopVLN` or ``TorchVectorCoopVLN`` built with ``autoreset=False``
            and ``message_source="observation"`` or ``"token"`` (:func:`make_env` builds one).
        record_episodes: keep :attr:`episodes` (default: on for the numpy core; on a device it
            reads the finished episodes' state back to the host).
    """

    def __init__(self, core: VectorCoopVLN, record_episodes: bool | None = None):
        check_core(core)
        self.core = core
        self._on_device = core.xp.name == "torch"
        device = core.device if self._on_device else torch.device("cpu")
        e, n = core.num_envs, core.num_agents
        super().__init__(device=device, batch_size=torch.Size([e]))
        self.num_envs, self.n_agents = e, n
        self.agent_names = list(core.agents)
        self.layout = layout = FlatLayout.of(core)
        self._scales = [(key, 1.0 / scale, classes) for key, _, _, scale, classes in layout.fields]
        self._codes = layout.codes
        if layout.vocab_size is not None:
            self._radix = torch.as_tensor(
                token_radix(layout.vocab_size, layout.message_tokens),
                device=core.device if self._on_device else None,
            )
        self.record_episodes = (not self._on_device) if record_episodes is None else record_episodes
        self.recorder = EpisodeRecorder(e, n)
        self._stopped = torch.zeros((e, n), dtype=torch.bool, device=device)
        self._timed = torch.zeros((e, n), dtype=torch.bool, device=device)
        self._closed = np.zeros(e, dtype=bool)
        self._seed: int | None = None
        self._started = False
        self._make_specs()

    @property
    def group_map(self) -> dict[str, list[str]]:
        """``{"agents": ["agent_0", ...]}``: the one group, in agent order."""
        return {GROUP: list(self.agent_names)}

    def _make_specs(self) -> None:
        e, n, dev = self.num_envs, self.n_agents, self.device
        a, f = self.layout.num_actions, self.layout.size
        flag = dict(n=2, dtype=torch.bool, device=dev)
        info = Composite({k: Categorical(shape=(e, n), **flag) for k in INFO_KEYS}, shape=(e, n), device=dev)
        self.full_observation_spec = Composite(
            {
                GROUP: Composite(
                    {
                        "observation": Unbounded((e, n, f), dtype=torch.float32, device=dev),
                        "action_mask": Categorical(shape=(e, n, a), **flag),
                        "info": info,
                    },
                    shape=(e, n),
                    device=dev,
                )
            },
            shape=(e,),
            device=dev,
        )
        self.full_action_spec = Composite(
            {
                GROUP: Composite(
                    {"action": Categorical(a, shape=(e, n), dtype=torch.int64, device=dev)},
                    shape=(e, n),
                    device=dev,
                )
            },
            shape=(e,),
            device=dev,
        )
        self.full_reward_spec = Composite(
            {
                GROUP: Composite(
                    {"reward": Unbounded((e, n, 1), dtype=torch.float32, device=dev)},
                    shape=(e, n),
                    device=dev,
                )
            },
            shape=(e,),
            device=dev,
        )
        done = {k: Categorical(shape=(e, 1), **flag) for k in ("done", "terminated", "truncated")}
        agent_done = {k: Categorical(shape=(e, n, 1), **flag) for k in ("done", "terminated", "truncated")}
        self.full_done_spec = Composite(
            {**done, GROUP: Composite(agent_done, shape=(e, n), device=dev)}, shape=(e,), device=dev
        )

    # ------------------------------------------------------------ observations
    def _observation(self, obs: dict, e: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(e, N, F) float32 and (e, N, A) bool tensors of the core's observation dict of e envs."""
        codes = self._codes
        if not self._on_device:
            flat, mask = self.layout.flatten_numpy(obs), action_mask_numpy(obs, codes)
            return torch.from_numpy(flat), torch.from_numpy(mask)
        e, n = self.num_envs if e is None else e, self.n_agents
        parts = []
        for key, factor, classes in self._scales:
            if classes:  # received token ids, one-hot (the "none" id V matches no class)
                ids = obs[key].reshape(e, n, -1, 1)
                classes_t = torch.arange(classes, device=ids.device)
                parts.append((ids == classes_t).to(torch.float32).reshape(e, n, -1))
                continue
            part = obs[key].reshape(e, n, -1).to(torch.float32)
            parts.append(part * factor if factor != 1.0 else part)
        move, send = obs["move_mask"].bool(), obs["send_mask"].bool()
        mask = (move[..., :, None] & send[..., None, :]).reshape(e, n, -1)
        if codes > 1:  # flat.joint_mask: every code while a send is possible, else code 0 only
            mask = mask[..., None].repeat_interleave(codes, dim=-1)
            mask[..., 1:] &= send[..., 1, None, None]
            mask = mask.reshape(e, n, -1)
        return torch.cat(parts, -1), mask

    def _agents_td(self, obs: dict, info: dict[str, torch.Tensor]) -> TensorDict:
        flat, mask = self._observation(obs)
        self.full_action_spec[ACTION_KEY].update_mask(mask)
        e, n, dev = self.num_envs, self.n_agents, self.device
        return TensorDict(
            {
                "observation": flat,
                "action_mask": mask,
                "info": TensorDict(info, batch_size=(e, n), device=dev),
            },
            batch_size=(e, n),
            device=dev,
        )

    def _tensor(self, a) -> torch.Tensor:
        return a if self._on_device else _host_tensor(np.asarray(a))

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        core, e, n = self.core, self.num_envs, self.n_agents
        envs = self._reset_envs(tensordict)
        if envs is None:
            obs, _ = core.reset(seed=self._seed)
            self._seed, self._started = None, True
            self._stopped.zero_()
            self._timed.zero_()
            host_envs = np.arange(e)
        else:
            obs = reset_episodes(core, envs.to(core.device) if self._on_device else envs.cpu().numpy())
            self._stopped[envs] = False
            self._timed[envs] = False
            host_envs = envs.cpu().numpy()
        self._closed[host_envs] = False
        self.recorder.start(host_envs)
        zeros = torch.zeros((e, n), dtype=torch.bool, device=self.device)
        info = {k: zeros for k in ("illegal_move", "send_blocked", "transmitted")}
        info["success"] = self._tensor(core.success).reshape(e, n)
        info["active"] = self._tensor(core.active).reshape(e, n)
        if envs is None:
            agents = self._agents_td(obs, info)
        else:
            agents = self._partial_agents_td(obs, info, envs, host_envs)
        return TensorDict({GROUP: agents}, batch_size=(e,), device=self.device)

    def _partial_agents_td(
        self, obs: dict, info: dict, envs: torch.Tensor, host_envs: np.ndarray
    ) -> TensorDict:
        """The reset's agents entry with only the restarted envs' rows filled.

        TorchRL takes a partial reset's entries for the envs whose ``"_reset"`` is set and keeps
        the others from the input (``_update_during_reset``), so the other rows are never read:
        flattening only the restarted envs halves the cost of a step that restarts some.
        """
        e, n, dev = self.num_envs, self.n_agents, self.device
        index = envs.to(self.core.device) if self._on_device else host_envs
        sub = {k: v[index] for k, v in obs.items()}
        flat_rows, mask_rows = self._observation(sub, len(host_envs))
        flat = torch.empty((e, n, self.layout.size), dtype=torch.float32, device=dev)
        mask = torch.zeros((e, n, self.layout.num_actions), dtype=torch.bool, device=dev)
        flat[envs], mask[envs] = flat_rows, mask_rows
        # The action spec's mask keeps the other envs' rows (their episodes go on).
        spec_mask = self.full_action_spec[ACTION_KEY].mask
        if spec_mask is not None:
            spec_mask = spec_mask.clone()
            spec_mask[envs] = mask_rows
            self.full_action_spec[ACTION_KEY].update_mask(spec_mask)
        return TensorDict(
            {
                "observation": flat,
                "action_mask": mask,
                "info": TensorDict(info, batch_size=(e, n), device=dev),
            },
            batch_size=(e, n),
            device=dev,
        )

    def _reset_envs(self, tensordict: TensorDictBase | None) -> torch.Tensor | None:
        """Indices of the envs a partial reset restarts, or None to restart all (a full reset)."""
        if tensordict is None or not self._started:
            return None
        mask = tensordict.get("_reset", None)
        if mask is None:
            agent_mask = tensordict.get((GROUP, "_reset"), None)
            if agent_mask is None:
                return None
            mask = agent_mask.reshape(self.num_envs, -1).any(-1)
        mask = mask.reshape(self.num_envs)
        if bool(mask.all()):
            return None
        return mask.nonzero().reshape(-1)

    # ------------------------------------------------------------------- step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        core, e, n, dev = self.core, self.num_envs, self.n_agents, self.device
        if not self._started:
            raise ActionError("step() called before reset()")
        action = tensordict.get(ACTION_KEY)
        if action.shape != (e, n):
            raise ActionError(f"{ACTION_KEY}: expected shape ({e}, {n}), got {tuple(action.shape)}")
        action = action.long()
        if not self._on_device:
            action = action.cpu().numpy()
        obs, rew, term, trunc, info = core.step(self._core_action(action))
        t = {k: self._tensor(info[k]).reshape(e, n) for k in INFO_KEYS}
        term_t, trunc_t = self._tensor(term), self._tensor(trunc)
        self._stopped |= term_t
        self._timed |= trunc_t
        env_done = ~t["active"].any(1, keepdim=True)  # (E, 1)
        agent_term = env_done & self._stopped
        agent_trunc = env_done & self._timed
        if self.record_episodes:
            self._record(rew, term, info, env_done)
        agents = self._agents_td(obs, t)
        agents.set("reward", self._tensor(rew).reshape(e, n, 1))
        agents.set("done", env_done.expand(e, n).unsqueeze(-1).clone())
        agents.set("terminated", agent_term.unsqueeze(-1))
        agents.set("truncated", agent_trunc.unsqueeze(-1))
        return TensorDict(
            {
                GROUP: agents,
                "done": env_done,
                "terminated": env_done & agent_term.all(1, keepdim=True),
                "truncated": agent_trunc.any(1, keepdim=True),
            },
            batch_size=(e,),
            device=dev,
        )

    def _core_action(self, action) -> dict:
        """The core's batched action of joint flat actions (numpy on the host, else tensors)."""
        if self._codes == 1:
            return {"move": action // 2, "send": action % 2}
        move, send, code = split_joint_action(action, self._codes)
        radix = self._radix if self._on_device else self._radix.numpy()
        return {"move": move, "send": send, "message": code[..., None] // radix % self.layout.vocab_size}

    def _record(self, rew, term, info, env_done: torch.Tensor) -> None:
        to_host = self.core.xp.to_host
        illegal = to_host(info["illegal_move"]) | to_host(info["send_blocked"])
        self.recorder.add(to_host(rew), to_host(term), illegal)
        done = np.flatnonzero(env_done.reshape(-1).cpu().numpy() & ~self._closed)
        if done.size:
            self.recorder.close(self.core, done)
            self._closed[done] = True

    @property
    def episodes(self) -> list:
        """The episodes finished since the last read (each read empties it); see the module docstring."""
        return self.recorder.pop()

    def _set_seed(self, seed: int | None) -> None:
        # The next full reset re-seeds the core's episode draws (Gymnasium's rule).
        self._seed = seed

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.core.close()
        super().close(raise_if_closed=raise_if_closed)


def make_env(
    num_envs: int = 1,
    seed: int | None = None,
    device: str | torch.device | None = None,
    record_episodes: bool | None = None,
    **options,
) -> CoopVLNTorchEnv:
    """The batched TorchRL env of ``num_envs`` episodes.

    Args:
        num_envs: E, the episodes stepped together.
        seed: the core's seed (episode draws); ``env.set_seed`` re-seeds the next full reset.
        device: None for the numpy core (CPU); a torch device (``"cpu"``, ``"cuda"``) for the
            device-resident torch core on it.
        record_episodes: see :class:`CoopVLNTorchEnv`.
        **options: world flags (``world_obj`` too) and EnvConfig fields; ``message_source`` is
            ``"observation"`` (or ``"token"``, see the module docstring), ``autoreset`` False.
    """
    if device is None:
        core = make_core(num_envs, seed=seed, **options)
    else:
        from coopvln_env.core.torch_core import TorchVectorCoopVLN

        world, cfg = core_config(**options)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
            core = TorchVectorCoopVLN(world, num_envs, cfg, seed=seed, device=device)
    return CoopVLNTorchEnv(core, record_episodes=record_episodes)


def count_illegal_td(td: TensorDictBase) -> int:
    """Illegal moves plus blocked sends in a rollout's ``("next", "agents", "info", ...)`` entries."""
    info = td.get(("next", GROUP, "info"))
    return int(info["illegal_move"].sum().item() + info["send_blocked"].sum().item())
