"""The vectorized core on a torch device: VectorCoopVLN's dynamics with state and observations in tensors.

Import this module only when you want it (``from coopvln_env.core.torch_core import
TorchVectorCoopVLN``): it imports torch, and nothing in ``coopvln_env`` imports it at import time
(``bench env --device`` does inside a function, on request), so ``import coopvln_env`` stays
torch-free (``lint-imports`` and ``tests/test_torch_core.py`` check both).

:class:`TorchVectorCoopVLN` *is* a :class:`~coopvln_env.core.VectorCoopVLN`, and steps by the
same code: the same constructor builds the same graph and episode tables, step tables
(:class:`~coopvln_env.core.tables.StepTables`), spaces, action checker and episode generator with
the numpy builders; the step tables are then moved to ``device`` once, and ``reset``/``step`` run
the numpy core's ``_start``, ``_advance``, ``_may_talk``, ``_partner_rows``, ``_deliver_tokens``
(``message_source="token"``), ``_observe`` and ``_infos`` over :class:`TorchArrays` (its ``xp``)
instead of numpy's (core/xp.py), with the same :class:`~coopvln_env.oracle.Oracle`. What this
module overrides is what must differ on a device: the action check (below), message delivery
(:meth:`TorchVectorCoopVLN._deliver`), when the number of finished envs is read, and no reused
observation buffers. Observations, rewards, terminations and infos come back as tensors on
``device`` with the numpy core's keys, shapes and dtypes; actions go in as tensors (on ``device``
to avoid a copy). ``tests/test_torch_core.py``
proves it equal to the numpy core step for step on the CPU.

What still crosses to the host, and why:

* one scalar per ``step``: whether the action is valid (move and send in range, a finite
  message); on a bad action the fields are copied to the host and the numpy checker raises the
  very error the numpy core raises. ``illegal_move="raise"`` adds one more scalar.
* the episode draws: episodes are drawn on the host by the core's own numpy generator, exactly
  as the numpy core draws them (same seed, same episodes), and E ints are copied to the device
  at ``reset``. With ``autoreset=True`` the number of envs a step finished rides along with the
  next step's validity read (the same transfer), so that step can draw that many, and those
  episode indices go to the device. The trainer runs with ``autoreset=False`` and
  ``reset(options={"episode_indices": ...})``.

Returned tensors are never written in place by the core (every step builds new ones), so an
observation or info stays valid after later steps. Tensors cannot be made read-only, so the
infos that are the core's state (``InfoField.state`` in vector_env.py: ``viewpoint``,
``active``, ...) are handed out as copies: writing one does not move an agent. Observations are
not copied: treat them as read-only (``message``, ``message_from`` and, with
``addressing="direct"``, ``messages`` are the core's inbox).
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable, Mapping

import numpy as np
import torch
from torch import Tensor

from coopvln_env.core.actions import require_fields
from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.errors import ConfigError
from coopvln_env.worlds import World

SUPPORTED_OPTIONS = frozenset(
    {
        "split",
        "num_agents",
        "budget",
        "max_steps",
        "max_candidates",
        "msg_dim",
        "message_source",
        "obs_mode",
        "include_panorama",
        "angle_feat_size",
        "instruction_len",
        "rewards",
        "illegal_move",
        "absorbing",  # ParallelEnv only; the core ignores it
        "autoreset",
        "episode_order",
        "feature_dtype",
        "instruction_access",
        "finished_can_send",
        "partner_heading",  # only the episode tables, built by the numpy constructor
        "talk_rounds",
        "addressing",
        "vocab_size",  # message_source="token"
        "message_tokens",
    }
)
"""EnvConfig fields whose every value this core implements. An option added to EnvConfig later is
refused (at a non-default value) until it is implemented here and covered by the equality tests."""


def check_supported(config: EnvConfig) -> None:
    """Refuse EnvConfig options the torch core does not implement (at values other than the default)."""
    default = EnvConfig()
    unsupported = [
        f"{f.name}={getattr(config, f.name)!r}"
        for f in dataclasses.fields(EnvConfig)
        if f.name not in SUPPORTED_OPTIONS and getattr(config, f.name) != getattr(default, f.name)
    ]
    if unsupported:
        raise ConfigError(
            f"TorchVectorCoopVLN does not implement EnvConfig option(s) {', '.join(unsupported)}; "
            "use VectorCoopVLN (the numpy core) for them"
        )


def to_device(a: np.ndarray, device: torch.device) -> Tensor:
    """A numpy table as a tensor on ``device``: on the CPU the same memory (the core never writes
    its tables), elsewhere one copy. The read-only flag of shared tables is moot for that reason."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        t = torch.as_tensor(np.ascontiguousarray(a))
    return t.to(device)


