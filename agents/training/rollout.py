"""The one batched rollout of the training: E whole episodes of the core, stepped to the end.

Every phase runs the same loop (observe, forward, choose moves, choose sends, advance, step
the env) and differs only in how moves and sends are chosen and in what it reads from each
step, so the loop is written once, as :class:`BatchRollout`, and the differences are passed
in as small functions (:data:`MOVE_CHOICES`, :func:`gate_sends`, :class:`TalkSampler`). A
caller iterates over the steps and reads what it needs, CleanRL-style::

    episodes = BatchRollout(core, agent, episode_indices, choose_move=teacher_moves)
    for step in episodes:
        ce = F.cross_entropy(step.result.output.logits, step.teacher, reduction="none")
    episodes.success  # (E, N) once the loop is done

Each step is handed to the caller after the moves and sends are chosen and before the agent
advances, so a loss built in the loop body joins the autograd graph in the order the
phases have always used (the backward pass, hence every bit of the weights, depends on it).

Episodes are started explicitly with ``reset(options={"episode_indices": ...})`` on a core
built with ``autoreset=False``: a batch is exactly E whole episodes, and the backward pass
runs through each of them (at most ``max_steps`` steps), so the instruction encoder gets the
gradient of every step.

The core is the numpy :class:`~coopvln_env.core.VectorCoopVLN` or the device-resident
:class:`~coopvln_env.core.torch_core.TorchVectorCoopVLN` (``TrainConfig.env_backend``). With the
latter, observations, the teacher's moves, actions, rewards and infos stay tensors on the model's
device; only one scalar per step (whether an agent is still acting) and the end-of-batch
outcomes come back to the host. Both give the same numbers (tests/test_torch_core.py).

With the env's ``talk_rounds`` R an episode is at most R + ``max_steps`` steps, the first R of
them talk rounds (``Step.talking``: the teacher's move and the agent's are the no-op K, and the
imitation loss skips them); with ``addressing="direct"`` the actions carry each sender's ``to``
(``agents.agent.Decision.to``) and :func:`deliver_messages` routes the messages by it.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from agents.agent import CoopAgent, StepResult
from agents.gating.base import GateInputs
from agents.gating.reinforce import ReinforceGate
from coopvln_env.core import VectorCoopVLN
from coopvln_env.core.torch_core import TorchVectorCoopVLN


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


def episode_batch(seed: int, stream: int, update: int, batch: int, num_episodes: int) -> np.ndarray:
    """Episode indices of update ``update``: consecutive slices of seeded permutations.

    Stateless (a pure function of its arguments), so a resumed run draws exactly the batches
    it would have drawn; every episode is seen once per pass over the split.
    """
    start = update * batch
    out: list[int] = []
    while len(out) < batch:
        epoch, offset = divmod(start + len(out), num_episodes)
        perm = np.random.default_rng([seed, stream, epoch]).permutation(num_episodes)
        take = perm[offset : offset + batch - len(out)]
        out.extend(take.tolist())
    return np.asarray(out, dtype=np.int64)


# ------------------------------------------------------------------ how moves are chosen
MoveChoice = Callable[[CoopAgent, StepResult, Tensor], Tensor]
"""``(agent, result, teacher) -> moves`` (B,), for the agents of one step."""


def teacher_moves(agent: CoopAgent, result: StepResult, teacher: Tensor) -> Tensor:
    """Teacher forcing: every agent takes the oracle's move."""
    return teacher


def greedy_moves(agent: CoopAgent, result: StepResult, teacher: Tensor) -> Tensor:
    """The model's argmax move (closed-loop evaluation, argmax student forcing)."""
    return agent.choose_moves(result, greedy=True)


def sampled_moves(agent: CoopAgent, result: StepResult, teacher: Tensor) -> Tensor:
    """A move sampled from the model's softmax with the agent's own generator."""
    return agent.choose_moves(result, greedy=False)


MOVE_CHOICES: dict[str, MoveChoice] = {
    "teacher": teacher_moves,
    "argmax": greedy_moves,
    "sample": sampled_moves,
}
"""The move sources a TrainConfig names (``phase*_mode`` and ``student_action``)."""


# ------------------------------------------------------------------ how sends are chosen
SendChoice = Callable[[CoopAgent, StepResult, Tensor], Tensor]
"""``(agent, result, moves) -> sends`` (B,) in {0, 1}, within budget and send mask."""


def gate_sends(agent: CoopAgent, result: StepResult, moves: Tensor) -> Tensor:
    """The agent's own gate decides (a NoneGate never sends)."""
    return agent.decide_send(result, moves)


