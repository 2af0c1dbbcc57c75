"""Batched rollouts on the vectorized core: one batch of E episodes, stepped to the end.

Every phase is a variation of one loop (teacher or own moves, gate on or off, gradients or
not, what to keep), so it is written once here. Episodes are started explicitly with
``reset(options={"episode_indices": ...})`` on a core built with ``autoreset=False``: a batch
is exactly E whole episodes, and the backward pass runs through each of them (at most
``max_steps`` steps), so the instruction encoder gets the gradient of every step.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from agents.agent import CoopAgent

MOVE_SOURCES = ("teacher", "sample", "argmax")


class PhaseTimer:
    """Wall time per category ("env", "data", "forward", "backward", ...), for the time share."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - t0

    def add(self, name: str, seconds: float) -> None:
        self.seconds[name] += seconds

    def shares(self) -> dict[str, float]:
        total = sum(self.seconds.values()) or 1.0
        return {k: v / total for k, v in sorted(self.seconds.items())}

    def merge(self, other: PhaseTimer) -> None:
        for k, v in other.seconds.items():
            self.seconds[k] += v


@dataclass
class BatchResult:
    """What one batch rollout returns.

    Attributes:
        loss: mean cross-entropy against the teacher over active agent-steps (a tensor with a
            graph when gradients were on), or None when not asked.
        steps: number of active agent-steps.
        success: (E, N) bool, agents that stopped within the success radius.
        final_distance: (E, N) geodesic distance to the goal where each agent ended (its stop,
            or its position at the step cap; the evaluator's NE).
        arrays: per-step arrays stacked to (T, E, N, ...) for the names asked in ``collect``:
            ``predicted`` (argmax), ``teacher``, ``active``, ``hidden``, ``entropy``,
            ``confidence``, ``send``, ``budget_left``, ``reward``, ``move``.
        tensors: per-step tensors kept with their graph (``log_prob``, ``value`` of a
            REINFORCE gate), stacked to (T, B).
        episode_indices: (E,) the split episodes of the batch.
    """

    loss: Tensor | None
    steps: int
    success: np.ndarray
    final_distance: np.ndarray | None = None
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    tensors: dict[str, Tensor] = field(default_factory=dict)
    episode_indices: np.ndarray | None = None


def episode_batch(seed: int, stream: int, update: int, batch: int, num_episodes: int) -> np.ndarray:
    """Episode indices of update ``update``: consecutive slices of seeded permutations.

    Stateless (a pure function of its arguments), so a resumed run draws exactly the batches
    it would have drawn; every episode is seen once per pass over the split.
    """
    start = update * batch
    out = []
    while len(out) < batch:
        epoch, offset = divmod(start + len(out), num_episodes)
        perm = np.random.default_rng([seed, stream, epoch]).permutation(num_episodes)
        take = perm[offset : offset + batch - len(out)]
        out.extend(take.tolist())
    return np.asarray(out, dtype=np.int64)


