"""Closed-loop evaluation of a trained run with any gate, through the environment.

:func:`evaluate_run` loads a run directory (its last checkpoint and ``gate_stats.json``),
builds the CoopAgent with the asked gate, runs every episode of a split once with
``coopvln_env.closed_loop.evaluate_policy`` and returns JSON-ready metrics plus the gate's
firing statistics (the paper's Table 2 quantities). With ``include_steps=True`` it also
returns the per-episode, per-step records (hidden-state cosine, sends, confidence, entropy)
that :mod:`agents.analysis` turns into the alignment analysis.

Episode identity: ``evaluate_policy`` runs the split in order, in batches of E envs, and
resets every env at each batch (``policy.reset`` with all True); env e of batch s therefore
runs episode ``s*E + e``. The recorder counts batches (``slot``), which gives the split
episode index of every recorded step; runs of different gates on the same split thus line
up episode by episode, as the paired analyses need.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.agent import CoopAgent
from agents.gating import GATE_NAMES, GateMLP, TalkHead, make_gate
from agents.models import BackboneConfig, NavBackbone
from agents.training.checkpoint import load_checkpoint
from agents.training.config import TrainConfig

logger = logging.getLogger(__name__)

MODEL_FREE = ("stop", "random_walk")
"""Baselines that need no run: never move, or uniformly random legal moves (never send)."""

POLICIES = GATE_NAMES + MODEL_FREE
EARLY, MID = (0, 2), (3, 6)


def latest_checkpoint(run_dir: str | Path) -> Path:
    """The checkpoint of the last finished phase of a run directory."""
    ckpt = Path(run_dir) / "checkpoints"
    for p in (3, 2, 1):
        path = ckpt / f"phase{p}.pt"
        if path.exists():
            return path
    raise FileNotFoundError(f"{run_dir} holds no finished phase (no checkpoints/phase{{1,2,3}}.pt)")


def load_run(run_dir: str | Path, world=None, device: str | torch.device = "cpu") -> dict[str, Any]:
    """Config, backbone (eval mode), gate modules and gate statistics of a run directory."""
    run_dir = Path(run_dir)
    config = TrainConfig.load(run_dir / "config.json")
    path = latest_checkpoint(run_dir)
    data = load_checkpoint(path, config, map_location=device)
    if world is not None:
        from agents.training.trainer import world_fingerprint

        if data.get("world") != world_fingerprint(world):
            raise ValueError(
                f"run {run_dir} was trained on world {data.get('world')}, not {world_fingerprint(world)}"
            )
    model_config = BackboneConfig.from_dict(data["model_config"])
    itos = list(world.vocab.tokens) if world is not None and world.vocab is not None else None
    backbone = NavBackbone(model_config, itos=itos, device=device)
    backbone.load_state_dict(data["backbone"])
    backbone.eval()
    mlp = head = None
    if data.get("gate_mlp") is not None:
        mlp = GateMLP(model_config.hidden_dim, int(data.get("gate_width", config.gate_width))).to(device)
        mlp.load_state_dict(data["gate_mlp"])
        mlp.eval()
    if data.get("talk_head") is not None:
        head = TalkHead(model_config.hidden_dim).to(device)
        head.load_state_dict(data["talk_head"])
    stats_path = run_dir / "gate_stats.json"
    stats = json.loads(stats_path.read_text(encoding="utf-8")) if stats_path.exists() else {}
    return {
        "config": config,
        "model_config": model_config,
        "backbone": backbone,
        "gate_mlp": mlp,
        "talk_head": head,
        "gate_stats": stats,
        "checkpoint": str(path),
        "phase": int(data.get("phase", 0)),
    }


def build_gate(run: dict[str, Any], policy: str, budget: int | None, seed: int = 0):
    """The gate ``policy`` of a loaded run (rates and thresholds from its calibration)."""
    cfg: TrainConfig = run["config"]
    stats = run["gate_stats"]
    mc: BackboneConfig = run["model_config"]
    if policy == "learned":
        if run["gate_mlp"] is None:
            raise ValueError("this run has no learned gate (phase 2 with gate_kind='learned' was not run)")
        return make_gate("learned", mlp=run["gate_mlp"], tau=cfg.tau)
    if policy == "reinforce":
        if run["talk_head"] is None:
            raise ValueError("this run has no REINFORCE gate (train with gate_kind='reinforce')")
        return make_gate("reinforce", head=run["talk_head"], greedy=True, seed=seed)
    if policy == "random":
        if "rate" not in stats:
            raise ValueError("the matched-rate random gate needs gate_stats.json (run phase 2/3 first)")
        return make_gate("random", rate=float(stats["rate"]), seed=seed)
    if policy == "entropy":
        if "entropy_threshold" not in stats:
            raise ValueError(
                "the entropy gate needs its calibrated threshold (gate_stats.json; run phase 2/3 first)"
            )
        return make_gate("entropy", threshold=float(stats["entropy_threshold"]))
    if policy == "late":
        return make_gate("late", max_steps=cfg.max_steps, budget=budget, stop_index=mc.max_candidates)
    if policy in ("always", "none"):
        return make_gate(policy)
    raise ValueError(f"unknown policy {policy!r}; choose one of {POLICIES}")


def evaluate_run(
    world,
    run_dir: str | Path,
    policy: str,
    budget: int | None,
    split: str = "val_unseen",
    num_envs: int = 64,
    seed: int = 0,
    *,
    max_episodes: int | None = None,
    device: str = "cpu",
    include_steps: bool = False,
    record_hidden: bool = False,
    rate: float | None = None,
    threshold: float | None = None,
    out_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Evaluate a trained run with gate ``policy`` at ``budget`` on every episode of ``split``.

    Args:
        world: the loaded World the run was trained on.
        run_dir: the run directory of :func:`agents.training.train`.
        policy: a gate name (:data:`agents.gating.GATE_NAMES`) or a model-free baseline
            (``"stop"``, ``"random_walk"``; ``run_dir`` is then only used for the env options).
        budget: transmissions per agent and episode (None = unlimited).
        split: the split to evaluate.
        num_envs: episodes stepped together.
        seed: env seed and the seed of random gates / random walks.
        max_episodes: only the first episodes of the split (smoke tests).
        device: torch device.
        include_steps: also return ``"steps"``, the per-episode per-step records.
        record_hidden: with ``include_steps``, also every hidden state (large).
        rate: override the random gate's firing rate (default: the run's calibration, i.e.
            the learned gate's closed-loop rate on training episodes; see :func:`matched_gate_stats`
            to match it on the evaluated split instead).
        threshold: override the entropy gate's threshold (default: the run's calibration).
        out_dir: also write the trajectories there (one R2R submission file per agent,
            ``{split}_{agent}.json``) and the returned dict as ``eval_{policy}_{split}_B{budget}.json``.

    Returns:
        ``{"metrics": {agent_id: {TL, NE, SR, OSR, SPL, nDTW, SDTW, CLS}}, "episodes",
        "messages", "gate": firing statistics, "policy", "budget", "split"}`` (+ ``"steps"``).
    """
    from coopvln_env.closed_loop import RandomPolicy, StopPolicy, evaluate_policy

    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; choose one of {POLICIES}")
    run_dir = Path(run_dir)
    config = TrainConfig.load(run_dir / "config.json")
    env_options = {
        "num_agents": config.num_agents,
        "max_steps": config.max_steps,
        "msg_dim": config.model.context_dim,
    }
    agent: CoopAgent | None = None
    if policy in MODEL_FREE:
        baseline = StopPolicy() if policy == "stop" else RandomPolicy(seed=seed)
        result = evaluate_policy(
            world,
            baseline,
            split=split,
            budget=budget,
            num_envs=num_envs,
            seed=seed,
            max_episodes=max_episodes,
            **env_options,
        )
        checkpoint = None
    else:
        old = torch.get_num_threads()
        torch.set_num_threads(config.threads)
        try:
            run = load_run(run_dir, world, device=device)
            if rate is not None:
                run["gate_stats"]["rate"] = float(rate)
            if threshold is not None:
                run["gate_stats"]["entropy_threshold"] = float(threshold)
            gate = build_gate(run, policy, budget, seed=seed)
            agent = CoopAgent(
                run["backbone"], gate, greedy=True, seed=seed, record="full" if record_hidden else "summary"
            )
            result = evaluate_policy(
                world,
                agent,
                split=split,
                budget=budget,
                num_envs=num_envs,
                seed=seed,
                max_episodes=max_episodes,
                **env_options,
            )
        finally:
            torch.set_num_threads(old)
        checkpoint = run["checkpoint"]
    e = max(1, min(num_envs, result.episodes))
    out: dict[str, Any] = {
        "policy": policy,
        "budget": budget,
        "split": split,
        "checkpoint": checkpoint,
        "metrics": result.metrics,
        "episodes": result.episodes,
        "messages": result.messages,
    }
    steps = step_table(agent, result, e, config.max_steps) if agent is not None else None
    out["gate"] = firing_statistics(result, steps, config.max_steps)
    if include_steps and steps is not None:
        out["steps"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in steps.items()}
    if out_dir is not None:
        from agents.training.checkpoint import atomic_write_json
        from coopvln_env.closed_loop import write_trajectories

        out_dir = Path(out_dir)
        out["trajectory_files"] = [str(p) for p in write_trajectories(result, world, out_dir)]
        atomic_write_json(out_dir / f"eval_{policy}_{split}_B{budget}.json", out)
    return out


