"""The flat-discrete view: one ``Discrete((K+1)*2)`` action, one ``action_mask``, a flat observation.

Action ``a`` means ``move = a // 2`` and ``send = a % 2``. ``action_mask[a]`` is
``move_mask[move] * send_mask[send]``, so a masked sampler can choose neither a padded slot nor a
send with no budget left. This is the layout BenchMARL, TorchRL and SB3's maskable algorithms
read with no glue (PettingZoo's classic envs use it too): each observation is
``{"observation": (F,) float32, "action_mask": (2*(K+1),) int8}``.

With ``message_source="token"`` (V = ``vocab_size`` ids, T = ``message_tokens`` per message) the
action is the joint ``Discrete(2(K+1) * V**T)`` of move, send and tokens, as MPE's
``simple_reference`` joins its moves and words in one ``Discrete(50)``:
``a = (2*move + send) * V**T + c``, ``c`` the tokens as a base-V number, the first token most
significant (:func:`split_joint_action`). While a send is possible every token combination is
legal (the mask repeats each move x send entry V**T times; with ``send = 0`` the tokens are
ignored, so those entries act alike, and a uniform sampler still sends half the time); with no
send possible (no budget left, a finished agent) only code 0 is (:func:`joint_mask`). The received ids
(``message_ids``, V where nothing arrived) enter the flat observation one-hot, V floats per id,
all zero where nothing arrived.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coopvln_env.errors import ActionError, ConfigError
from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

MASK_KEYS = ("move_mask", "send_mask")
ONE_HOT_KEYS = ("message_ids",)
"""Integer fields flattened one-hot (ids 0..high-1, ``high`` meaning none: all zeros) rather than scaled."""
MAX_JOINT_ACTIONS = 1 << 14
"""The largest joint ``Discrete(2(K+1) * V**T)`` the flat view builds; larger vocabularies need a
factored action (the Gymnasium/SB3 adapter's ``MultiDiscrete``)."""


class FlatField(NamedTuple):
    """One observation field's place in the flat vector (:func:`flatten_space`)."""

    key: str
    size: int
    """Floats it takes: its entries, times ``classes`` when one-hot."""
    scale: float
    """What its entries are divided by (an integer field's upper bound; 1.0 otherwise)."""
    classes: int = 0
    """One-hot width per entry (0: scaled, not one-hot)."""


def flatten_space(space: spaces.Dict) -> tuple[spaces.Box, list[FlatField]]:
    """The flat Box of a Dict of Boxes, and its layout ``[(key, size, scale, classes)]`` in key order.

    Integer fields (instruction token ids, feature rows) are divided by their upper bound, so every
    entry of the flat vector is a float of moderate size that an MLP can take as it is; received
    message ids (:data:`ONE_HOT_KEYS`) are one-hot, as a listener needs them.
    """
    layout = []
    for key, sub in space.spaces.items():
        if not isinstance(sub, spaces.Box):
            raise ConfigError(f"observation field {key!r} is {sub}, not a Box: cannot flatten it")
        entries = int(np.prod(sub.shape))
        if key in ONE_HOT_KEYS:
            classes = int(np.max(sub.high))
            layout.append(FlatField(key, entries * classes, 1.0, classes))
            continue
        integer = np.issubdtype(sub.dtype, np.integer) and key not in MASK_KEYS
        high = float(np.max(sub.high)) if integer else 1.0
        layout.append(FlatField(key, entries, high if high > 1.0 else 1.0))
    size = sum(f.size for f in layout)
    return spaces.Box(-np.inf, np.inf, (size,), np.float32), layout


def one_hot(ids: np.ndarray, classes: int) -> np.ndarray:
    """(..., classes) float32 one-hot of integer ``ids``; an id outside [0, classes) is all zeros."""
    return (ids[..., None] == np.arange(classes)).astype(np.float32)


def flatten_observation(obs: Mapping[str, np.ndarray], layout: list[FlatField]) -> np.ndarray:
    """One agent's Dict observation as the flat float32 vector of :func:`flatten_space`."""
    parts = [
        one_hot(np.asarray(obs[f.key]).reshape(-1), f.classes).reshape(-1)
        if f.classes
        else np.asarray(obs[f.key], dtype=np.float32).reshape(-1) / f.scale
        for f in layout
    ]
    return np.concatenate(parts)


def token_codes(vocab_size: int | None, message_tokens: int) -> int:
    """V**T, how many token combinations one joint action distinguishes (1 without tokens)."""
    return 1 if vocab_size is None else vocab_size**message_tokens


def token_radix(vocab_size: int, message_tokens: int) -> np.ndarray:
    """(T,) int64 ``[V**(T-1), ..., V, 1]``: token t of code ``c`` is ``c // radix[t] % V``."""
    return vocab_size ** np.arange(message_tokens - 1, -1, -1, dtype=np.int64)


def split_joint_action(action, codes: int):
    """``(move, send, code)`` of joint flat actions ``(2*move + send) * codes + code`` (numpy
    arrays, tensors or ints alike); ``codes`` is :func:`token_codes` (1: no tokens, code 0)."""
    move_send = action // codes
    return move_send // 2, move_send % 2, action % codes


def joint_mask(move_send: np.ndarray, can_send: np.ndarray, codes: int) -> np.ndarray:
    """(..., 2(K+1) * codes) bool joint mask of the (..., 2(K+1)) move x send mask: every code of
    a legal move x send while ``can_send`` (...,) holds, else code 0 only (the tokens of a message
    that cannot go out are moot: one legal code keeps them out of a sampler's log-probability)."""
    full = np.repeat(move_send[..., None], codes, axis=-1)
    full[..., 1:] &= np.asarray(can_send, dtype=bool)[..., None, None]
    return full.reshape(*move_send.shape[:-1], -1)


def token_id_mask(can_send, vocab_size: int, message_tokens: int) -> np.ndarray:
    """(..., T*V) bool masks of a factored token action (``MultiDiscrete([V] * T)``), token after
    token: every id while ``can_send`` (...,) holds, else id 0 only (the factored form of
    :func:`joint_mask`'s code 0: the tokens of a message that cannot go out are moot)."""
    can_send = np.asarray(can_send, dtype=bool)
    ids = np.ones((*can_send.shape, message_tokens, vocab_size), dtype=bool)
    ids[..., 1:] = can_send[..., None, None]
    return ids.reshape(*can_send.shape, message_tokens * vocab_size)


def check_joint_size(num_moves: int, vocab_size: int, message_tokens: int) -> int:
    """The joint action count ``2 * num_moves * V**T``, refused above :data:`MAX_JOINT_ACTIONS`."""
    n = 2 * num_moves * vocab_size**message_tokens
    if n > MAX_JOINT_ACTIONS:
        raise ConfigError(
            f"vocab_size={vocab_size}, message_tokens={message_tokens}: the joint move x send x token "
            f"action would have {n} values (> {MAX_JOINT_ACTIONS}); use fewer tokens or ids, or the "
            "Gymnasium/SB3 adapter, whose MultiDiscrete action grows with T*V only"
        )
    return n


def count_illegal(infos: Mapping[str, Mapping]) -> int:
    """Moves into padded slots plus sends with no budget left, in one step's per-agent infos."""
    return sum(int(bool(i.get("illegal_move"))) + int(bool(i.get("send_blocked"))) for i in infos.values())


class FlatDiscreteParallelEnv(ParallelEnv):
    """A PettingZoo ParallelEnv over :class:`CoopVLNParallelEnv` with flat actions and observations.

    The wrapped env must have ``message_source="observation"`` or ``"token"`` (no continuous
    message in the action; tokens join the one Discrete action, see the module docstring). Infos
    are the wrapped env's, unchanged, so ``illegal_move`` and ``send_blocked`` still count what a
    policy got wrong.
    """

    def __init__(self, env: CoopVLNParallelEnv):
        core = env.core
        if "message" in core.action_checker.fields and core.vocab_size is None:
            raise ConfigError(
                'the flat-discrete wrapper needs message_source="observation" or "token": a continuous '
                "message cannot be part of one Discrete action"
            )
        self.env = env
        self.possible_agents = list(env.possible_agents)
        self.agents: list[str] = []
        self.metadata = dict(env.metadata, name="coopvln_flat_v0")
        self.render_mode = env.render_mode
        self.num_moves = core.max_candidates + 1
        flat, self._layout = flatten_space(core.single_observation_space)
        self.vocab_size, self.message_tokens = core.vocab_size, core.msg_dim
        self.codes = token_codes(self.vocab_size, self.message_tokens)
        if self.vocab_size is None:
            n = 2 * self.num_moves
        else:
            n = check_joint_size(self.num_moves, self.vocab_size, self.message_tokens)
            self._radix = token_radix(self.vocab_size, self.message_tokens)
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
            if self.codes > 1:  # token combinations of each legal move x send (see joint_mask)
                mask = joint_mask(mask.astype(bool), o["send_mask"][1], self.codes).view(np.int8)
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
            move, send, code = split_joint_action(a_int, self.codes)
            nested[a] = {"move": move, "send": send}
            if self.vocab_size is not None:
                nested[a]["message"] = code // self._radix % self.vocab_size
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

    ``message_source`` defaults to ``"observation"`` here (``"token"`` adds the tokens to the one
    Discrete action); pass ``absorbing=True`` for trainers that need a fixed set of agents
    (SuperSuit, SB3, BenchMARL, TorchRL).
    """
    options.setdefault("message_source", "observation")
    return FlatDiscreteParallelEnv(CoopVLNParallelEnv(**options))