def to_host(t: object) -> object:
    """A tensor as a numpy array (for the numpy checker's error path); anything else unchanged."""
    if not isinstance(t, Tensor):
        return t
    t = t.detach()
    if t.dtype == torch.bfloat16:  # numpy has no bfloat16
        t = t.float()
    return t.cpu().numpy()


def _take(table: Tensor, index: Tensor) -> Tensor:
    """``table[index]`` along the first axis, as ``index_select`` (on the CPU several times faster
    than advanced indexing; the same kernel family on CUDA)."""
    flat = table.index_select(0, index.reshape(-1))
    return flat.reshape(index.shape + table.shape[1:])


_INTEGER_DTYPES = frozenset({torch.bool, torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64})


class TorchArrays:
    """The step's array operations in torch on ``device`` (see :mod:`coopvln_env.core.xp` for the
    contract; :class:`~coopvln_env.core.xp.NumpyArrays` is the numpy twin, operation for operation).

    Built here because this is the one module of the package that imports torch.
    """

    name = "torch"
    bool = torch.bool
    int8 = torch.int8
    int64 = torch.int64
    float32 = torch.float32
    float64 = torch.float64

    def __init__(self, device: torch.device) -> None:
        self.device = device

    # --------------------------------------------------------- array API operations
    def upload(self, table: np.ndarray) -> Tensor:
        return to_device(np.asarray(table), self.device)

    def asarray(self, a: object, dtype: torch.dtype) -> Tensor:
        return torch.as_tensor(a, dtype=dtype, device=self.device)

    def zeros(self, shape: int | tuple[int, ...], dtype: torch.dtype) -> Tensor:
        return torch.zeros(shape, dtype=dtype, device=self.device)

    def ones(self, shape: int | tuple[int, ...], dtype: torch.dtype) -> Tensor:
        return torch.ones(shape, dtype=dtype, device=self.device)

    def arange(self, n: int) -> Tensor:
        return torch.arange(n, device=self.device)

    take = staticmethod(_take)

    @staticmethod
    def where(cond: Tensor, a: object, b: object) -> Tensor:
        return torch.where(cond, a, b)  # type: ignore[arg-type]  # a Python int is accepted

    @staticmethod
    def repeat(a: Tensor, n: int) -> Tensor:
        return a.repeat_interleave(n)

    @staticmethod
    def any(a: Tensor, axis: int) -> Tensor:
        return a.any(dim=axis)

    @staticmethod
    def minimum(a: Tensor, high: int) -> Tensor:
        return torch.clamp(a, max=high)

    @staticmethod
    def astype(a: Tensor, dtype: torch.dtype) -> Tensor:
        return a.to(dtype)

    @staticmethod
    def scaled(mask: Tensor, factor: float) -> Tensor:
        return mask.to(torch.float64) * factor  # torch would make ``factor * mask`` float32

    @staticmethod
    def copy(a: Tensor) -> Tensor:
        return a.clone()

    @staticmethod
    def put(a: Tensor, index: Tensor, values: object) -> Tensor:
        return a.index_put((index,), torch.as_tensor(values, dtype=a.dtype, device=a.device))

    @staticmethod
    def as_index(mask: Tensor) -> Tensor:
        return mask.long()  # index_select takes int64 (or int32) indices only

    @staticmethod
    def tile_last(a: Tensor, reps: int) -> Tensor:
        return a if reps == 1 else a.repeat(*(1,) * (a.ndim - 1), reps)

    to_host = staticmethod(to_host)

    # ------------------------------------------- where a host and a device library differ
    @staticmethod
    def is_any(mask: Tensor) -> bool:
        return bool(mask.any())  # a sync: used on error paths only

    @staticmethod
    def if_any(mask: Tensor, then: Callable[[], Tensor], otherwise: Tensor) -> Tensor:
        return torch.where(mask.any(), then(), otherwise)  # both computed, no host read

    @staticmethod
    def first_true(mask: Tensor, count: int) -> Tensor:
        # The True entries in ascending order without a sync (their count is known on the host).
        return torch.argsort((~mask).to(torch.int32), stable=True)[:count]

    @staticmethod
    def mask_rows(a: Tensor, keep: Tensor, row: Tensor) -> Tensor:
        return torch.where(keep[:, None], a, row)

    @staticmethod
    def frozen(a: Tensor) -> Tensor:
        return a  # tensors have no read-only flag; the core never writes the ones it shares

    @staticmethod
    def hand_out(a: Tensor, shape: tuple[int, ...], state: bool) -> Tensor:
        """A copy of the core's state (tensors cannot be read-only); a step's own values as they are."""
        view = a.reshape(shape)
        return view.clone() if state else view