class TalkSampler:
    """Sends sampled from a REINFORCE gate, keeping each step's log-prob and value with their graph.

    Args:
        gate: the ReinforceGate being trained (sampling, not greedy).
    """

    def __init__(self, gate: ReinforceGate):
        self.gate = gate
        self.log_prob: list[Tensor] = []
        self.value: list[Tensor] = []

    def __call__(self, agent: CoopAgent, result: StepResult, moves: Tensor) -> Tensor:
        sample = self.gate.sample(
            GateInputs(
                send_mask=result.send_mask,
                budget_left=result.budget_left,
                step=result.step,
                hidden=result.output.hidden.detach(),
                active=result.active,
                talk_round=result.talk_round,
            ).flat(device=agent.device)
        )
        self.log_prob.append(sample.log_prob)
        self.value.append(sample.value)
        return sample.send


# ------------------------------------------------------------------ messages in torch
def deliver_messages(context: Tensor, transmitted: np.ndarray | Tensor, to: Tensor | None = None) -> Tensor:
    """(B, M) inbox built in torch from the senders' (B, M) ``context`` and the env's (E, N)
    ``infos["transmitted"]``, by the env's rule: a receiver gets its partners' transmitted
    messages, averaged (one partner's message exactly, at N = 2); zeros where none arrived.

    The env decides who transmitted (budget, send mask, latency); this only carries the
    contents with their graph, so the receiver's loss reaches the sender (CommNet / DIAL).

    ``to`` (B, N) (``addressing="direct"``: each sender's recipients, 0/1 values, possibly with a
    straight-through gradient, :meth:`agents.agent.CoopAgent.recipients`) routes each message
    to its recipients only, as the env does; None is a broadcast.
    """
    w, e, n = _reach(context, transmitted, to)
    w = w / w.detach().sum(dim=2, keepdim=True).clamp(min=1.0)
    return (w @ context.reshape(e, n, -1)).reshape(e * n, -1)


def deliver_rows(context: Tensor, transmitted: np.ndarray | Tensor, to: Tensor | None = None) -> Tensor:
    """(B, N-1, M) the per-partner inbox of ``addressing="direct"`` built in torch (the env's
    ``messages``: partners in ``message_from`` order, zeros where that partner's message did not
    reach the receiver), with the senders' graph; ``to`` as in :func:`deliver_messages`."""
    w, e, n = _reach(context, transmitted, to)
    partners = torch.as_tensor(
        [[j for j in range(n) if j != i] for i in range(n)], device=context.device, dtype=torch.long
    )  # (receiver, slot) -> sender
    weight = torch.gather(w, 2, partners[None].expand(e, n, n - 1))  # (E, receiver, slot)
    msg = context.reshape(e, n, -1)[:, partners]  # (E, receiver, slot, M)
    return (weight[..., None] * msg).reshape(e * n, n - 1, -1)


def _reach(context: Tensor, transmitted: np.ndarray | Tensor, to: Tensor | None) -> tuple[Tensor, int, int]:
    """(E, receiver, sender) weights: 1 where a transmitted message reaches the receiver."""
    e, n = transmitted.shape
    if isinstance(transmitted, Tensor):
        sent = transmitted.to(device=context.device, dtype=torch.bool)
    else:
        sent = torch.as_tensor(np.asarray(transmitted, dtype=bool), device=context.device)
    others = ~torch.eye(n, dtype=torch.bool, device=context.device)
    w = (sent[:, None, :] & others[None]).to(context.dtype)  # (E, receiver, sender)
    if to is not None:
        w = w * to.reshape(e, n, n).transpose(1, 2).to(context.dtype)
    return w, e, n


# ------------------------------------------------------------------ the rollout
@dataclass
class Step:
    """One step of a batch, after the moves and sends are chosen, before the env takes it.

    Attributes:
        result: the agent's forward pass (logits and hidden state with their graph).
        teacher: (B,) the oracle's move at the state of this step (B = E*N).
        moves: (B,) the moves taken (STOP for agents that have finished).
        sends: (B,) the sends asked for.
        num_envs, num_agents: E and N, for :meth:`grid`.
    """

    result: StepResult
    teacher: Tensor
    moves: Tensor
    sends: Tensor
    num_envs: int
    num_agents: int

    @property
    def active(self) -> Tensor:
        """(B,) bool: agents that act at this step (talking agents included)."""
        return self.result.active

    @property
    def talking(self) -> Tensor:
        """(B,) bool: agents whose step is a talk round (no own move: the no-op K)."""
        return self.result.talking

    @property
    def moving(self) -> Tensor:
        """(B,) bool: agents that take a move of their own at this step (active, not talking)."""
        return self.result.active & ~self.result.talking

    def grid(self, values: Tensor) -> np.ndarray:
        """A (B, ...) tensor as a detached (E, N, ...) numpy array."""
        return values.detach().cpu().numpy().reshape(self.num_envs, self.num_agents, *values.shape[1:])


