"""Phase 2: train the gate, by hindsight labels and BCE (the paper) or by REINFORCE (IC3Net).

Hindsight: roll the phase-1 policy out on training episodes without messages, label every
step with the hindsight rule (:func:`agents.training.labels.hindsight_labels`: wrong while a
partner was right), give each labelled step the budget an ideal gate would have left
(:func:`agents.training.labels.simulated_budget_left`) and fit the gate MLP on
``(h_i(t), b_rem(t)) -> y_i(t)`` with the BCE of ``TrainConfig.gate_loss``.

With ``label_rule="counterfactual"`` the rollout also runs, at every step t+1 and for every
sender j, each receiver's backbone step a second time with j's step-t message in its inbox
(:meth:`agents.agent.CoopAgent.counterfactual`: same state, same observation), which is what
that label compares. With ``finished_can_send`` the finished agents of a running episode are
gate rows too, and the gate gets a third input, "finished" (``[h_i(t), b_rem(t), finished]``).
With the env's ``talk_rounds`` the talk-round steps are gate rows as well, labelled apart
(:mod:`agents.training.labels`: by the sender rule on the first move, or by the counterfactual
rule as any step), their simulated budget spent before the first move's.

REINFORCE: with the navigation policy frozen, sample talk/silent per agent-step in closed
loop at the config's budget and train the talk head on the team's return, minus
``message_cost`` per message (:func:`agents.gating.reinforce.reinforce_loss`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from agents.agent import CoopAgent
from agents.gating import NoneGate, ReinforceGate, TalkHead, discounted_returns, reinforce_loss
from agents.training.gate_training import train_gate
from agents.training.labels import hindsight_labels, simulated_budget_left
from agents.training.rollout import BatchRollout, Step, TalkSampler, episode_batch, greedy_moves
from agents.training.run import STREAM_PHASE2, STREAM_REINFORCE, Run
from coopvln_env.core import VectorCoopVLN

logger = logging.getLogger(__name__)


@dataclass
class LabelSet:
    """The gate's training tuples, one row per labelled agent-step.

    Attributes:
        hidden: (S, H) h_i(t). budget_left: (S,) b_rem(t). labels: (S,) y_i(t) in {0, 1}.
        groups: (S,) the rolled-out episode of each row (held-out splits keep episodes whole).
        stats: active agent-steps, labelled ones and positives.
        finished: (S,) bool, rows of a finished agent (``finished_can_send`` only, else None).
    """

    hidden: np.ndarray
    budget_left: np.ndarray
    labels: np.ndarray
    groups: np.ndarray
    stats: dict[str, int] = field(default_factory=dict)
    finished: np.ndarray | None = None


def no_message_batch(
    core: VectorCoopVLN, agent: CoopAgent, episode_indices: np.ndarray, counterfactual: bool = False
) -> dict[str, np.ndarray]:
    """Greedy rollout of one batch: (T, E, N) predicted and teacher moves, activity, (T, E, N, H) h(t).

    With ``counterfactual`` also ``"heard"`` (T, E, N, N): ``heard[t, e, j, i]`` is receiver i's
    argmax at t+1 with sender j's step-t message in its inbox (-1 where there is no t+1). With
    the env's talk rounds also ``"talk"`` (T, E, N) bool, the talk-round steps.
    """
    kept: dict[str, list[np.ndarray]] = {"predicted": [], "teacher": [], "active": [], "hidden": []}
    heard: list[np.ndarray] = []
    talk: list[np.ndarray] = []
    sent: torch.Tensor | None = None  # (B, M) what each agent would have sent at the last step
    for step in BatchRollout(core, agent, episode_indices, greedy_moves):
        out = step.result.output
        kept["predicted"].append(step.grid(out.logits.argmax(dim=-1)))
        kept["teacher"].append(step.grid(step.teacher))
        kept["active"].append(step.grid(step.active))
        kept["hidden"].append(step.grid(out.hidden))
        if step.result.talk_round is not None:
            talk.append(step.grid(step.talking))
        if counterfactual:
            if sent is not None:
                heard.append(heard_moves(agent, step, sent))
            sent = outgoing_message(core, step)
    out_arrays = {k: np.stack(v) for k, v in kept.items()}
    if talk:
        out_arrays["talk"] = np.stack(talk)
    if counterfactual:
        t, e, n = out_arrays["active"].shape
        heard.append(np.full((e, n, n), -1, dtype=np.int64))  # the last step has no t+1
        out_arrays["heard"] = np.stack(heard)
    return out_arrays


def outgoing_message(core: VectorCoopVLN, step: Step) -> torch.Tensor:
    """(B, M) the message each agent would transmit at this step, as the env would deliver it."""
    if core.config.message_source == "observation":  # the env sends the sender's own view
        return step.result.inputs.view
    return step.result.output.outgoing


def heard_moves(agent: CoopAgent, step: Step, sent: torch.Tensor) -> np.ndarray:
    """(E, N, N) ``[e, j, i]``: receiver i's argmax at this step with sender j's previous message.

    One extra backbone pass per sender offset d = 1..N-1, each over the whole batch: receiver i
    hears only sender (i + d) mod N, whose message the env would deliver exactly (one sender,
    so no averaging). Agent j's own row (d = 0) is never filled; the labels do not read it.
    """
    e, n = step.num_envs, step.num_agents
    out = np.full((e, n, n), -1, dtype=np.int64)
    msg = sent.reshape(e, n, -1)
    arrived = torch.ones(e * n, dtype=torch.bool, device=agent.device)
    receivers = np.arange(n)
    for d in range(1, n):
        inbox = torch.roll(msg, shifts=-d, dims=1).reshape(e * n, -1)  # receiver i <- sender i + d
        moves = step.grid(agent.counterfactual(step.result, inbox, arrived).logits.argmax(dim=-1))
        out[:, (receivers + d) % n, receivers] = moves
    return out


def label_senders(active: np.ndarray, finished_can_send: bool) -> np.ndarray | None:
    """(T, E, N) the agents that may send at each step: with ``finished_can_send`` every agent of
    an episode that still has an active agent (the env's rule), else None (the active ones)."""
    if not finished_can_send:
        return None
    return np.repeat(active.any(axis=-1, keepdims=True), active.shape[-1], axis=-1)


def collect_labels(run: Run, episodes: int) -> LabelSet:
    """Roll the current policy out without messages; return the gate's training tuples."""
    cfg = run.config
    core = run.core("train", 0)
    agent = run.agent(NoneGate(), greedy=True, seed_offset=2)
    run.backbone.eval()
    batches = max(1, -(-episodes // core.num_envs))
    progress = run.progress(batches, "phase 2 labels", unit="batch", every=10**9)
    counterfactual = cfg.label_rule == "counterfactual"
    hs, bs, ys, gs, fs = [], [], [], [], []
    stats = {"steps": 0, "positives": 0, "valid": 0}
    with torch.no_grad():
        for u in range(batches):
            idx = episode_batch(cfg.seed, STREAM_PHASE2, u, core.num_envs, len(core.episodes))
            a = no_message_batch(core, agent, idx, counterfactual)
            senders = label_senders(a["active"], cfg.finished_can_send)
            y, valid = hindsight_labels(
                a["predicted"],
                a["teacher"],
                a["active"],
                cfg.finished_partner,
                cfg.label_rule,
                heard=a.get("heard"),
                senders=senders,
                talk=a.get("talk"),
            )
            b_rem = simulated_budget_left(y, valid, cfg.budget)
            t_idx, e_idx, n_idx = np.nonzero(valid)
            hs.append(a["hidden"][t_idx, e_idx, n_idx])
            bs.append(b_rem[t_idx, e_idx, n_idx])
            ys.append(y[t_idx, e_idx, n_idx])
            gs.append(u * core.num_envs + e_idx)  # one group per rolled-out episode
            if senders is not None:
                fs.append(~a["active"][t_idx, e_idx, n_idx])
            stats["steps"] += int(a["active"].sum())
            stats["valid"] += int(valid.sum())
            stats["positives"] += int(y.sum())
            progress.update(1)
    progress.close()
    if fs:
        stats["finished_valid"] = int(sum(f.sum() for f in fs))
    return LabelSet(
        np.concatenate(hs),
        np.concatenate(bs),
        np.concatenate(ys),
        np.concatenate(gs),
        stats,
        np.concatenate(fs) if fs else None,
    )


def phase2_hindsight(run: Run) -> None:
    """Hindsight labels, then the gate MLP trained on them (early-stopped on a dev part)."""
    cfg = run.config
    t0 = time.perf_counter()
    data = collect_labels(run, cfg.phase2_episodes)
    t_collect = time.perf_counter() - t0
    logger.info("phase 2: %d labelled steps, %d positive", data.stats["valid"], data.stats["positives"])
    progress = run.progress(cfg.gate_epochs, "phase 2 gate", unit="epoch", every=cfg.log_every)

    def log_epoch(epoch: int, train_loss: float, val_loss: float) -> None:
        run.log.log(phase=2, epoch=epoch + 1, gate_train_loss=train_loss, gate_val_loss=val_loss)
        progress.update(1, loss=train_loss)

    t1 = time.perf_counter()
    with torch.random.fork_rng(devices=[]):
        run.gate_mlp, report = train_gate(
            data.hidden,
            data.budget_left,
            data.labels,
            data.groups,
            width=cfg.gate_width,
            epochs=cfg.gate_epochs,
            lr=cfg.gate_lr,
            batch_size=cfg.gate_batch,
            val_fraction=cfg.gate_val_fraction,
            tau=cfg.tau,
            seed=cfg.seed,
            device=run.device,
            progress=log_epoch,
            loss=cfg.gate_loss,
            finished=data.finished,
        )
    progress.close()
    run.gate_mlp.eval()
    rep = report.to_dict()
    rep["labels"] = data.stats
    rep["seconds"] = {"collect": t_collect, "train": time.perf_counter() - t1}
    run.summary["gate"] = rep
    run.log.log(phase=2, event="gate_report", **{f"val_{k}": v for k, v in report.val.items()})


def talk_batch(
    core: VectorCoopVLN,
    agent: CoopAgent,
    episode_indices: np.ndarray,
    gate: ReinforceGate,
    message_cost: float,
) -> tuple[torch.Tensor, dict[str, float], float]:
    """One closed-loop batch with sampled sends: REINFORCE loss, its stats, sends per agent."""
    e, n = core.num_envs, core.num_agents
    sampler = TalkSampler(gate)
    episodes = BatchRollout(core, agent, episode_indices, greedy_moves, sampler)
    active_steps, send_steps = [], []
    for step in episodes:
        active_steps.append(step.grid(step.active))
        send_steps.append(step.grid(step.sends))
    dev = agent.device
    active = torch.as_tensor(np.stack(active_steps).reshape(-1, e * n), device=dev)
    rewards = torch.as_tensor(np.stack(episodes.rewards), device=dev)  # (T, E, N)
    team = rewards.mean(dim=-1, keepdim=True).expand_as(rewards).reshape(-1, e * n)
    sends = torch.as_tensor(np.stack(send_steps).reshape(-1, e * n), device=dev).float()
    returns = discounted_returns(team - message_cost * sends, active)
    loss, stats = reinforce_loss(torch.stack(sampler.log_prob), torch.stack(sampler.value), returns, active)
    return loss, stats, float(sends.sum() / (e * n))


def phase2_reinforce(run: Run) -> None:
    """IC3Net-style: sample talk/silent, team return, REINFORCE + value baseline."""
    cfg = run.config
    core = run.core("train", cfg.budget)
    run.talk_head = TalkHead(run.model_config.hidden_dim).to(run.device)
    gate = ReinforceGate(run.talk_head, greedy=False, seed=cfg.seed)
    opt = torch.optim.RMSprop(run.talk_head.parameters(), lr=cfg.reinforce_lr)
    agent = run.agent(NoneGate(), greedy=True, seed_offset=5)
    run.backbone.eval()
    run.backbone.requires_grad_(False)
    progress = run.progress(cfg.reinforce_updates, "phase 2 reinforce", every=cfg.log_every)
    for u in range(cfg.reinforce_updates):
        idx = episode_batch(cfg.seed, STREAM_REINFORCE, u, core.num_envs, len(core.episodes))
        loss, stats, sends_per_agent = talk_batch(core, agent, idx, gate, cfg.message_cost)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        progress.update(1, loss=float(loss.detach()))
        if (u + 1) % cfg.log_every == 0:
            run.log.log(phase=2, update=u + 1, gate="reinforce", sends_per_agent=sends_per_agent, **stats)
    progress.close()
    run.backbone.requires_grad_(True)
    if not run.backbone.encoder.trainable:  # a frozen pretrained encoder stays frozen
        run.backbone.encoder.requires_grad_(False)
    run.summary["gate"] = {"kind": "reinforce", "updates": cfg.reinforce_updates}


def phase2(run: Run) -> None:
    """The gate of ``TrainConfig.gate_kind``."""
    if run.config.gate_kind == "reinforce":
        phase2_reinforce(run)
    else:
        phase2_hindsight(run)
