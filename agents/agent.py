"""CoopAgent: the backbone + a gate, acting for every agent of an environment.

One object serves both environment forms:

* the vectorized core (``BatchedPolicy`` of docs/architecture.md): ``reset(env_mask)`` when
  episodes start, ``act(obs)`` with (E, N, ...) arrays -> ``{"move", "send", "message"}`` (E, N);
* the PettingZoo ParallelEnv: ``act({agent_id: obs})`` -> ``{agent_id: action}``, the state kept
  per agent id (agents that left the dict keep their last state); call ``reset()`` after
  ``env.reset()``.

Per step and agent: encode the instruction (once, at the episode's first step), run the
backbone, choose a move (argmax of the masked logits by default, or a sample), let the gate
decide whether to send, and broadcast the context c(t). Agents that have finished (only STOP
legal, or they chose STOP) keep their state frozen, so a finished agent's hidden state is its
last real one.

Finished agents that may still send (the env's ``finished_can_send``: its ``send_mask`` lets a
finished agent of a running episode transmit) are handed to the gate as well, flagged
``GateInputs.finished``: a scout at the goal can keep guiding within its budget. Its recurrent
state stays frozen all the same (the backbone still runs on its current observation and inbox,
so its gate input h(t) and its message c(t) are computed from that frozen state): the policy
was never trained on states carried past a STOP, and a frozen state keeps the default path
bit for bit. With the PettingZoo form this needs ``absorbing=True``, or finished agents leave
``env.agents`` and are never asked to act.

Every caller takes one policy step through :meth:`CoopAgent.decide` (forward, moves, sends) and
then :meth:`CoopAgent.advance`: :meth:`CoopAgent.act`, the training rollout (gradients enabled,
moves chosen by the caller: the teacher's, a sample, or the argmax) and the open-loop protocol.

Records are labelled at the source: a caller hands the env's infos to :meth:`CoopAgent.observe`
after every reset and step (``coopvln_env.closed_loop.evaluate_policy`` does), and each
:class:`StepRecord` then carries the env's own ``episode_index`` and ``transmitted``.

Talk rounds (the env's ``talk_rounds``: the observation's ``talk_round`` flag): a talking agent is
active (its ``move_mask`` holds only K, as a finished agent's does; the flag alone tells them
apart), its move is K, the no-op (never read as a STOP), its gate decides whether it sends
(``GateInputs.talk_round`` says it is a talk round), and its GRU runs, so what it hears in a talk
round informs its first move; the previous action it carries stays "episode start". Steps are
numbered apart: ``StepResult.step`` / ``StepRecord.step`` count moves from 0 as without talk
rounds, and in a talk round hold the round's index r from 0, flagged by ``talk_round``.

Addressed messages (the env's ``addressing="direct"``, seen as the observation's per-partner
``messages``): :meth:`CoopAgent.act` adds the recipient mask ``to`` (E, N, N): all ones (a
broadcast), or the backbone's address head (``BackboneConfig.address_head``); a backbone with
``message_aggregation="attention"`` reads the per-partner rows.

Message controls (``message_control``): ``"shuffled"`` replaces every message the agent sends by
a real message produced in an unrelated episode, ``"noise"`` by Gaussian noise with the
per-dimension mean and standard deviation of real messages. Sends are unchanged, so the env
still enforces the budget; only contents change.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from agents.gating.base import Gate, GateInputs
from agents.gating.heuristics import NoneGate, RandomGate
from agents.gating.learned import LearnedGate
from agents.gating.reinforce import ReinforceGate
from agents.models.backbone import (
    InstructionMemory,
    NavBackbone,
    RecurrentState,
    StepInputs,
    StepOutput,
    masked_entropy,
    merge_state,
)
from agents.options import MESSAGE_CONTROLS  # noqa: F401  (re-exported; its home is agents.options)
from coopvln_env.agent_ids import agent_ids, agent_index
from coopvln_env.errors import ConfigError

POOL_SIZE = 4096
"""Real messages kept for the controls (the most recent ones, over all episodes)."""


@dataclass
class StepResult:
    """What :meth:`CoopAgent.forward` computed for the flat batch B = E*N of one step."""

    inputs: StepInputs
    output: StepOutput
    active: Tensor  # (B,) bool: agents that act on this observation
    step: Tensor  # (B,) int64: step index t of each agent
    budget_left: Tensor  # (B,) float
    send_mask: Tensor  # (B, 2) bool
    talk_round: Tensor | None = None  # (B,) bool: a talk-round step (None: the env has none)
    num_agents: int = 0  # N of the batch (B = E*N)

    @property
    def talking(self) -> Tensor:
        """(B,) bool: agents whose step is a talk round (all False without talk rounds)."""
        if self.talk_round is None:
            return torch.zeros_like(self.active)
        return self.talk_round & self.active


@dataclass
class Decision:
    """One policy step up to the agent's advance: the forward pass, the moves and the sends.

    Attributes:
        result: the forward pass (logits and hidden state with their graph, when enabled).
        moves: (B,) the moves chosen (STOP for agents that no longer act, the no-op K in a
            talk round).
        sends: (B,) the sends chosen, within budget and send mask.
        to: (B, N) the recipients of each agent's message under ``addressing="direct"`` (ones
            without an address head; with one, hard 0/1 values whose gradient reaches the head
            straight-through), else None.
    """

    result: StepResult
    moves: Tensor
    sends: Tensor
    to: Tensor | None = None


MoveRule = Callable[[StepResult], Tensor]
"""``result -> moves`` (B,) of one step (default: :meth:`CoopAgent.choose_moves`)."""
SendRule = Callable[[StepResult, Tensor], Tensor]
"""``(result, moves) -> sends`` (B,) in {0, 1} (default: :meth:`CoopAgent.decide_send`)."""


@dataclass
class StepRecord:
    """One step of what the analyses need, as numpy arrays with shape (E, N) unless noted.

        ``slot`` (E,) counts the episodes each env has started (0 for the first), so that
        ``(env, slot)`` names an episode within one run; ``episode_index`` (E,) is the env's own
        episode index (``infos["episode_index"]`` via :meth:`CoopAgent.observe`), else -1.
        ``transmitted`` is the env's ``infos["transmitted"]`` of this step once observed (None
        until then); ``eligible`` is "may send and budget left" from the observation's send mask (the
    active agents, and finished ones where the env's ``finished_can_send`` lets them).
        ``step`` counts the agent's moves (0 at its first move); in a talk round (``talk_round``
        set, only with the env's ``talk_rounds``) it is the round's index r (0 at the first), so
        talk rounds and moves are indexed apart (``env.sends()`` numbers the same sends r - R).
    """

    slot: np.ndarray
    episode_index: np.ndarray
    env_step: np.ndarray  # (E,) steps since the env's episode started (its loop step)
    step: np.ndarray
    active: np.ndarray
    move: np.ndarray
    send: np.ndarray
    confidence: np.ndarray
    entropy: np.ndarray
    cosine: np.ndarray  # (E,) cos(h_agent0, h_agent1) after this step (nan for N = 1)
    eligible: np.ndarray  # (E, N) bool: may send (active, or a finished sender) with budget left
    gate_probability: np.ndarray  # (E, N) p_send of gates that have one, else nan
    hidden: np.ndarray | None = None  # (E, N, H) with record="full"
    transmitted: np.ndarray | None = None  # (E, N) the env's transmissions, once observed
    talk_round: np.ndarray | None = None  # (E, N) bool: a talk-round step (None: the env has none)


@dataclass
class _Book:
    """Per-env bookkeeping of the recorder."""

    slot: np.ndarray
    records: list[StepRecord] = field(default_factory=list)


class CoopAgent:
    """Acts for all N agents of E environments with one shared backbone and one gate.

    Args:
        backbone: the navigation backbone (shared by every agent; the role embedding tells
            agents apart when enabled).
        gate: the communication gate (default: never send).
        greedy: argmax moves (default) or sample from the softmax.
        seed: seed of the sampling generator.
        record: ``None`` (nothing), ``"summary"`` (send, confidence, entropy, cosine of the
            agents' hidden states per step) or ``"full"`` (also every hidden state).
        message_field: include ``"message"`` in the actions (False for an env with
            ``message_source="observation"``).
        feature_table: the core's ``feature_table`` (R*36+1, D), needed only for observations in
            ``obs_mode="indices"``; kept on the backbone's device.
        message_control: None (real messages), ``"shuffled"`` or ``"noise"`` (see the module
            docstring); both need the episode labels of :meth:`observe`.
        control_seed: seed of the control's generator (default: ``seed``).
    """

    def __init__(
        self,
        backbone: NavBackbone,
        gate: Gate | None = None,
        *,
        greedy: bool = True,
        seed: int = 0,
        record: str | None = None,
        message_field: bool = True,
        feature_table: np.ndarray | None = None,
        message_control: str | None = None,
        control_seed: int | None = None,
    ):
        if record not in (None, "summary", "full"):
            raise ConfigError(f"record must be None, 'summary' or 'full', got {record!r}")
        self.control = (
            None
            if message_control is None
            else MessageControl(message_control, seed if control_seed is None else control_seed)
        )
        self.backbone = backbone
        self.gate = gate if gate is not None else NoneGate()
        self.greedy = greedy
        self.seed = seed
        self.record = record
        self.message_field = message_field
        self.device = backbone.device
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.feature_table = None if feature_table is None else shared_rows(feature_table, self.device)
        self._shape: tuple[int, int] | None = None
        self._state: RecurrentState | None = None
        self._memory: InstructionMemory | None = None
        self._needs_start = np.zeros(0, dtype=bool)
        self._done = np.zeros((0, 0), dtype=bool)
        self._step = np.zeros((0, 0), dtype=np.int64)
        self._talks = np.zeros((0, 0), dtype=np.int64)
        self._env_step = np.zeros(0, dtype=np.int64)
        self._started = np.zeros(0, dtype=bool)
        self._book: _Book | None = None
        self._episode_index = np.zeros(0, dtype=np.int64)
        self._awaiting_env = False
        self._agent_ids: list[str] | None = None
        self.input_seconds = 0.0
        """Wall time spent turning observations into tensors (the "data" share of a step)."""

    # ------------------------------------------------------------ lifecycle
    def reset(self, env_mask: np.ndarray | None = None) -> None:
        """Start new episodes: the envs of ``env_mask`` (E,) bool, or all (None).

        The recurrent state of those envs' agents goes back to h(0) at their next ``act``, their
        instruction is encoded again and their step counters restart; the gate is told too.
        """
        if self._shape is None:
            self.gate.reset(env_mask)
            return
        e = self._shape[0]
        mask = np.ones(e, dtype=bool) if env_mask is None else np.asarray(env_mask, dtype=bool).reshape(e)
        self._needs_start |= mask
        if self._book is not None:
            self._book.slot[mask & self._started] += 1
        self._episode_index[mask & self._started] = -1  # unknown until the env's infos say
        self._started[mask] = False  # counted once, even if reset twice before the next act
        self.gate.reset(mask)

    def set_episode_indices(self, episode_index: np.ndarray) -> None:
        """Tell the agent which episode of the split each env (E,) is running."""
        idx = np.asarray(episode_index, dtype=np.int64).reshape(-1)
        if self._shape is None or self._episode_index.shape != idx.shape:
            self._episode_index = idx.copy()  # before the first act: kept for _allocate
        else:
            self._episode_index[:] = idx

    def observe(self, infos: Mapping[str, np.ndarray]) -> None:
        """Take the env's infos after a reset or a step: the labels of the records.

        Envs flagged in ``infos["reset"]`` start new episodes (as :meth:`reset`; calling both is
        harmless), every env gets ``infos["episode_index"]``, and the step just taken gets the
        env's ``infos["transmitted"]``, so records name the episode and the sends the env made.
        """
        if self._awaiting_env and self.records:
            self.records[-1].transmitted = np.asarray(infos["transmitted"], dtype=bool).copy()
        self._awaiting_env = False
        if "reset" in infos and np.asarray(infos["reset"]).any():
            self.reset(np.asarray(infos["reset"], dtype=bool))
        self.set_episode_indices(infos["episode_index"])

    @property
    def records(self) -> list[StepRecord]:
        """Recorded steps (empty unless ``record`` was set)."""
        return [] if self._book is None else self._book.records

    def _allocate(self, e: int, n: int) -> None:
        self._shape = (e, n)
        self._needs_start = np.ones(e, dtype=bool)
        self._started = np.zeros(e, dtype=bool)
        self._done = np.zeros((e, n), dtype=bool)
        self._step = np.zeros((e, n), dtype=np.int64)
        self._talks = np.zeros((e, n), dtype=np.int64)
        self._env_step = np.zeros(e, dtype=np.int64)
        if self._episode_index.shape != (e,):
            self._episode_index = np.full(e, -1, dtype=np.int64)
        b = e * n
        idx = torch.arange(n, device=self.device).repeat(e)
        self._state = self.backbone.initial_state(b, idx)
        self._memory = None
        if self.record is not None:
            self._book = _Book(slot=np.zeros(e, dtype=np.int64))

    # ------------------------------------------------------------- inputs
    def _to_inputs(self, obs: Mapping[str, np.ndarray], b: int) -> StepInputs:
        dev = self.device

        def t(name: str, dtype: torch.dtype = torch.float32) -> Tensor:
            return _as_tensor(obs[name], dev, dtype)

        if "view" in obs:
            view = t("view").reshape(b, -1)
            cand = t("candidates").reshape(b, -1, view.shape[-1])
        else:
            if self.feature_table is None:
                raise ConfigError(
                    "observations in obs_mode='indices' need CoopAgent(feature_table=core.feature_table)"
                )
            # Rows are gathered in the table's storage dtype (float16 stays float16) and cast per batch.
            view = self.feature_table[t("view_row", torch.long).reshape(b)].to(torch.float32)
            cand = self.feature_table[t("candidate_rows", torch.long).reshape(b, -1)].to(torch.float32)
        k = cand.shape[1]
        message_from = obs["message_from"]
        if isinstance(message_from, Tensor):  # a device-resident core (coopvln_env.core.torch_core)
            arrived = message_from.reshape(b, message_from.shape[-1]).bool().any(dim=1).to(dev)
        else:
            arrived = torch.as_tensor(np.asarray(message_from).reshape(b, -1).any(axis=1)).to(dev)
        inputs = StepInputs(
            view=view,
            candidates=cand,
            candidate_angles=t("candidate_angles").reshape(b, k, -1),
            move_mask=t("move_mask", torch.bool).reshape(b, k + 1),
            message=t("message").reshape(b, -1),
            message_arrived=arrived,
        )
        if self.backbone.config.message_aggregation == "attention":
            if "messages" not in obs:
                if message_from.shape[-1] > 1:
                    raise ConfigError(
                        "message_aggregation='attention' reads the per-partner inbox of "
                        "addressing='direct' (the observation has no 'messages')"
                    )
                return inputs  # one partner: its row is the message
            inputs.messages = t("messages").reshape(b, message_from.shape[-1], -1)
            inputs.messages_from = t("message_from", torch.bool).reshape(b, -1)
        return inputs

    def _start_episodes(self, obs: Mapping[str, np.ndarray]) -> None:
        """h(0) and a fresh instruction encoding for the agents of envs that start now."""
        e, n = self._shape
        envs = np.flatnonzero(self._needs_start)
        if envs.size == 0:
            return
        rows_np = (envs[:, None] * n + np.arange(n)).ravel()
        rows = torch.as_tensor(rows_np, device=self.device)
        instruction = obs["instruction"]
        # The agents of one env hear the same instruction: encode each distinct one once (rows in
        # sorted order either way, so both cores give the same batch).
        if isinstance(instruction, Tensor):  # a device-resident core: stays on its device
            tok = instruction.reshape(e * n, -1)[rows.to(instruction.device)]
            uniq, inverse = torch.unique(tok, dim=0, return_inverse=True)
        else:
            tok_np = np.asarray(instruction).reshape(e * n, -1)[rows_np]
            uniq, inverse = np.unique(tok_np, axis=0, return_inverse=True)
        tokens = torch.as_tensor(uniq).to(self.device, torch.long)
        tmask = tokens != 0
        mem = self.backbone.encode_instruction(tokens, tmask)
        inv = torch.as_tensor(inverse.reshape(-1), device=self.device)
        new_mem = mem.select(inv)
        init = self.backbone.initial_state(
            rows.numel(), torch.as_tensor(np.tile(np.arange(n), envs.size), device=self.device)
        )
        if envs.size == e:  # everything restarts: no link to the previous episodes' graph
            self._state, self._memory = init, new_mem
        else:
            self._state = _scatter_state(self._state, init, rows)
            self._memory = _scatter_memory(self._memory, new_mem, rows, e * n)
        self._needs_start[envs] = False
        self._started[envs] = True
        self._done[envs] = False
        self._step[envs] = 0
        self._talks[envs] = 0
        self._env_step[envs] = 0

    # ------------------------------------------------------------ one step
    def forward(
        self,
        obs: Mapping[str, np.ndarray],
        message: Tensor | None = None,
        messages: Tensor | None = None,
    ) -> StepResult:
        """Run the backbone on a batched observation (E, N, ...); gradients follow torch's mode.

        ``message`` (B, M) replaces the observation's message contents (not whether one arrived,
        which stays the env's ``message_from``): the training rollout passes the senders' own
        tensors there, so that messages carry gradient (``TrainConfig.message_grad``);
        ``messages`` (B, N-1, M) replaces the per-partner rows the same way (attention only).
        """
        mm = obs["move_mask"]
        if not isinstance(mm, Tensor):  # a device-resident core hands out tensors
            mm = np.asarray(mm)
        e, n = mm.shape[:2]
        if self._shape != (e, n):
            self._allocate(e, n)
        self._start_episodes(obs)
        b = e * n
        t0 = time.perf_counter()
        inputs = self._to_inputs(obs, b)
        if message is not None:
            inputs = dataclasses.replace(inputs, message=message)
        if messages is not None and inputs.messages is not None:
            inputs = dataclasses.replace(inputs, messages=messages)
        talk = None
        if "talk_round" in obs:  # only with the env's talk_rounds: default inputs are unchanged
            talk = _as_tensor(obs["talk_round"], self.device, torch.bool).reshape(b)
        self.input_seconds += time.perf_counter() - t0
        out = self.backbone.step(inputs, self._state, self._memory)
        if isinstance(mm, Tensor):
            can_move = mm[..., :-1].bool().any(dim=-1).reshape(b).to(self.device)
            if talk is not None:  # a talk round's mask holds only K, yet the agent is not finished
                can_move = can_move | talk
            active = can_move & ~torch.as_tensor(self._done.reshape(b), device=self.device)
        else:
            can_move = mm[..., :-1].any(axis=-1)
            if talk is not None:
                can_move = can_move | talk.cpu().numpy().reshape(can_move.shape)
            active = torch.as_tensor((can_move & ~self._done).reshape(b), device=self.device)
        step = self._step
        if talk is not None:
            step = np.where(talk.cpu().numpy().reshape(e, n), self._talks, self._step)
        if self.backbone.recipient is not None and "messages" in obs:
            out.address = self.backbone.address(out.hidden, n)
        return StepResult(
            inputs=inputs,
            output=out,
            active=active,
            step=torch.as_tensor(step.reshape(b), device=self.device),
            budget_left=_as_tensor(obs["budget_left"], self.device, torch.float32).reshape(b),
            send_mask=_as_tensor(obs["send_mask"], self.device, torch.bool).reshape(b, 2),
            talk_round=talk,
            num_agents=n,
        )

    def choose_moves(self, result: StepResult, greedy: bool | None = None) -> Tensor:
        """(B,) moves: argmax, or a sample from the masked softmax (own generator)."""
        logits = result.output.logits.detach()
        if self.greedy if greedy is None else greedy:
            return logits.argmax(dim=-1)
        return torch.multinomial(torch.softmax(logits, dim=-1), 1, generator=self.generator).squeeze(-1)

    def decide(
        self,
        obs: Mapping[str, Any],
        *,
        message: Tensor | None = None,
        messages: Tensor | None = None,
        choose_move: MoveRule | None = None,
        choose_send: SendRule | None = None,
    ) -> Decision:
        """The one policy step every caller assembles: forward, moves, sends (then :meth:`advance`).

        :meth:`act`, the training rollout (``agents.training.rollout.BatchRollout``) and the
        open-loop protocol (``agents.evaluation.open_loop``) all decide through here and differ
        only in how moves and sends are chosen; agents that no longer act take STOP. The caller
        advances the agent itself (the rollout builds its losses in between, and the open loop
        executes the gold move instead of the chosen one).

        Args:
            obs: the batched observation (E, N, ...).
            message: replaces the observation's message contents (see :meth:`forward`).
            messages: replaces the observation's per-partner rows (see :meth:`forward`).
            choose_move: ``result -> moves`` (default: :meth:`choose_moves`).
            choose_send: ``(result, moves) -> sends`` (default: :meth:`decide_send`).
        """
        result = self.forward(obs, message, messages)
        moves = self.choose_moves(result) if choose_move is None else choose_move(result)
        stop = result.inputs.move_mask.shape[1] - 1
        moving = result.active if result.talk_round is None else result.active & ~result.talk_round
        moves = torch.where(moving, moves, torch.full_like(moves, stop))  # K: STOP, or a talk no-op
        sends = self.decide_send(result, moves) if choose_send is None else choose_send(result, moves)
        to = self.recipients(result) if "messages" in obs else None
        return Decision(result, moves, sends, to)

    def recipients(self, result: StepResult) -> Tensor:
        """(B, N) the ``to`` mask of each agent's message under ``addressing="direct"``.

        All ones (a broadcast) without an address head; with one, ``p_k > 0.5`` as float 0/1
        whose gradient is ``p_k``'s (straight-through), so a receiver's loss trains the head when
        the rollout delivers in torch (``agents.training.rollout.deliver_messages``).
        """
        p = result.output.address
        if p is None:
            n = result.num_agents
            return torch.ones(result.active.shape[0], n, device=result.active.device)
        hard = (p > 0.5).to(p.dtype)
        return hard + p - p.detach()

    def decide_send(self, result: StepResult, moves: Tensor) -> Tensor:
        """(B,) sends from the gate, within budget and send mask."""
        return self.gate(self._gate_inputs(result, moves))

    @staticmethod
    def _gate_inputs(result: StepResult, moves: Tensor) -> GateInputs:
        return GateInputs(
            send_mask=result.send_mask,
            budget_left=result.budget_left,
            step=result.step,
            hidden=result.output.hidden.detach(),
            logits=result.output.logits.detach(),
            moves=moves,
            active=result.active,
            finished=finished_senders(result),
            talk_round=result.talk_round,
        )

    def counterfactual(self, result: StepResult, message: Tensor, arrived: Tensor) -> StepOutput:
        """This step's backbone pass again, from the same state, with another inbox.

        The value-of-information label (``label_rule="counterfactual"``) compares a receiver's
        move with and without a partner's message. Call it between :meth:`forward` (or
        :meth:`decide`) and :meth:`advance`, when the agent's state is the one ``result`` was
        computed from; nothing is carried (the agent's state is left as it is).

        Args:
            result: this step's forward pass.
            message: (B, M) the inbox contents to use instead of the observation's.
            arrived: (B,) bool, whether a message counts as arrived.
        """
        # The inbox given here is the whole inbox (one sender's message, as the label asks): no
        # per-partner rows, so an attention backbone reads it as it is (one row's weight is 1).
        inputs = dataclasses.replace(
            result.inputs, message=message, message_arrived=arrived, messages=None, messages_from=None
        )
        return self.backbone.step(inputs, self._state, self._memory)

    def advance(self, result: StepResult, moves: Tensor, sends: Tensor | None = None) -> None:
        """Carry the state to the next step after ``moves`` (B,); finished agents stay frozen.

        In a talk round the hidden state (and the message memory) is carried, the previous
        action is not (the no-op K is no STOP: the first move still follows "episode start"),
        and neither the move counter nor ``done`` changes.
        """
        e, n = self._shape
        new = self.backbone.next_state(result.inputs, result.output, moves)
        talk = None
        if result.talk_round is not None:
            talk = result.talking
            old = self._state
            new = dataclasses.replace(
                new,
                prev_action=torch.where(talk[:, None], old.prev_action, new.prev_action),
                prev_kind=torch.where(talk, old.prev_kind, new.prev_kind),
            )
        self._state = merge_state(result.active, new, self._state)
        active = result.active.cpu().numpy().reshape(e, n)
        moved = active if talk is None else active & ~talk.cpu().numpy().reshape(e, n)
        stop = (moves.cpu().numpy().reshape(e, n) >= result.inputs.move_mask.shape[1] - 1) & moved
        if self._book is not None:
            self._record(result, moves, sends, active)
            self._awaiting_env = True
        self._step += moved
        if talk is not None:
            self._talks += active & ~moved
        self._env_step += 1
        self._done |= stop

    def _record(self, result: StepResult, moves: Tensor, sends: Tensor | None, active: np.ndarray) -> None:
        e, n = self._shape
        logits = result.output.logits.detach()
        probs = torch.softmax(logits, dim=-1)
        h = self._state.hidden.detach()
        if n >= 2:
            hh = h.reshape(e, n, -1)
            cos = torch.nn.functional.cosine_similarity(hh[:, 0], hh[:, 1], dim=-1).cpu().numpy()
        else:
            cos = np.full(e, np.nan, dtype=np.float32)
        send = np.zeros((e, n), dtype=np.int64) if sends is None else sends.cpu().numpy().reshape(e, n)
        gate_inputs = self._gate_inputs(result, moves)
        may_send = gate_inputs.flat().may_send().cpu().numpy().reshape(e, n)
        p_send = gate_probability(self.gate, gate_inputs)
        self._book.records.append(
            StepRecord(
                slot=self._book.slot.copy(),
                episode_index=self._episode_index.copy(),
                env_step=self._env_step.copy(),
                step=self._step.copy(),
                active=active.copy(),
                move=moves.cpu().numpy().reshape(e, n),
                send=send,
                confidence=probs.max(dim=-1).values.cpu().numpy().reshape(e, n),
                entropy=masked_entropy(logits).cpu().numpy().reshape(e, n),
                cosine=cos.astype(np.float32),
                eligible=may_send,
                gate_probability=np.full((e, n), np.nan, dtype=np.float32)
                if p_send is None
                else p_send.cpu().numpy().reshape(e, n).astype(np.float32),
                hidden=h.cpu().numpy().reshape(e, n, -1).astype(np.float32)
                if self.record == "full"
                else None,
                talk_round=None
                if result.talk_round is None
                else result.talking.cpu().numpy().reshape(e, n).copy(),
            )
        )

    # ----------------------------------------------------------- act (API)
    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        """Actions for every agent: batched arrays for the core, per-agent dicts for a ParallelEnv."""
        if observations and all(str(k).startswith("agent_") for k in observations):
            return self._act_parallel(observations)
        with torch.no_grad():
            step = self.decide(observations)
            self.advance(step.result, step.moves, step.sends)
        e, n = self._shape
        actions: dict[str, Any] = {
            "move": step.moves.cpu().numpy().reshape(e, n).astype(np.int64),
            "send": step.sends.cpu().numpy().reshape(e, n).astype(np.int64),
        }
        if self.message_field:
            actions["message"] = self.messages(step.result, actions["send"])
        if step.to is not None:
            actions["to"] = (step.to.detach() > 0.5).cpu().numpy().reshape(e, n, n).astype(np.int8)
        return actions

    def messages(self, result: StepResult, sends: np.ndarray) -> np.ndarray:
        """(E, N, M) message contents: the contexts c(t), or the control's replacements."""
        e, n = self._shape
        msg = result.output.outgoing.detach().cpu().numpy().reshape(e, n, -1).astype(np.float32)
        if self.control is None:
            return msg
        active = result.active.cpu().numpy().reshape(e, n)
        return self.control.apply(msg, np.asarray(sends).reshape(e, n), active, self._episode_index)

    __call__ = act

    def _act_parallel(
        self, observations: Mapping[str, Mapping[str, np.ndarray]]
    ) -> dict[str, dict[str, Any]]:
        """PettingZoo form: stack the present agents into (1, N) and unstack the actions."""
        present = {agent_index(a): a for a in observations}
        if self._agent_ids is None or max(present) >= len(self._agent_ids):
            n = max(present) + 1 if self._shape is None else max(max(present) + 1, self._shape[1])
            self._agent_ids = agent_ids(n)
        n = len(self._agent_ids)
        template = next(iter(observations.values()))
        batch: dict[str, np.ndarray] = {}
        for key, value in template.items():
            value = np.asarray(value)
            arr = np.zeros((1, n) + value.shape, dtype=value.dtype)
            for i, aid in present.items():
                arr[0, i] = np.asarray(observations[aid][key])
            batch[key] = arr
        absent = [i for i in range(n) if i not in present]
        if absent:  # an agent that left the env: only STOP legal, no budget, state frozen
            batch["move_mask"][0, absent] = 0
            batch["move_mask"][0, absent, -1] = 1
            batch["send_mask"][0, absent, 1] = 0
        actions = self.act(batch)
        out = {}
        for i, aid in present.items():
            a = {"move": int(actions["move"][0, i]), "send": int(actions["send"][0, i])}
            if "message" in actions:
                a["message"] = actions["message"][0, i]
            if "to" in actions:
                a["to"] = actions["to"][0, i]
            out[aid] = a
        return out


def finished_senders(result: StepResult) -> Tensor:
    """(B,) bool: agents that no longer act but whose send mask still lets them send.

    Only the env's ``finished_can_send`` makes any (otherwise a finished agent's send mask is
    closed), so by default this is all False and the gates see exactly the active agents.
    """
    return ~result.active & result.send_mask[:, 1]


def gate_probability(gate: Gate, inputs: GateInputs) -> Tensor | None:
    """p_send of the gates that have one (learned, reinforce, random), else None.

    The learned gate's is before its threshold; the reinforce head's is 0 where talk is not
    allowed; the random gate's is its rate.
    """
    if isinstance(gate, LearnedGate):
        return gate.probability(inputs)
    flat = inputs.flat(device=gate.device)
    if isinstance(gate, ReinforceGate):
        with torch.no_grad():
            logp, _ = gate.head(flat.hidden, flat.may_send())
        return logp[:, 1].exp()
    if isinstance(gate, RandomGate):
        return gate.probability(flat)
    return None


class MessageControl:
    """Replaces the contents of sent messages by ones that carry no information (seeded).

    Every call first adds the real messages of active agents to a pool (the last
    :data:`POOL_SIZE`, each tagged with its episode index), then replaces each sent message:
    ``"shuffled"`` by a pooled message from a different episode, drawn uniformly; ``"noise"`` by
    a draw of N(mean_d, std_d) per dimension d, the running moments of all real messages seen.

    Args:
        kind: one of :data:`MESSAGE_CONTROLS`.
        seed: seed of the control's own generator.
    """

    def __init__(self, kind: str, seed: int = 0) -> None:
        if kind not in MESSAGE_CONTROLS:
            raise ConfigError(f"message_control must be None or one of {MESSAGE_CONTROLS}, got {kind!r}")
        self.kind = kind
        self.rng = np.random.default_rng(seed)
        self._pool: np.ndarray | None = None
        self._tags = np.full(POOL_SIZE, -1, dtype=np.int64)
        self._filled = 0
        self._next = 0
        self._count = 0
        self._sum: np.ndarray | None = None
        self._sumsq: np.ndarray | None = None

    def apply(
        self, messages: np.ndarray, sends: np.ndarray, active: np.ndarray, episode_index: np.ndarray
    ) -> np.ndarray:
        """(E, N, M) messages with every sent one (``sends`` (E, N)) replaced."""
        env_i, agent_i = np.nonzero(active)
        if (episode_index[env_i] < 0).any():
            raise ConfigError(
                "message controls need the env's episode indices: call CoopAgent.observe(infos) "
                "after every reset and step"
            )
        self._add(messages[env_i, agent_i], episode_index[env_i])
        out = messages.copy()
        for e, a in zip(*np.nonzero(np.asarray(sends).astype(bool) & active)):
            out[e, a] = self._replacement(int(episode_index[e]))
        return out

    def _add(self, rows: np.ndarray, tags: np.ndarray) -> None:
        rows = rows.astype(np.float64)
        if self._pool is None:
            self._pool = np.zeros((POOL_SIZE, rows.shape[1]), dtype=np.float32)
            self._sum = np.zeros(rows.shape[1])
            self._sumsq = np.zeros(rows.shape[1])
        self._count += len(rows)
        self._sum += rows.sum(axis=0)
        self._sumsq += (rows**2).sum(axis=0)
        for row, tag in zip(rows, tags):
            self._pool[self._next] = row
            self._tags[self._next] = tag
            self._next = (self._next + 1) % POOL_SIZE
            self._filled = min(self._filled + 1, POOL_SIZE)

    def _replacement(self, episode: int) -> np.ndarray:
        if self.kind == "noise":
            mean = self._sum / self._count
            std = np.sqrt(np.maximum(self._sumsq / self._count - mean**2, 0.0))
            return self.rng.normal(mean, std).astype(np.float32)
        others = np.flatnonzero(self._tags[: self._filled] != episode)
        if others.size == 0:
            raise ConfigError(
                "message_control='shuffled' needs messages from another episode: "
                "evaluate at least two episodes with num_envs >= 2"
            )
        return self._pool[int(self.rng.choice(others))].copy()


def shared_rows(table: np.ndarray, device: torch.device) -> Tensor:
    """The env's read-only feature table as a tensor in its own dtype, without a copy on the CPU.

    The agent only gathers rows from it and casts the gathered rows to float32 per batch, so a
    float16 (or memory-mapped) table is never widened or copied whole; torch's warning about a
    non-writable array is therefore moot. A `NpyRowFile` (the rows of a ``.npy`` table,
    ``agents.training.run.agent_feature_rows``) is read row by row on the CPU, never mapped, so
    the process holds only the rows it gathers; another device gets the whole table copied.
    """
    from coopvln_env.features.npy import NpyRowFile

    if isinstance(table, NpyRowFile):
        if device.type == "cpu":  # rows read from the file, never mapped
            return _ReadRows(table)  # type: ignore[return-value]
        table = table.array()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.as_tensor(np.asarray(table)).to(device)


class _ReadRows:
    """``table[index]`` as a tensor for a `NpyRowFile` (rows read from the file, not mapped)."""

    def __init__(self, source: Any):
        self.source = source

    def __getitem__(self, index: Tensor) -> Tensor:
        return torch.from_numpy(self.source.take(index.cpu().numpy()))


def _as_tensor(x: Any, device: torch.device, dtype: torch.dtype) -> Tensor:
    """A tensor copy of an observation array.

    A copy, never a view: the core refills its observation arrays at every step, and autograd
    keeps the inputs of a step until the backward pass of the whole rollout. A tensor (from the
    device-resident core) is copied on its way to ``device``, without passing through the host.
    """
    if isinstance(x, Tensor):
        return x.to(device=device, dtype=dtype, copy=True)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.from_numpy(np.asarray(x)).to(device=device, dtype=dtype, copy=True)


def _scatter_state(old: RecurrentState, new: RecurrentState, rows: Tensor) -> RecurrentState:
    """``old`` with ``rows`` replaced by ``new`` (``index_copy`` is out of place: autograd stays intact)."""

    def put(o: Tensor, nv: Tensor) -> Tensor:
        return o.index_copy(0, rows, nv.to(o.dtype))

    news = new.fields()
    return old.map(lambda name, o: put(o, news[name]))


def _scatter_memory(
    old: InstructionMemory | None, new: InstructionMemory, rows: Tensor, total: int
) -> InstructionMemory:
    """``old`` with ``rows`` replaced by ``new``; both are padded to a common token width."""
    if old is None:
        b, h, length, dh = new.keys.shape
        keys = new.keys.new_zeros(total, h, length, dh)
        values = new.values.new_zeros(total, h, length, dh)
        mask = torch.zeros(total, length, dtype=torch.bool, device=new.mask.device)
        mask[:, 0] = True
        return InstructionMemory(
            keys.index_copy(0, rows, new.keys),
            values.index_copy(0, rows, new.values),
            mask.index_copy(0, rows, new.mask),
        )
    width = max(old.keys.shape[2], new.keys.shape[2])
    old, new = _pad_memory(old, width), _pad_memory(new, width)
    return InstructionMemory(
        old.keys.index_copy(0, rows, new.keys),
        old.values.index_copy(0, rows, new.values),
        old.mask.index_copy(0, rows, new.mask),
    )


def _pad_memory(mem: InstructionMemory, width: int) -> InstructionMemory:
    extra = width - mem.keys.shape[2]
    if extra == 0:
        return mem
    pad = (0, 0, 0, extra)
    return InstructionMemory(
        torch.nn.functional.pad(mem.keys, pad),
        torch.nn.functional.pad(mem.values, pad),
        torch.nn.functional.pad(mem.mask, (0, extra), value=False),
    )