class BatchRollout:
    """E whole episodes (E = ``core.num_envs``) run by one agent; iterate to get each :class:`Step`.

    Args:
        core: a core built with ``autoreset=False`` (see :func:`agents.training.run.make_core`).
        agent: the CoopAgent (its backbone in train or eval mode as the caller set it; torch's
            grad mode is the caller's too).
        episode_indices: (E,) the split episodes to run.
        choose_move: how moves are chosen (:data:`MOVE_CHOICES`).
        choose_send: how sends are chosen (:func:`gate_sends` or a :class:`TalkSampler`).
        timer: where the time of the env, the data and the forward pass goes.
        message_grad: deliver the messages in torch (:func:`deliver_messages`, where the env's
            infos say they were transmitted) instead of the env's numpy copies, so they carry
            gradient; the contents are the same.

    Attributes (once the iteration has ended):
        rewards: the env's (E, N) rewards of every step taken (numpy, whichever the core).
        success: (E, N) bool, agents that stopped within the success radius.
        final_distance: (E, N) geodesic distance to the goal where each agent ended (its stop,
            or its position at the step cap; the evaluator's NE).
    """

    def __init__(
        self,
        core: VectorCoopVLN,
        agent: CoopAgent,
        episode_indices: np.ndarray,
        choose_move: MoveChoice,
        choose_send: SendChoice = gate_sends,
        timer: PhaseTimer | None = None,
        message_grad: bool = False,
    ):
        self.core = core
        self.message_grad = message_grad
        self.obs: dict[str, np.ndarray] = {}
        self.agent = agent
        self.episode_indices = np.asarray(episode_indices)
        self.choose_move = choose_move
        self.choose_send = choose_send
        self.timer = timer or PhaseTimer()
        self._rewards: list[np.ndarray | Tensor] = []
        self.infos: dict[str, Any] = {}
        self.on_device = isinstance(core, TorchVectorCoopVLN)

    def __iter__(self) -> Iterator[Step]:
        core, agent, timer = self.core, self.agent, self.timer
        e, n = core.num_envs, core.num_agents
        with_message = core.config.message_source == "action"
        with timer("env"):
            obs, self.infos = core.reset(options={"episode_indices": self.episode_indices})
        agent.reset(None)
        inbox: Tensor | None = None
        rows: Tensor | None = None
        direct = core.config.addressing == "direct"
        for _ in range(core.config.talk_rounds + core.config.max_steps):
            self.obs = obs
            with timer("env"):
                teacher_env = core.oracle.teacher_moves()
            t0 = time.perf_counter()
            data0 = agent.input_seconds
            teacher = torch.as_tensor(teacher_env.reshape(e * n), device=agent.device)
            step = agent.decide(
                obs,
                message=inbox,
                messages=rows,
                choose_move=lambda r, teacher=teacher: self.choose_move(agent, r, teacher),
                choose_send=lambda r, m: self.choose_send(agent, r, m),
            )
            result, moves, sends = step.result, step.moves, step.sends
            data_s = agent.input_seconds - data0
            timer.add("data", data_s)
            timer.add("forward", time.perf_counter() - t0 - data_s)
            yield Step(result, teacher, moves, sends, e, n)
            with timer("forward"):
                agent.advance(result, moves, sends)
            with timer("env"):
                # The device core takes the tensors where they are; the numpy core, host arrays.
                host = (lambda x: x) if self.on_device else (lambda x: x.cpu().numpy())
                actions = {"move": host(moves.reshape(e, n)), "send": host(sends.reshape(e, n))}
                if with_message:
                    actions["message"] = host(result.output.outgoing.detach().reshape(e, n, -1))
                if direct:
                    actions["to"] = host((step.to.detach() > 0.5).to(torch.int8).reshape(e, n, n))
                obs, rewards, _, _, self.infos = core.step(actions)
            if self.message_grad and with_message:
                to = step.to if direct else None
                inbox = deliver_messages(result.output.outgoing, self.infos["transmitted"], to)
                if direct and result.inputs.messages is not None:
                    rows = deliver_rows(result.output.outgoing, self.infos["transmitted"], to)
            self._rewards.append(rewards if self.on_device else np.asarray(rewards, dtype=np.float32))
            if not bool(self.infos["active"].any()):  # one scalar from the device per step
                break

    @property
    def rewards(self) -> list[np.ndarray]:
        """The (E, N) float32 rewards of every step taken, as numpy (copied once from a device core)."""
        if self.on_device and self._rewards:
            stacked = torch.stack(self._rewards).to(torch.float32).cpu().numpy()
            return list(stacked)
        return list(self._rewards)

    @property
    def success(self) -> np.ndarray:
        return _host_copy(self.infos["success"])

    @property
    def final_distance(self) -> np.ndarray:
        return _host_copy(self.infos["distance_to_goal"])


def _host_copy(x: np.ndarray | Tensor) -> np.ndarray:
    """A numpy copy of an info of either core."""
    if isinstance(x, Tensor):
        return x.detach().cpu().numpy().copy()
    return np.asarray(x).copy()
