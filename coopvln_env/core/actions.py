"""The one validation of actions, shared by the vectorized core and the PettingZoo adapter.

The core checks batched ``(E, N)`` arrays; the adapter only packs per-agent dicts into that batch
(with :func:`require_fields` and :meth:`ActionChecker.stack`) and hands it to the core's public
``step``, so that every value rule and every error message lives here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from coopvln_env.config_fields import exact_int
from coopvln_env.errors import ActionError, ConfigError

SMALL_MESSAGE_BATCH = 1 << 14  # message entries below which an elementwise finiteness test is cheapest
_UINT64 = np.dtype(np.uint64)
_INT64 = np.dtype(np.int64)

Validated = tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]
"""Flat (B,) int64 move and send, the (E, N, M) float32 message (None without a message field;
with tokens, (E, N, T) int64 token ids) and the (E, N, N) bool recipient mask ``to`` (None
without one: broadcast)."""


def require_fields(action: object, fields: frozenset[str], subject: str) -> Mapping:
    """``action`` as a mapping with exactly ``fields``; ``subject`` names it in the error."""
    if type(action) is not dict and not isinstance(action, Mapping):
        raise ActionError(
            f"{subject} must be a dict with fields {sorted(fields)}, got {type(action).__name__}"
        )
    if action.keys() != fields:
        missing, extra = sorted(fields - set(action)), sorted(set(action) - fields)
        raise ActionError(f"{subject} needs fields {sorted(fields)}; missing {missing}, unexpected {extra}")
    return action


class ActionChecker:
    """Checks batched actions against the action space and names the first offending agent.

    Args:
        agents: agent ids, in agent order.
        num_envs: E; errors name the env too when E > 1.
        max_candidates: K; moves lie in [0, K], K being STOP.
        msg_dim: M, the width of the ``message`` field (T, the tokens per message, with tokens).
        with_message: whether the action space has a ``message`` field.
        with_recipients: whether the action space has a ``to`` field (``addressing="direct"``):
            one 0/1 flag per agent, the sender's own flag included (and ignored by the core).
        vocab_size: V for ``message_source="token"``: the ``message`` field then holds ``msg_dim``
            token ids in [0, V) (integers, or whole floats as for ``move``); None: a float vector.
    """

    def __init__(
        self,
        agents: Sequence[str],
        num_envs: int,
        max_candidates: int,
        msg_dim: int,
        with_message: bool,
        with_recipients: bool = False,
        vocab_size: int | None = None,
    ) -> None:
        self.agents = list(agents)
        self.vocab_size = vocab_size
        self.num_envs = num_envs
        self.max_candidates = max_candidates
        self.msg_dim = msg_dim
        fields = ["move", "send"] + ["message"] * with_message + ["to"] * with_recipients
        self.fields = frozenset(fields)
        self._item_shape = {"move": (), "send": (), "message": (msg_dim,), "to": (len(self.agents),)}
        self._shape = (num_envs, len(self.agents))  # of a batched move or send
        self._stacked = {k: (len(self.agents), *s) for k, s in self._item_shape.items()}

    def error(self, name: str, bad: np.ndarray, why: str) -> ActionError:
        """An ActionError about field ``name`` naming the first True entry of the (E, N) mask ``bad``."""
        env_i, agent_i = divmod(int(np.flatnonzero(bad.reshape(-1))[0]), len(self.agents))
        where = self.agents[agent_i] if self.num_envs == 1 else f"{self.agents[agent_i]} (env {env_i})"
        return ActionError(f"{where}: action field {name!r} {why}")

    def check(self, actions: object) -> Validated:
        """Validate a batched action dict
        ``{"move": (E, N), "send": (E, N)[, "message": (E, N, M)][, "to": (E, N, N)]}``
        (with tokens, ``"message": (E, N, T)`` ids)."""
        actions = require_fields(actions, self.fields, "the batched action")
        move = self._integers("move", actions["move"], self.max_candidates)
        send = self._integers("send", actions["send"], 1)
        msg = None
        if "message" in self.fields:
            value = actions["message"]
            msg = self._message(value) if self.vocab_size is None else self._tokens(value)
        to = self._recipients(actions["to"]) if "to" in self.fields else None
        return move, send, msg, to

    def _tokens(self, value: object) -> np.ndarray:
        """Token ids as (E, N, T) int64 in [0, V); an error names the agent and the first bad id."""
        shape = (self.num_envs, len(self.agents), self.msg_dim)
        a = np.asarray(value)
        if a.shape != shape:
            raise ActionError(f"action field 'message' must have shape {shape}, got {a.shape}")
        if a.dtype.kind not in "iuf":  # bools too: 0/1 to the other fields, a slip as a token id
            raise ActionError(f"action field 'message' must hold integer token ids, got dtype {a.dtype}")
        v = self.vocab_size
        if a.dtype.kind == "f":
            with np.errstate(invalid="ignore"):
                bad = ~(np.isfinite(a) & (a == np.round(a)) & (a >= 0) & (a < v))
        else:
            bad = (a < 0) | (a >= v)
        if np.count_nonzero(bad):
            first = a.reshape(-1)[np.flatnonzero(bad)[0]]
            raise self.error(
                "message",
                self._by_agent(bad),
                f"holds token id {first.item()!r}, not an integer in [0, {v}) (vocab_size={v})",
            )
        return a.astype(np.int64, copy=False)

    def _recipients(self, value: object) -> np.ndarray:
        """``to`` as (E, N, N) bool: sender, then recipient; 0/1 values (whole floats, bools) only."""
        n = len(self.agents)
        flat = self._integers("to", value, 1, (self.num_envs, n, n))
        return flat.reshape(self.num_envs, n, n).astype(bool)

    def _integers(
        self, name: str, value: object, high: int, shape: tuple[int, ...] | None = None
    ) -> np.ndarray:
        """``value`` as flat int64 in [0, ``high``], of ``shape`` (default (E, N)); errors name the
        first offending agent (for a wider field, the agent whose row holds the bad entry)."""
        shape = shape or self._shape
        a = np.asarray(value)
        if a.shape != shape:
            raise ActionError(f"action field {name!r} must have shape {shape}, got {a.shape}")
        if a.dtype.kind not in "iub":
            if a.dtype.kind != "f":
                raise ActionError(f"action field {name!r} must hold integers, got dtype {a.dtype}")
            whole = np.isfinite(a) & (a == np.round(a))
            if not whole.all():
                raise self.error(name, self._by_agent(~whole), f"must be an integer, got {a[~whole][0]!r}")
            a = a.astype(np.int64)
        a = a.ravel()  # a view when contiguous (cheaper than reshape(-1) for tiny batches)
        if a.dtype != _INT64:
            a = a.astype(np.int64)
        # One comparison catches both ends: negative values are huge as unsigned.
        outside = a.view(_UINT64) > high
        if np.count_nonzero(outside):
            raise self.error(name, self._by_agent(outside.reshape(shape)), f"is outside [0, {high}]")
        return a

    def _by_agent(self, bad: np.ndarray) -> np.ndarray:
        """An (E, N, ...) mask of bad entries as (E, N): whether each agent's value has one."""
        return bad.reshape(self.num_envs, len(self.agents), -1).any(axis=-1)

    def _message(self, value: object) -> np.ndarray:
        shape = (self.num_envs, len(self.agents), self.msg_dim)
        msg = np.asarray(value)
        if msg.shape != shape:
            raise ActionError(f"action field 'message' must have shape {shape}, got {msg.shape}")
        if msg.dtype.kind not in "fiu":
            raise ActionError(f"action field 'message' must be numeric, got dtype {msg.dtype}")
        msg = msg.astype(np.float32, copy=False)  # the payload is float32: larger values are inf
        flat = msg.reshape(-1)
        if flat.size < SMALL_MESSAGE_BATCH:
            # errstate below would cost more than this test (and counting beats .all() when small)
            finite = np.count_nonzero(np.isfinite(flat)) == flat.size
        else:
            # One streaming read: the sum of squares is finite unless an entry is NaN or inf (or so
            # large that the sum overflows, in which case the exact test decides).
            with np.errstate(over="ignore", invalid="ignore"):
                finite = bool(np.isfinite(np.dot(flat, flat)))
        if not finite:
            bad = ~np.isfinite(msg).all(axis=-1)
            if bad.any():
                raise self.error("message", bad, "holds NaN or inf")
        return msg

    def stack(self, name: str, values: Sequence[object]) -> np.ndarray:
        """One field of every agent (E = 1, in agent order) as a (1, N, ...) array for :meth:`check`.

        Only shapes are checked here (what stacking needs), naming the agent; values are left to
        :meth:`check`, so that the batched and the per-agent path share one set of rules.
        """
        try:
            batch = np.asarray(values)
        except ValueError:  # ragged: some agent's value has another shape
            batch = None
        expected = self._stacked[name]
        if len(values) != expected[0]:
            expected = (len(values), *self._item_shape[name])
        if batch is None or batch.shape != expected:
            batch = np.stack([self._agent_value(name, agent, v) for agent, v in zip(self.agents, values)])
        return batch[None]

    def _agent_value(self, name: str, agent: str, value: object) -> np.ndarray:
        item = self._item_shape[name]
        a = np.asarray(value)
        if a.shape == item or (item == () and a.shape == (1,)):
            return a.reshape(item)
        if item == ():
            raise ActionError(f"{agent}: action field {name!r} must be a scalar, got shape {a.shape}")
        raise ActionError(f"{agent}: action field {name!r} must have shape {item}, got {a.shape}")


