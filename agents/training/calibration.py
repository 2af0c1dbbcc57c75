"""Closed-loop measurements of a run: end-of-phase validation SR and the gate's calibration.

The calibration pass measures the trained gate's firing rate in closed loop on training
episodes, pooled over the team (the rate of the ``random@team`` gate at evaluation), and sets
the entropy gate's threshold so that it fires at that rate; both go to ``gate_stats.json``.
The default ``random`` gate is matched per agent on the evaluated split instead, at evaluation
time (``agents.evaluation.matching``).

The eligible steps are those the gate decides on: active agents with budget left, and with the
env's ``finished_can_send`` also finished scouts that may still send
(:func:`agents.agent.finished_senders`); talk rounds and scouts count for the rate, but not for the entropy
threshold (they have one legal move, entropy 0, and the entropy gate never fires there).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from agents.agent import CoopAgent, finished_senders
from agents.gating import EntropyGate, Gate
from agents.training.checkpoint import atomic_write_json
from agents.training.progress import Progress
from agents.training.rollout import BatchRollout, episode_batch, greedy_moves
from agents.training.run import STREAM_CALIBRATION, Run
from coopvln_env.core import VectorCoopVLN
from coopvln_env.task import SUCCESS_RADIUS_M


def closed_loop_sr(
    core: VectorCoopVLN, agent: CoopAgent, total: int, progress: Progress | None = None
) -> dict[str, float]:
    """SR of every agent over the first ``total`` episodes of the core's split (greedy).

    As the evaluator: success is ending within the success radius of the goal, at a STOP or
    at the step cap (VLN-CONVENTIONS section 4 (d)); ``stop_SR`` counts STOPs only.
    """
    agent.backbone.eval()
    succ, stops = [], []
    with torch.no_grad():
        for start in range(0, total, core.num_envs):
            idx = np.arange(start, start + core.num_envs) % len(core.episodes)
            episodes = BatchRollout(core, agent, idx, greedy_moves)
            for _ in episodes:
                pass
            keep = min(core.num_envs, total - start)
            succ.append(episodes.final_distance[:keep] < SUCCESS_RADIUS_M)
            stops.append(episodes.success[:keep])
            if progress is not None:
                progress.update(1)
    if progress is not None:
        progress.close()
    s = np.concatenate(succ).astype(np.float64)
    st = np.concatenate(stops).astype(np.float64)
    out = {f"SR_agent_{i}": float(s[:, i].mean()) for i in range(s.shape[1])}
    out |= {f"stop_SR_agent_{i}": float(st[:, i].mean()) for i in range(st.shape[1])}
    return out | {"episodes": int(len(s))}


def validate(
    run: Run, budget: int | None, gate: Gate | None, desc: str = "validation"
) -> dict[str, float] | None:
    """SR per agent on ``eval_split`` (greedy, closed loop); None when disabled."""
    cfg = run.config
    if cfg.eval_episodes is None or cfg.eval_split not in run.world.splits:
        return None
    core = run.core(cfg.eval_split, budget)
    total = len(core.episodes) if cfg.eval_episodes == 0 else min(cfg.eval_episodes, len(core.episodes))
    progress = run.progress(-(-total // core.num_envs), desc, unit="batch", every=10**9)
    return closed_loop_sr(core, run.agent(gate, greedy=True, seed_offset=9), total, progress)


def step_entropy(logits: torch.Tensor) -> torch.Tensor:
    """(B,) entropy of the softmax of (B, K+1) masked logits (masked moves add 0)."""
    logp = torch.log_softmax(logits, dim=-1)
    return -(logp.exp() * logp).sum(-1)


def calibrate(run: Run) -> dict[str, Any]:
    """Closed-loop firing rate of the trained gate on train, for the team; entropy threshold at it."""
    cfg = run.config
    stats: dict[str, Any] = {"budget": cfg.budget, "tau": cfg.tau, "gate_kind": cfg.gate_kind}
    core = run.core("train", cfg.budget)
    agent = run.agent(run.trained_gate(), greedy=True, seed_offset=4)
    run.backbone.eval()
    batches = max(1, -(-cfg.calibration_episodes // core.num_envs))
    progress = run.progress(batches, "calibration", unit="batch", every=10**9)
    sends, entropies, allowed = [], [], 0
    with torch.no_grad():
        for u in range(batches):
            idx = episode_batch(cfg.seed, STREAM_CALIBRATION, u, core.num_envs, len(core.episodes))
            for step in BatchRollout(core, agent, idx, greedy_moves):
                ok = step.grid(step.result.send_mask[:, 1] & (step.active | finished_senders(step.result)))
                sends.append(step.grid(step.sends)[ok])
                moving = ok & step.grid(step.moving)  # scouts and talk rounds: entropy 0
                entropies.append(step.grid(step_entropy(step.result.output.logits))[moving])
                allowed += int(ok.sum())
            progress.update(1)
    progress.close()
    s, e = np.concatenate(sends), np.concatenate(entropies)
    rate = float(s.mean()) if s.size else 0.0
    stats["rate"] = rate
    stats["entropy_threshold"] = EntropyGate().calibrate(e, rate) if e.size else 1.0
    stats["eligible_steps"] = allowed
    stats["sends"] = int(s.sum())
    if "gate" in run.summary and "val" in run.summary["gate"]:
        stats["phase2_rate"] = run.summary["gate"]["val"].get("firing_rate")
    stats["gate_report"] = run.summary.get("gate")
    atomic_write_json(run.run_dir / "gate_stats.json", stats)
    run.summary["calibration"] = {k: v for k, v in stats.items() if k != "gate_report"}
    run.log.log(phase="calibration", **run.summary["calibration"])
    return stats
