"""The vectorized core on a torch device: VectorCoopVLN's dynamics with state and observations in tensors.

Import this module only when you want it (``from coopvln_env.core.torch_core import
TorchVectorCoopVLN``): it is the one module of ``coopvln_env`` that imports torch, and nothing
in the package imports it, so ``import coopvln_env`` stays torch-free (``lint-imports`` checks
both).

:class:`TorchVectorCoopVLN` *is* a :class:`~coopvln_env.core.VectorCoopVLN`: the same
constructor builds the same graph and episode tables, spaces, action checker and episode
generator with the numpy builders; those tables are then moved to ``device`` once, and
``reset``/``step`` run in torch there. Observations, rewards, terminations and infos come back
as tensors on ``device`` with the numpy core's keys, shapes and dtypes; actions go in as tensors
(on ``device`` to avoid a copy). ``tests/test_torch_core.py`` proves it equal to the numpy core
step for step on the CPU.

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
observation or info stays valid after later steps; treat them as read-only (several infos are
the core's state: writing ``infos["viewpoint"]`` would move agents).
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor

from coopvln_env.core.actions import require_fields
from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.errors import ConfigError
from coopvln_env.graph.geometry import NUM_HEADINGS, NUM_VIEWS
from coopvln_env.task import SUCCESS_RADIUS_M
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


class TorchOracle:
    """The oracle of a :class:`TorchVectorCoopVLN`: the numpy Oracle's answers, as tensors on the device."""

    def __init__(self, core: TorchVectorCoopVLN) -> None:
        self._core = core

    def teacher_moves(self) -> Tensor:
        """(E, N) int64: the candidate index of the next hop toward the goal; STOP (K) at the goal."""
        c = self._core
        move = _take(c._teacher, _take(c._row_base, c.node) + c.goal_local).long()
        return torch.where(c.active, move, c.STOP).reshape(c.num_envs, c.num_agents)

    def distance_to_goal(self) -> Tensor:
        """(E, N) float64 geodesic distance (metres) from each agent to the goal."""
        c = self._core
        return c.dist.reshape(c.num_envs, c.num_agents).clone()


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
        self._device_table: Tensor | None = None
        super().__init__(world, num_envs, cfg, seed)  # its _alloc_state is ours: state on the device
        self.oracle = TorchOracle(self)

    @property
    def device_feature_table(self) -> Tensor:
        """:attr:`feature_table` on the device (the same memory on the CPU), for feature observations."""
        if self._device_table is None:
            self._device_table = to_device(self.feature_table, self.device)
        return self._device_table

    # ------------------------------------------------------------------ state
    def _alloc_state(self) -> None:
        """The numpy tables the step gathers from, moved to the device once, and the state there."""
        e, n, k, dev = self.num_envs, self.num_agents, self.max_candidates, self.device
        b = e * n
        t, ep = self.tables, self.episode_tables

        def put(a) -> Tensor:
            return to_device(np.asarray(a), dev)

        self._nbr = put(t.neighbors.reshape(-1))
        self._pid = put(t.point_ids.reshape(-1))
        self._degree = put(t.degree)
        self._move_mask = put(t.move_mask)
        self._cand_angles = put(t.cand_angles)
        self._pano_angles = put(t.pano_angles)
        self._feature_row_t = put(self._feature_row)
        self._local = put(t.local)
        self._row_base = put(t.row_base)
        self._distances = put(t.distances)
        self._teacher = put(t.teacher_move)
        self._cand_rows = put(
            np.where(t.move_mask[:, :k] == 1, self._feature_row[:, None] + t.point_ids, self.pad_row)
        )
        self._start_node = put(ep.start_node)
        self._start_view = put(ep.start_view)
        self._goal = put(ep.goal)
        if self._agent_instructions is None:
            self._tokens, self._token_mask = put(ep.tokens), put(ep.token_mask)
        else:
            self._tokens, self._token_mask = (put(a) for a in self._agent_instructions)
        budget = max(self._budget, 0)
        if self._budget > 0:
            left = ((budget - np.arange(budget + 1)) / budget).astype(np.float32)[:, None]
        else:
            left = np.full((1, 1), 1.0 if self._budget < 0 else 0.0, dtype=np.float32)
        self._budget_left = put(left)
        self._step_fraction = put(
            (np.arange(self.config.max_steps + 1) / self.config.max_steps).astype(np.float32)[:, None]
        )
        self._send_rows = put(np.array([[1, 0], [1, 1]], dtype=np.int8))  # indexed by "may send now"
        inactive = np.zeros(k + 1, dtype=np.int8)
        inactive[k] = 1
        self._inactive_mask = put(inactive)
        self._partner_mask = put(~np.eye(n, dtype=bool))
        self._partner_index = put(
            np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64).reshape(n, n - 1)
        )
        self._agent_offsets = torch.arange(n, device=dev)
        self._agent_of_slot = self._agent_offsets.repeat(e)
        self._view_offsets = torch.arange(NUM_VIEWS, device=dev)
        self._zero_rows = torch.zeros(b, dtype=torch.int64, device=dev)
        r = self.config.rewards
        self._r_success = torch.tensor(r.success, dtype=torch.float64, device=dev)
        self._r_failure = torch.tensor(r.failure, dtype=torch.float64, device=dev)

        def zeros(size, dtype) -> Tensor:
            return torch.zeros(size, dtype=dtype, device=dev)

        self.node, self.view = zeros(b, torch.int64), zeros(b, torch.int64)
        self.active, self.success = zeros(b, torch.bool), zeros(b, torch.bool)
        self.used, self.steps = zeros(b, torch.int64), zeros(b, torch.int64)
        self.goal, self.goal_local = zeros(b, torch.int64), zeros(b, torch.int64)
        self.dist = zeros(b, torch.float64)
        self.episode_index = zeros(e, torch.int64)
        self.agent_episode = zeros(b, torch.int64)
        self.needs_reset = zeros(e, torch.bool)
        self._any_reset = False
        self._reset_count = 0
        self._pending_resets: Tensor | None = None  # (device) count of envs that finished, not yet read
        self._false = zeros(b, torch.bool)
        self._silent_inbox = zeros((e, n, self.msg_dim), torch.float32)
        self._silent_from = zeros((e, n, max(n - 1, 0)), torch.int8)
        self.inbox, self.inbox_from = self._silent_inbox, self._silent_from

    def _start(self, envs, episode_idx) -> None:
        """Place the agents of ``envs`` at the starts of ``episode_idx`` (both (count,), host or device)."""
        n, dev = self.num_agents, self.device
        envs = torch.as_tensor(envs, dtype=torch.int64, device=dev)
        idx = torch.as_tensor(episode_idx, dtype=torch.int64, device=dev)
        ag = (envs[:, None] * n + self._agent_offsets).reshape(-1)
        true, false, zero = (torch.tensor(v, device=dev) for v in (True, False, 0))
        self.episode_index = self.episode_index.index_put((envs,), idx)
        self.node = self.node.index_put((ag,), _take(self._start_node, idx).reshape(-1))
        self.view = self.view.index_put((ag,), _take(self._start_view, idx).reshape(-1))
        self.goal = self.goal.index_put((ag,), _take(self._goal, idx).repeat_interleave(n))
        self.active = self.active.index_put((ag,), true)
        self.success = self.success.index_put((ag,), false)
        self.used = self.used.index_put((ag,), zero)
        self.steps = self.steps.index_put((ag,), zero)
        self.goal_local = _take(self._local, self.goal)
        self.dist = self.dist.index_put(
            (ag,),
            _take(self._distances, _take(self._row_base, _take(self.node, ag)) + _take(self.goal_local, ag)),
        )
        self.agent_episode = self.episode_index.repeat_interleave(n)
        self.needs_reset = self.needs_reset.index_put((envs,), false)
        # Every env that needed a reset is started here (reset starts all, a step all resetting ones).
        self._any_reset, self._reset_count, self._pending_resets = False, 0, None

    def reset(self, seed: int | None = None, options: Mapping | None = None):
        """As VectorCoopVLN.reset (same draws for the same seed); ``episode_indices`` may be a tensor."""
        if isinstance(options, Mapping) and isinstance(options.get("episode_indices"), Tensor):
            options = {**options, "episode_indices": to_host(options["episode_indices"])}
        return super().reset(seed=seed, options=options)

    # ------------------------------------------------------------------- step
    def step(self, actions: Mapping):
        """Advance every env one step; ``(obs, rewards, terminated, truncated, infos)`` as tensors.

        ``actions`` is ``{"move": (E, N), "send": (E, N)[, "message": (E, N, M)]}``: tensors (moved
        to the device if elsewhere) or anything the numpy core takes. Every rule and error message is
        the numpy core's (:class:`~coopvln_env.core.actions.ActionChecker`).
        """
        return self._advance(*self._check(actions))

    def _check(self, actions: object) -> tuple[Tensor, Tensor, Tensor | None]:
        """Validated flat (B,) int64 move and send and (E, N, M) float32 message (or None), on the device.

        Shapes and dtypes are host metadata; the values are tested on the device and read back as
        one scalar. Whatever fails (and anything not a tensor) goes to the numpy checker, which
        raises the numpy core's error or returns the arrays.
        """
        checker = self.action_checker
        actions = require_fields(actions, checker.fields, "the batched action")
        with_msg = "message" in checker.fields
        values = [actions["move"], actions["send"]] + ([actions["message"]] if with_msg else [])
        if all(isinstance(v, Tensor) for v in values):
            checked = self._check_tensors(values)
            if checked is not None:
                return checked
        move, send, msg = checker.check({name: to_host(v) for name, v in actions.items()})
        dev = self.device
        return (
            torch.as_tensor(move, device=dev),
            torch.as_tensor(send, device=dev),
            None if msg is None else torch.as_tensor(msg, device=dev),
        )

    def _check_tensors(self, values: list[Tensor]) -> tuple[Tensor, Tensor, Tensor | None] | None:
        """The tensor fast path of :meth:`_check`; None when the numpy checker must decide."""
        shape = (self.num_envs, self.num_agents)
        dev = self.device
        bad = torch.zeros((), dtype=torch.bool, device=dev)
        out: list[Tensor] = []
        for value, high in zip(values[:2], (self.max_candidates, 1)):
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
        msg = None
        if len(values) == 3:
            value = values[2]
            if (
                tuple(value.shape) != (*shape, self.msg_dim)
                or value.dtype == torch.bool
                or value.is_complex()
            ):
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
        return out[0], out[1], msg

    def _resolve_resets(self, count: int | None = None) -> None:
        """Learn on the host how many envs the last step finished (autoreset draws that many)."""
        if self._pending_resets is not None:
            self._reset_count = int(self._pending_resets) if count is None else count
            self._any_reset = self._reset_count > 0
            self._pending_resets = None

    def _advance(self, move: Tensor, send: Tensor, msg: Tensor | None):
        """``step`` after validation, in torch: the numpy core's ``_advance`` line for line."""
        cfg, k, n, e = self.config, self.max_candidates, self.num_agents, self.num_envs
        self._resolve_resets()  # already done by the tensor check; a host action reads it here
        resetting = self.needs_reset
        active = self.active
        if self._any_reset:
            active = active & ~resetting.repeat_interleave(n)  # agents of an env being reset do not act
        node = self.node
        is_stop = (move == k) & active
        going = active & ~is_stop
        is_move = (move < _take(self._degree, node)) & going
        illegal = going ^ is_move
        if cfg.illegal_move == "raise" and bool(illegal.any()):
            raise self.action_checker.error("move", to_host(illegal), "is masked (a padded candidate slot)")
        # Communication: what an agent sends describes its state before it moves.
        wants = (send == 1) & self._may_talk(active)
        transmitted = wants if self._budget < 0 else wants & (self.used < self._budget)
        self.used = self.used + transmitted
        if cfg.message_source == "observation":
            rows = _take(self._feature_row_t, node) + self.view
            msg = _take(self.device_feature_table, rows).to(torch.float32).reshape(e, n, -1)
        if n > 1:
            self._deliver(transmitted.reshape(e, n), msg)
        # Moves.
        flat = node * k + torch.clamp(move, max=k - 1)
        self.node = new_node = torch.where(is_move, _take(self._nbr, flat), node)
        self.view = torch.where(is_move, _take(self._pid, flat), self.view)
        self.steps = steps = self.steps + active
        new_dist = _take(self._distances, _take(self._row_base, new_node) + self.goal_local)
        success = is_stop & (new_dist < SUCCESS_RADIUS_M)
        r = cfg.rewards
        rewards = (self.dist - new_dist) * (active.to(torch.float64) * r.progress)
        # The numpy core adds the terminal terms only when someone stopped: the same, without a sync.
        terminal = torch.where(success, self._r_success, self._r_failure) * is_stop
        rewards = torch.where(is_stop.any(), rewards + terminal, rewards)
        self.success = self.success | success
        if r.message_cost:
            rewards = rewards - transmitted.to(torch.float64) * r.message_cost
        self.dist = new_dist
        timed_out = (steps >= cfg.max_steps) & going
        self.active = going ^ timed_out
        if self._any_reset:
            # The resetting envs in ascending order, without a sync (their count is known here).
            order = torch.argsort((~resetting).to(torch.int32), stable=True)
            self._start(order[: self._reset_count], self._draw_episodes(self._reset_count))
        if cfg.autoreset:
            self.needs_reset = ~self.active.reshape(e, n).any(dim=1)
            self._pending_resets = self.needs_reset.sum()  # read with the next step's action check
        shape = (e, n)
        obs = self._observe()
        infos = self._infos(transmitted, wants & ~transmitted, illegal, resetting)
        return (
            obs,
            rewards.to(torch.float32).reshape(shape),
            is_stop.reshape(shape),
            timed_out.reshape(shape),
            infos,
        )

    def _deliver(self, transmitted: Tensor, msg: Tensor) -> None:
        """This step's transmissions into every receiver's inbox (the numpy core's rule)."""
        n = self.num_agents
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
        w = (transmitted[:, None, :] & self._partner_mask[None]).to(torch.float32)  # (E, recv, send)
        index = self._partner_index.expand(w.shape[0], n, n - 1)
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

    def _may_talk(self, active: Tensor) -> Tensor:
        """(B,) agents allowed to transmit (see VectorCoopVLN._may_talk)."""
        if not self.config.finished_can_send:
            return active
        n = self.num_agents
        return active.reshape(self.num_envs, n).any(dim=1).repeat_interleave(n)

    # ------------------------------------------------------------ observation
    def _observe(self) -> dict[str, Tensor]:
        cfg, k = self.config, self.max_candidates
        e, n = self.num_envs, self.num_agents
        node, view, active = self.node, self.view, self.active
        base = _take(self._feature_row_t, node)
        heading_bin = view % NUM_HEADINGS
        obs: dict[str, Tensor] = {}
        if cfg.obs_mode == "features":
            table = self.device_feature_table
            obs["view"] = _take(table, base + view).reshape(e, n, -1)
            obs["candidates"] = _take(table, _take(self._cand_rows, node)).reshape(e, n, k, -1)
        else:
            obs["view_row"] = (base + view).reshape(e, n, 1)
            obs["candidate_rows"] = _take(self._cand_rows, node).reshape(e, n, k)
        obs["candidate_angles"] = self._tiled(_take(self._cand_angles, node * NUM_HEADINGS + heading_bin))
        mm = torch.where(active[:, None], _take(self._move_mask, node), self._inactive_mask)
        obs["move_mask"] = mm.reshape(e, n, k + 1)  # a finished agent can only STOP (a no-op)
        talk = self._may_talk(active)
        can_send = talk if self._budget < 0 else talk & (self.used < self._budget)
        obs["send_mask"] = _take(self._send_rows, can_send.long()).reshape(e, n, 2)
        rows = (
            self.agent_episode
            if self._agent_instructions is None
            else self.agent_episode * n + self._agent_of_slot
        )
        obs["instruction"] = _take(self._tokens, rows).reshape(e, n, -1)
        obs["instruction_mask"] = _take(self._token_mask, rows).reshape(e, n, -1)
        obs["message"] = self.inbox
        obs["message_from"] = self.inbox_from
        used = self.used if self._budget > 0 else self._zero_rows
        obs["budget_left"] = _take(self._budget_left, used).reshape(e, n, 1)
        obs["step_fraction"] = _take(self._step_fraction, self.steps).reshape(e, n, 1)
        if cfg.include_panorama:
            pano = base[:, None] + self._view_offsets
            if cfg.obs_mode == "features":
                obs["panorama"] = _take(self.device_feature_table, pano).reshape(e, n, NUM_VIEWS, -1)
            else:
                obs["panorama_rows"] = pano.reshape(e, n, NUM_VIEWS)
            obs["panorama_angles"] = self._tiled(_take(self._pano_angles, heading_bin))
        return obs

    def _tiled(self, angles: Tensor) -> Tensor:
        """(B, V, 4) angle features tiled to ``angle_feat_size`` along the last axis, as (E, N, V, A)."""
        reps = self.angle_feat_size // 4
        if reps > 1:
            angles = angles.repeat(1, 1, reps)
        return angles.reshape(self.num_envs, self.num_agents, angles.shape[1], -1)

    def _infos(self, transmitted, blocked, illegal, reset) -> dict[str, Tensor]:
        """The numpy core's infos as tensors (several are the core's state: do not write them)."""
        shape = (self.num_envs, self.num_agents)
        reset = torch.as_tensor(reset, device=self.device)
        return {
            "active": self.active.reshape(shape),
            "episode_index": self.episode_index,
            "step": self.steps.reshape(shape),
            "viewpoint": self.node.reshape(shape),
            "view_index": self.view.reshape(shape),
            "transmitted": transmitted.reshape(shape),
            "send_blocked": blocked.reshape(shape),
            "transmissions_used": self.used.reshape(shape),
            "illegal_move": illegal.reshape(shape),
            "success": self.success.reshape(shape),
            "distance_to_goal": self.dist.reshape(shape),  # privileged: for evaluation only
            "reset": reset.reshape(self.num_envs),
        }

    def close(self) -> None:
        """Drop the device tables' references (the memory goes back to torch's allocator)."""
        self._device_table = None