def matched_gate_stats(
    world,
    run_dir: str | Path,
    budget: int | None,
    split: str = "val_unseen",
    num_envs: int = 64,
    seed: int = 0,
    **kwargs: Any,
) -> dict[str, float]:
    """The learned gate's firing rate on ``split`` and the entropy threshold at that rate.

    The rate is sends per eligible agent-step (active, budget left), the quantity the random
    gate fires at; the threshold is the ``1 - rate`` quantile of the move entropy at the
    learned run's eligible steps. Pass them as ``rate=``/``threshold=`` to
    :func:`evaluate_run` for baselines matched on the evaluated split itself.
    """
    res = evaluate_run(world, run_dir, "learned", budget, split, num_envs, seed, include_steps=True, **kwargs)
    steps = res["steps"]
    active = np.asarray(steps["active"], dtype=bool)
    send = np.asarray(steps["send"], dtype=bool) & active
    used = np.cumsum(send, axis=1) - send  # sends before each step
    eligible = active if budget is None else active & (used < budget)
    rate = float(send[eligible].mean()) if eligible.any() else 0.0
    ent = np.asarray(steps["entropy"], dtype=np.float64)[eligible]
    from agents.gating import EntropyGate

    threshold = EntropyGate().calibrate(ent, rate) if ent.size else 1.0
    return {"rate": rate, "entropy_threshold": float(threshold), "eligible_steps": int(eligible.sum())}