class TorchVectorCoopVLN(VectorCoopVLN):
    """:class:`~coopvln_env.core.VectorCoopVLN` stepped in torch on ``device`` (see the module docstring).

    Args:
        world, num_envs, config, seed: as for VectorCoopVLN.
        device: the torch device of the state, the tables and every returned tensor.
    """

    def __init__(
        self,
        world: World,
        num_envs: int = 1,
        config: EnvConfig | None = None,
        seed: int | None = None,
        device: str | torch.device = "cpu",
    ):
        cfg = config or EnvConfig()
        check_supported(cfg)
        self.device = torch.device(device)
        self.xp = TorchArrays(self.device)  # type: ignore[assignment]  # the step runs over it
        self._device_table: Tensor | None = None
        self._pending_resets: Tensor | None = None  # (device) count of envs that finished, not yet read
        super().__init__(world, num_envs, cfg, seed)

    @property
    def device_feature_table(self) -> Tensor:
        """:attr:`feature_table` on the device (the same memory on the CPU), for feature observations."""
        if self._device_table is None:
            self._device_table = to_device(self.feature_table, self.device)
        return self._device_table

    # ----------------------------------------------- what must differ on a device
    @property
    def _step_features(self) -> Tensor:
        return self.device_feature_table

    def _candidate_block(self) -> None:
        """None: the numpy core's (G, K, D) candidate blocks would be a second copy of the features
        on the device, and there a gather of K rows is as fast."""
        return None

    def _make_obs_buffers(self) -> dict:
        """None: every observation is a fresh tensor, so that a handed-out one stays valid after
        later steps (the numpy core reuses its arrays because fresh host pages are the cost there;
        a device allocator hands back cached blocks)."""
        return {}

    def _start(self, envs, episode_idx) -> None:
        """As VectorCoopVLN._start; also forgets a count of finished envs not yet read (now moot)."""
        super()._start(envs, episode_idx)
        self._pending_resets = None

    def reset(self, seed: int | None = None, options: Mapping | None = None):
        """As VectorCoopVLN.reset (same draws for the same seed); ``episode_indices`` may be a tensor."""
        if isinstance(options, Mapping) and isinstance(options.get("episode_indices"), Tensor):
            options = {**options, "episode_indices": to_host(options["episode_indices"])}
        return super().reset(seed=seed, options=options)

    # ------------------------------------------------------------------- step
    def step(self, actions: Mapping):
        """Advance every env one step; ``(obs, rewards, terminated, truncated, infos)`` as tensors.

        ``actions`` is ``{"move": (E, N), "send": (E, N)[, "message": (E, N, M)][, "to": (E, N, N)]}``:
        tensors (moved to the device if elsewhere) or anything the numpy core takes. Every rule and
        error message is the numpy core's (:class:`~coopvln_env.core.actions.ActionChecker`).
        """
        return self._advance(*self._check(actions))

    def _check(self, actions: object) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None]:
        """Validated flat (B,) int64 move and send, (E, N, M) float32 message ((E, N, T) int64
        token ids with tokens; or None) and (E, N, N) bool recipients (or None), on the device.

        Shapes and dtypes are host metadata; the values are tested on the device and read back as
        one scalar. Whatever fails (and anything not a tensor) goes to the numpy checker, which
        raises the numpy core's error or returns the arrays.
        """
        checker = self.action_checker
        actions = require_fields(actions, checker.fields, "the batched action")
        with_msg, with_to = "message" in checker.fields, "to" in checker.fields
        values = [actions["move"], actions["send"]] + ([actions["message"]] if with_msg else [])
        recipients = actions["to"] if with_to else None
        if all(isinstance(v, Tensor) for v in values) and (
            recipients is None or isinstance(recipients, Tensor)
        ):
            checked = self._check_tensors(values, recipients)
            if checked is not None:
                return checked
        move, send, msg, to = checker.check({name: to_host(v) for name, v in actions.items()})
        dev = self.device
        return (
            torch.as_tensor(move, device=dev),
            torch.as_tensor(send, device=dev),
            None if msg is None else torch.as_tensor(msg, device=dev),
            None if to is None else torch.as_tensor(to, device=dev),
        )

    def _check_tensors(
        self, values: list[Tensor], recipients: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None] | None:
        """The tensor fast path of :meth:`_check`; None when the numpy checker must decide."""
        e, n = self.num_envs, self.num_agents
        dev = self.device
        bad = torch.zeros((), dtype=torch.bool, device=dev)
        out: list[Tensor] = []
        fields = [(values[0], self.max_candidates, (e, n)), (values[1], 1, (e, n))]
        if recipients is not None:
            fields.append((recipients, 1, (e, n, n)))
        tokens = len(values) == 3 and self.vocab_size is not None
        if tokens:  # token ids: an integer field like the others (bools go to the numpy checker)
            if values[2].dtype == torch.bool:
                return None
            fields.append((values[2], self.vocab_size - 1, (e, n, self.msg_dim)))
        for value, high, shape in fields:
            if tuple(value.shape) != shape:
                return None
            a = value.to(dev).reshape(-1)
            if a.dtype in _INTEGER_DTYPES:
                a = a.long()
            elif a.is_floating_point():
                bad = bad | ~(torch.isfinite(a) & (a == torch.round(a))).all()
                a = torch.nan_to_num(a).long()
            else:
                return None
            bad = bad | ((a < 0) | (a > high)).any()
            out.append(a)
        to = None if recipients is None else out[2].reshape(e, n, n).bool()
        msg = out[-1].reshape(e, n, self.msg_dim) if tokens else None
        if len(values) == 3 and not tokens:
            value = values[2]
            if tuple(value.shape) != (e, n, self.msg_dim) or value.dtype == torch.bool or value.is_complex():
                return None
            msg = value.to(device=dev, dtype=torch.float32)  # the payload is float32: larger values are inf
            # One reduction: the sum is finite unless an entry is NaN or inf (or the sum overflows,
            # when the numpy checker decides exactly).
            bad = bad | ~torch.isfinite(msg.sum())
        if self._pending_resets is None:
            if bool(bad):  # the one read back per step
                return None
        else:  # ... which also brings the number of envs the last step finished
            bad_flag, count = torch.stack([bad.long(), self._pending_resets]).tolist()
            self._resolve_resets(count)
            if bad_flag:
                return None
        return out[0], out[1], msg, to

    def _resolve_resets(self, count: int | None = None) -> None:
        """Learn on the host how many envs the last step finished (autoreset draws that many)."""
        if self._pending_resets is not None:
            self._reset_count = int(self._pending_resets) if count is None else count
            self._any_reset = self._reset_count > 0
            self._pending_resets = None

    def _count_resets(self) -> None:
        """Keep the count of finished envs on the device: it is read with the next step's action
        check (one transfer), not here, where it would stall the device every step."""
        self._pending_resets = self.needs_reset.sum()

    def _deliver(self, transmitted: Tensor, msg: Tensor, to: Tensor | None = None) -> None:
        """This step's transmissions into every receiver's inbox (the numpy core's rule; ``to``
        (E, sender, recipient) routes them under ``addressing="direct"``).

        Separate from the numpy core's: that one branches on whether anything was sent (a host read
        here) and averages with numpy's float32 matmul, whose rounding torch's does not reproduce.
        """
        n, lut = self.num_agents, self.lut
        if to is not None and n == 2:
            transmitted = transmitted & torch.stack([to[:, 0, 1], to[:, 1, 0]], dim=1)
        if n == 2:
            arrived = transmitted.flip(1)[:, :, None]  # receiver r hears sender 1 - r
            self.inbox_from = arrived.to(torch.int8)
            inbox, zero = torch.empty_like(msg), msg.new_zeros(())
            for r in (0, 1):  # one pass over the payload, no flipped copy of it
                s = 1 - r
                torch.where(transmitted[:, s, None], msg[:, s], zero, out=inbox[:, r])
            self.inbox = inbox
            return
        # Receivers average the messages that reached them (self excluded).
        heard = transmitted[:, None, :] & lut.partner_mask[None]  # (E, recv, send)
        if to is not None:
            heard = heard & to.transpose(1, 2)
        w = heard.to(torch.float32)
        index = lut.partner_index.expand(w.shape[0], n, n - 1)
        self.inbox_from = torch.gather(w, 2, index).to(torch.int8)
        weight = (w / torch.clamp(w.sum(dim=2, keepdim=True), min=1.0)).to(torch.float64)
        # The numpy core's float32 matmul sums the senders in order with fused multiply-adds
        # (OpenBLAS); torch's does not at every width. One fused step per sender, emulated exactly
        # enough in float64 (a float32 product is exact there), gives numpy's bits.
        payload = msg.to(torch.float64)
        inbox = torch.zeros(w.shape[:2] + msg.shape[2:], dtype=torch.float32, device=msg.device)
        for j in range(n):
            inbox = (inbox.to(torch.float64) + weight[:, :, j, None] * payload[:, None, j]).to(torch.float32)
        self.inbox = inbox

    def close(self) -> None:
        """Drop the device tables' references (the memory goes back to torch's allocator)."""
        self._device_table = None