# ----------------------------------------------------------------------------- reset arguments
# The other thing callers hand the env: checked here too, so that the core and the adapter
# refuse (and accept) the same seeds and options.


def check_seed(seed: object) -> int | None:
    """A reset or constructor seed as a Python int (numpy integers accepted; bools refused)."""
    if seed is None:
        return None
    return exact_int(seed, "seed", low=0)


def check_options(options: object) -> dict:
    """Reset ``options`` as a fresh dict; None is no options, anything but a mapping is refused."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ConfigError(f"reset options must be a dict, got {type(options).__name__}")
    return dict(options)


def check_episode_indices(value: object, num_envs: int, num_episodes: int, split: str) -> np.ndarray:
    """``episode_indices`` as (E,) int64: integers (no floats, bools, strings) in [0, num_episodes)."""
    idx = np.asarray(value) if not isinstance(value, (str, bytes)) else np.asarray(None)
    if idx.dtype.kind not in "iu":
        raise ConfigError(f"episode indices must be integers, got {value!r}")
    idx = idx.astype(np.int64).reshape(-1)
    if idx.shape != (num_envs,):
        raise ConfigError(f"episode_indices must hold {num_envs} indices, got shape {idx.shape}")
    if idx.min() < 0 or idx.max() >= num_episodes:
        raise ConfigError(
            f"episode_indices must lie in [0, {num_episodes}) for split {split!r}, got {value!r}"
        )
    return idx