def step_table(agent: CoopAgent, result, num_envs: int, max_steps: int) -> dict[str, np.ndarray]:
    """The agent's step records as per-episode arrays (P, T[, N]) indexed by split episode.

    Keys: ``episode_index`` (P,), ``cosine`` (P, T) (NaN after the episode ended),
    ``running`` (P, T) any agent active, ``active`` / ``send`` / ``confidence`` / ``entropy``
    (P, T, N), and ``hidden`` (P, T, N, H) when recorded.
    """
    episodes = [r.episode_index for r in result.records]
    pos = {ep: i for i, ep in enumerate(episodes)}
    p = len(episodes)
    n = len(result.agents)
    t_max = max_steps + 1
    cos = np.full((p, t_max), np.nan, dtype=np.float32)
    running = np.zeros((p, t_max), dtype=bool)
    active = np.zeros((p, t_max, n), dtype=bool)
    send = np.zeros((p, t_max, n), dtype=np.int8)
    conf = np.full((p, t_max, n), np.nan, dtype=np.float32)
    ent = np.full((p, t_max, n), np.nan, dtype=np.float32)
    hidden = None
    for rec in agent.records:
        for env in range(rec.slot.shape[0]):
            ep = int(rec.slot[env]) * num_envs + env
            i = pos.get(ep)
            if i is None:
                continue  # a padding env of the last batch
            t = int(rec.env_step[env])
            if t >= t_max or not rec.active[env].any():
                continue
            cos[i, t] = rec.cosine[env]
            running[i, t] = True
            active[i, t] = rec.active[env]
            send[i, t] = rec.send[env] * rec.active[env]
            conf[i, t] = np.where(rec.active[env], rec.confidence[env], np.nan)
            ent[i, t] = np.where(rec.active[env], rec.entropy[env], np.nan)
            if rec.hidden is not None:
                if hidden is None:
                    hidden = np.full((p, t_max, n, rec.hidden.shape[-1]), np.nan, dtype=np.float32)
                hidden[i, t] = rec.hidden[env]
    out = {
        "episode_index": np.asarray(episodes, dtype=np.int64),
        "cosine": cos,
        "running": running,
        "active": active,
        "send": send,
        "confidence": conf,
        "entropy": ent,
    }
    if hidden is not None:
        out["hidden"] = hidden
    _check_sends(out, result)
    return out


