"""Phases 1 and 3: imitation of the oracle, without messages (1) and with the frozen gate (3).

Both are one loop: draw a batch of training episodes, roll it out (teacher forcing, student
forcing or alternating, :func:`move_schedule`), take the cross-entropy against the oracle's
move at every active agent-step, and step Adam. Phase 1 runs at budget 0 with no gate, so
nobody can send; phase 3 runs at the config's budget with the gate of phase 2 deciding the
sends, and the messages reach the partner through the environment. A partial checkpoint
every ``checkpoint_every`` updates holds the optimizer and both generators, so a run killed
in the middle resumes to the same weights.

Talk rounds (the env's ``talk_rounds``) are rolled like any step (the agents send, their GRU
runs, messages land at the first move) but are not imitated: the teacher's move there is the
no-op K, which no policy chooses (only K is legal), so the cross-entropy counts moves only.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from agents.agent import CoopAgent
from agents.gating import AlwaysGate, Gate, RandomGate
from agents.training.calibration import validate
from agents.training.checkpoint import previous_path, save_checkpoint
from agents.training.errors import CorruptCheckpointError
from agents.training.rollout import MOVE_CHOICES, BatchRollout, MoveChoice, PhaseTimer, episode_batch
from agents.training.run import STREAM_PHASE1, STREAM_PHASE3, Run
from agents.training.signals import interrupted, stop_requested
from coopvln_env.core import VectorCoopVLN

logger = logging.getLogger(__name__)


def move_schedule(mode: str, student_action: str) -> Callable[[int], str]:
    """Update index -> move source (a key of ``MOVE_CHOICES``) for a phase mode.

    ``"mixed"`` alternates teacher forcing (even updates) and student forcing (odd ones).
    """
    if mode == "teacher":
        return lambda u: "teacher"
    if mode == "student":
        return lambda u: student_action
    return lambda u: "teacher" if u % 2 == 0 else student_action


def imitation_batch(
    core: VectorCoopVLN,
    agent: CoopAgent,
    episode_indices: np.ndarray,
    choose_move: MoveChoice,
    timer: PhaseTimer,
    message_grad: bool = False,
) -> tuple[Tensor, np.ndarray]:
    """Mean cross-entropy against the oracle over the agent-steps that move (talk rounds excluded).

    With ``message_grad`` the messages reach the partners in torch, so each receiver's
    cross-entropy also trains what its partners said.

    Returns:
        ``(loss, success)``: the loss with its graph, and (E, N) bool success of the batch.
    """
    episodes = BatchRollout(core, agent, episode_indices, choose_move, timer=timer, message_grad=message_grad)
    total = torch.zeros((), device=agent.device)
    count = 0
    for step in episodes:
        with timer("forward"):
            ce = F.cross_entropy(step.result.output.logits, step.teacher, reduction="none")
            moving = step.active if step.result.talk_round is None else step.moving
            total = total + (ce * moving.to(ce.dtype)).sum()
        count += int(moving.sum())
    return total / max(count, 1), episodes.success


def train_imitation(
    run: Run, phase: int, *, updates: int, lr: float, budget: int | None, gate: Gate | None, mode: str
) -> None:
    """The loop of phases 1 and 3 (resumable), then the end-of-phase validation."""
    cfg = run.config
    core = run.core("train", budget)
    params = [p for p in run.backbone.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=lr)
    agent = run.agent(gate, greedy=False, seed_offset=phase)
    partial = run.ckpt_dir / f"phase{phase}.partial.pt"
    start, window = resume_partial(run, partial, opt, agent)
    schedule = move_schedule(mode, cfg.student_action)
    stream = STREAM_PHASE1 if phase == 1 else STREAM_PHASE3
    timer = PhaseTimer()
    progress = run.progress(updates, f"phase {phase}", every=cfg.log_every, initial=start)
    for u in range(start, updates):
        move_source = schedule(u)
        idx = episode_batch(cfg.seed, stream, u, core.num_envs, len(core.episodes))
        run.backbone.train()
        loss, success = imitation_batch(
            core, agent, idx, MOVE_CHOICES[move_source], timer, message_grad=cfg.message_grad
        )
        with timer("backward"):
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
        window.append(float(loss.detach()))
        if (u + 1) % cfg.log_every == 0 or u + 1 == updates:
            mean_loss = float(np.mean(window))
            run.log.log(
                phase=phase,
                update=u + 1,
                loss=mean_loss,
                mode=move_source,
                train_sr_agent0=float(success[:, 0].mean()),
                time_share=timer.shares(),
            )
            window = []
            progress.update(1, loss=mean_loss)
        else:
            progress.update(1)
        if stop_requested() and u + 1 < updates:
            save_partial(run, partial, phase, opt, u + 1, agent, window)
            raise interrupted(f"phase {phase} saved at update {u + 1} in {partial}")
        if (u + 1) % cfg.checkpoint_every == 0 and u + 1 < updates:
            save_partial(run, partial, phase, opt, u + 1, agent, window)
    progress.close()
    run.backbone.eval()
    key = f"phase{phase}"
    run.summary.setdefault("time_share", {})[key] = timer.shares()
    run.summary.setdefault("time_seconds", {})[key] = dict(timer.seconds)
    val = validate(run, budget=budget, gate=gate, desc=f"phase {phase} validation")
    if val is not None:
        run.summary.setdefault("validation", {})[key] = val
        run.log.log(phase=phase, event="validation", **val)


def resume_partial(
    run: Run, partial: Path, opt: torch.optim.Optimizer, agent: CoopAgent
) -> tuple[int, list[float]]:
    """Load the latest good partial checkpoint: weights, optimizer, both generators, loss window.

    Returns its update and the losses not yet logged; (0, []) when there is none. A corrupted
    one is reported by name and the one before it (:func:`previous_path`) is tried: the phase
    then re-does a few updates, to the same weights.
    """
    for path in (partial, previous_path(partial)):
        if not path.exists():
            continue
        try:
            data = run.load(path)
        except CorruptCheckpointError as exc:
            logger.warning("%s; trying the checkpoint before it", exc)
            continue
        opt.load_state_dict(data["optimizer"])
        torch.set_rng_state(data["torch_rng"].cpu())
        agent.generator.set_state(data["agent_rng"].cpu())
        start = int(data["update"])
        logger.info("resuming %s at update %d", path.name, start)
        return start, list(data.get("loss_window", []))
    return 0, []


def save_partial(
    run: Run,
    partial: Path,
    phase: int,
    opt: torch.optim.Optimizer,
    update: int,
    agent: CoopAgent,
    window: Sequence[float] = (),
) -> None:
    """Everything :func:`resume_partial` needs to go on as if uninterrupted (the previous one is kept)."""
    state = dict(
        optimizer=opt.state_dict(),
        update=update,
        torch_rng=torch.get_rng_state(),
        agent_rng=agent.generator.get_state(),
        loss_window=list(window),
    )
    save_checkpoint(partial, run.payload(phase, **state), run.config, keep_previous=True)


def phase1_gate(run: Run) -> tuple[int | None, Gate | None]:
    """Budget and gate of phase 1: none at budget 0 (the paper), or ``phase1_messages`` unlimited."""
    cfg = run.config
    if cfg.phase1_messages == "off":
        return 0, None
    if cfg.phase1_messages == "always":
        return None, AlwaysGate()
    return None, RandomGate(0.5, seed=cfg.seed * 1000 + 1)


def phase1(run: Run) -> None:
    """Imitation learning, without messages unless ``phase1_messages`` asks for them."""
    cfg = run.config
    budget, gate = phase1_gate(run)
    train_imitation(
        run, 1, updates=cfg.phase1_updates, lr=cfg.phase1_lr, budget=budget, gate=gate, mode=cfg.phase1_mode
    )


def phase3(run: Run) -> None:
    """Joint fine-tuning with the frozen gate, messages through the env's budget."""
    cfg = run.config
    gate = run.trained_gate()
    for module in (run.gate_mlp, run.talk_head):
        if module is not None:
            module.requires_grad_(False)
    train_imitation(
        run,
        3,
        updates=cfg.phase3_updates,
        lr=cfg.phase3_lr,
        budget=cfg.budget,
        gate=gate,
        mode=cfg.phase3_mode,
    )