def run_batch(
    core,
    agent: CoopAgent,
    episode_indices: np.ndarray,
    *,
    move_source: str = "argmax",
    gate: bool = False,
    loss: bool = False,
    collect: tuple[str, ...] = (),
    reinforce_gate=None,
    timer: PhaseTimer | None = None,
) -> BatchResult:
    """Roll out E whole episodes (E = ``core.num_envs``) and return what was asked.

    Args:
        core: a ``VectorCoopVLN`` with ``autoreset=False``.
        agent: the CoopAgent (its backbone in train or eval mode as the caller set it).
        episode_indices: (E,) split episodes to run.
        move_source: ``"teacher"`` (teacher forcing), ``"sample"`` or ``"argmax"`` (the model's
            own move: student forcing when ``loss`` is on, closed-loop evaluation otherwise).
        gate: let the agent's gate decide sends (else nobody sends).
        loss: accumulate the cross-entropy against the oracle's move at every active step.
        collect: per-step arrays to keep (see :class:`BatchResult`).
        reinforce_gate: a ReinforceGate whose samples (with log-probs and values) replace the
            agent's gate; its tensors are returned in ``tensors``.
        timer: where the time of each part goes.
    """
    if move_source not in MOVE_SOURCES:
        raise ValueError(f"move_source must be one of {MOVE_SOURCES}, got {move_source!r}")
    timer = timer or PhaseTimer()
    e, n = core.num_envs, core.num_agents
    b = e * n
    with_message = core.config.message_source == "action"
    dev = agent.device
    with timer("env"):
        obs, infos = core.reset(options={"episode_indices": episode_indices})
    agent.reset(None)
    total = torch.zeros((), device=dev)
    count = 0
    kept: dict[str, list[np.ndarray]] = {name: [] for name in collect}
    kept_t: dict[str, list[Tensor]] = defaultdict(list)
    for _ in range(core.config.max_steps):
        with timer("env"):
            teacher_np = core.oracle.teacher_moves()
        t0 = time.perf_counter()
        data0 = agent.input_seconds
        res = agent.forward(obs)
        data_s = agent.input_seconds - data0
        timer.add("data", data_s)
        timer.add("forward", time.perf_counter() - t0 - data_s)
        t0 = time.perf_counter()
        active = res.active
        teacher = torch.as_tensor(teacher_np.reshape(b), device=dev)
        if loss:
            ce = F.cross_entropy(res.output.logits, teacher, reduction="none")
            total = total + (ce * active.to(ce.dtype)).sum()
        count += int(active.sum())
        if move_source == "teacher":
            moves = teacher
        else:
            moves = agent.choose_moves(res, greedy=move_source == "argmax")
        moves = torch.where(active, moves, torch.full_like(moves, core.STOP))
        if reinforce_gate is not None:
            from agents.gating.base import GateInputs

            gs = reinforce_gate.sample(
                GateInputs(
                    send_mask=res.send_mask,
                    budget_left=res.budget_left,
                    step=res.step,
                    hidden=res.output.hidden.detach(),
                    active=active,
                ).flat(device=dev)
            )
            sends = gs.send
            kept_t["log_prob"].append(gs.log_prob)
            kept_t["value"].append(gs.value)
        elif gate:
            sends = agent.decide_send(res, moves)
        else:
            sends = torch.zeros_like(moves)
        timer.add("forward", time.perf_counter() - t0)
        if collect:
            with timer("collect"):
                _keep(kept, res, moves, sends, teacher_np, e, n)
        with timer("forward"):
            agent.advance(res, moves, sends)
        with timer("env"):
            actions = {"move": moves.cpu().numpy().reshape(e, n), "send": sends.cpu().numpy().reshape(e, n)}
            if with_message:
                actions["message"] = res.output.context.detach().cpu().numpy().reshape(e, n, -1)
            obs, rewards, _, _, infos = core.step(actions)
        if "reward" in kept:
            kept["reward"].append(np.asarray(rewards, dtype=np.float32))
        if not infos["active"].any():
            break
    arrays = {k: np.stack(v) for k, v in kept.items() if v}
    tensors = {k: torch.stack(v) for k, v in kept_t.items()}
    return BatchResult(
        loss=total / max(count, 1) if loss else None,
        steps=count,
        success=np.asarray(infos["success"]).copy(),
        final_distance=np.asarray(infos["distance_to_goal"]).copy(),
        arrays=arrays,
        tensors=tensors,
        episode_indices=np.asarray(episode_indices),
    )


def _keep(
    kept: dict[str, list[np.ndarray]], res, moves: Tensor, sends: Tensor, teacher: np.ndarray, e: int, n: int
) -> None:
    logits = res.output.logits.detach()
    for name in kept:
        if name == "predicted":
            kept[name].append(logits.argmax(dim=-1).cpu().numpy().reshape(e, n))
        elif name == "teacher":
            kept[name].append(teacher.copy())
        elif name == "active":
            kept[name].append(res.active.cpu().numpy().reshape(e, n))
        elif name == "hidden":
            kept[name].append(res.output.hidden.detach().cpu().numpy().reshape(e, n, -1))
        elif name == "entropy":
            logp = torch.log_softmax(logits, dim=-1)
            kept[name].append((-(logp.exp() * logp).sum(-1)).cpu().numpy().reshape(e, n))
        elif name == "confidence":
            kept[name].append(torch.softmax(logits, dim=-1).max(dim=-1).values.cpu().numpy().reshape(e, n))
        elif name == "send":
            kept[name].append(sends.cpu().numpy().reshape(e, n))
        elif name == "send_allowed":
            kept[name].append((res.send_mask[:, 1] & res.active).cpu().numpy().reshape(e, n))
        elif name == "budget_left":
            kept[name].append(res.budget_left.cpu().numpy().reshape(e, n))
        elif name == "move":
            kept[name].append(moves.cpu().numpy().reshape(e, n))
        elif name == "reward":
            pass  # appended after the env step
        else:
            raise ValueError(f"unknown array to collect: {name!r}")