def _check_sends(steps: dict[str, np.ndarray], result) -> None:
    """The recorded sends must be the env's transmissions (else the episode mapping is off)."""
    recorded = steps["send"].sum(axis=(1, 2))
    env_side = np.array([sum(len(s) for s in r.sent_steps) for r in result.records])
    if recorded.shape == env_side.shape and not np.array_equal(recorded, env_side):
        bad = int(np.flatnonzero(recorded != env_side)[0])
        logger.warning(
            "recorded sends differ from the env's transmissions (episode %s: %d vs %d); firing statistics may be off",
            result.records[bad].instr_id,
            int(recorded[bad]),
            int(env_side[bad]),
        )


def firing_statistics(result, steps: dict[str, np.ndarray] | None, max_steps: int) -> dict[str, Any]:
    """Per-step firing rate, early/mid/late shares, confidence at send vs no-send.

    The firing rate at step t is sends / active agent-steps at t (pooled over agents, and per
    agent). Shares are of all sends. Confidence is the max softmax probability of the move
    distribution, averaged over active agent-steps with and without a send.
    """
    n = len(result.agents)
    sent = [[s for s in r.sent_steps] for r in result.records]
    hist = np.zeros((n, max_steps + 1), dtype=np.int64)
    for per_agent in sent:
        for a, ts in enumerate(per_agent):
            for t in ts:
                hist[a, min(t, max_steps)] += 1
    total = int(hist.sum())

    def share(lo: int, hi: int | None) -> float:
        if total == 0:
            return 0.0
        return float(hist[:, lo : (hi + 1 if hi is not None else None)].sum() / total)

    stats: dict[str, Any] = {
        "sends": total,
        "share_steps_0_2": share(*EARLY),
        "share_steps_3_6": share(*MID),
        "share_steps_7_plus": share(MID[1] + 1, None),
        "messages_per_episode": float(total / max(len(result.records), 1)),
        "messages_per_episode_by_agent": {
            a: float(hist[i].sum() / max(len(result.records), 1)) for i, a in enumerate(result.agents)
        },
    }
    if steps is not None:
        act = steps["active"]
        snd = steps["send"].astype(bool) & act
        active_per_t = act.sum(axis=(0, 2))
        stats["rate_per_step"] = [float(x) for x in snd.sum(axis=(0, 2)) / np.maximum(active_per_t, 1)]
        stats["active_per_step"] = [int(x) for x in active_per_t]
        stats["rate_per_step_by_agent"] = {
            a: [float(x) for x in snd[:, :, i].sum(axis=0) / np.maximum(act[:, :, i].sum(axis=0), 1)]
            for i, a in enumerate(result.agents)
        }
        conf = steps["confidence"]
        at_send = conf[snd]
        at_silent = conf[act & ~snd]
        stats["confidence_send"] = float(np.nanmean(at_send)) if at_send.size else None
        stats["confidence_no_send"] = float(np.nanmean(at_silent)) if at_silent.size else None
        ent = steps["entropy"]
        stats["entropy_send"] = float(np.nanmean(ent[snd])) if snd.any() else None
        stats["entropy_no_send"] = float(np.nanmean(ent[act & ~snd])) if (act & ~snd).any() else None
        stats["firing_rate"] = float(snd.sum() / max(act.sum(), 1))
    return stats
