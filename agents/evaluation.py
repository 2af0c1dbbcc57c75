"""Evaluation of a trained run with any gate, through the environment: the analyses' input.

:func:`evaluate_run` loads a run directory (its last checkpoint and ``gate_stats.json``),
builds the CoopAgent with the asked gate and runs every episode of a split once, under one of
two protocols:

* ``"closed-loop"`` (the default, and the one this project stands for): each agent observes
  what its own moves lead to, via ``coopvln_env.closed_loop.evaluate_policy``; metrics are the
  VLN suite per agent against its own reference sub-path.
* ``"open-loop"``, the seed paper's protocol, for comparison only (see :func:`evaluate_open_loop`).

Records are labelled at the source: the agent receives the env's infos after every reset and
step (``CoopAgent.observe``), so each per-step record carries the env's own
``infos["episode_index"]`` and ``infos["transmitted"]``. Nothing is re-joined by batch order;
an episode the env runs twice at once (the padding envs of a last, short batch) is recorded
once, from the lowest env index, which is the real one.

The returned dict is JSON-ready (NaN written as None) and is what :mod:`agents.analysis` and
``agents.benchmark`` read.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents import analysis
from agents.agent import MESSAGE_CONTROLS, CoopAgent, StepRecord
from agents.gating import GateMLP, TalkHead, gate_names, make_gate
from agents.models import BackboneConfig, NavBackbone
from agents.training.checkpoint import load_checkpoint
from agents.training.config import TrainConfig
from coopvln_env import closed_loop
from coopvln_env.errors import ConfigError, DataError, RunDirectoryError
from coopvln_env.metrics import communication_metrics

logger = logging.getLogger(__name__)

MODEL_FREE = tuple(closed_loop.MODEL_FREE_POLICIES)
"""Baselines that need no run (``coopvln_env.closed_loop.MODEL_FREE_POLICIES``): never move, or
uniformly random legal moves; neither sends."""


def policy_names() -> tuple[str, ...]:
    """Every policy :func:`evaluate_run` knows: the registered gates, then the model-free baselines."""
    return gate_names() + MODEL_FREE


POLICIES = policy_names()
"""The built-in policies (gates registered later are in :func:`policy_names`)."""
PROTOCOLS = ("closed-loop", "open-loop")
OPEN_LOOP_RANDOM_RATE = 0.4
"""The seed code's random gate under the open-loop protocol: Bernoulli(0.4) at every step."""


def latest_checkpoint(run_dir: str | Path) -> Path:
    """The checkpoint of the last finished phase of a run directory."""
    ckpt = Path(run_dir) / "checkpoints"
    for p in (3, 2, 1):
        path = ckpt / f"phase{p}.pt"
        if path.exists():
            return path
    raise RunDirectoryError(f"{run_dir} holds no finished phase (no checkpoints/phase{{1,2,3}}.pt)")


def load_run(run_dir: str | Path, world=None, device: str | torch.device = "cpu") -> dict[str, Any]:
    """Config, backbone (eval mode), gate modules and gate statistics of a run directory."""
    run_dir = Path(run_dir)
    config = TrainConfig.load(run_dir / "config.json")
    path = latest_checkpoint(run_dir)
    data = load_checkpoint(path, config, map_location=device)
    if world is not None:
        from agents.training.trainer import world_fingerprint

        if data.get("world") != world_fingerprint(world):
            raise RunDirectoryError(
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


# What a run must hold for each trained or calibrated gate, and the error if it does not.
_RUN_REQUIREMENTS = {
    "learned": (
        lambda run: run["gate_mlp"] is not None,
        "this run has no learned gate (phase 2 with gate_kind='learned' was not run)",
    ),
    "reinforce": (
        lambda run: run["talk_head"] is not None,
        "this run has no REINFORCE gate (train with gate_kind='reinforce')",
    ),
    "random": (
        lambda run: "rate" in run["gate_stats"],
        "the matched-rate random gate needs gate_stats.json (run phase 2/3 first)",
    ),
    "entropy": (
        lambda run: "entropy_threshold" in run["gate_stats"],
        "the entropy gate needs its calibrated threshold (gate_stats.json; run phase 2/3 first)",
    ),
}


def build_gate(run: dict[str, Any], policy: str, budget: int | None, seed: int = 0):
    """The gate ``policy`` of a loaded run, through the gate registry.

    Every gate gets the same context: the env's budget and step cap, the seed, the run's
    calibration (the learned gate's closed-loop rate, the entropy threshold) and its trained
    modules; each builder takes what it needs.
    """
    if policy not in gate_names():
        raise ConfigError(f"unknown policy {policy!r}; choose one of {policy_names()}")
    if policy in _RUN_REQUIREMENTS:
        holds, why = _RUN_REQUIREMENTS[policy]
        if not holds(run):
            raise RunDirectoryError(why)
    cfg: TrainConfig = run["config"]
    stats = run["gate_stats"]
    mc: BackboneConfig = run["model_config"]
    return make_gate(
        policy,
        budget=budget,
        max_steps=cfg.max_steps,
        stop_index=mc.max_candidates,
        seed=seed,
        rate=float(stats["rate"]) if "rate" in stats else None,
        threshold=float(stats["entropy_threshold"]) if "entropy_threshold" in stats else None,
        tau=cfg.tau,
        mlp=run["gate_mlp"],
        head=run["talk_head"],
        greedy=True,
    )


def _check_options(policy: str, protocol: str, message_control: str | None) -> None:
    if policy not in policy_names():
        raise ConfigError(f"unknown policy {policy!r}; choose one of {policy_names()}")
    if protocol not in PROTOCOLS:
        raise ConfigError(f"unknown protocol {protocol!r}; choose one of {PROTOCOLS}")
    if message_control is not None and message_control not in MESSAGE_CONTROLS:
        raise ConfigError(
            f"message_control must be None or one of {MESSAGE_CONTROLS}, got {message_control!r}"
        )
    if policy in MODEL_FREE and (protocol != "closed-loop" or message_control is not None):
        raise ConfigError(f"the model-free baseline {policy!r} runs closed loop with no message control")


# Over 80 lines only for its docstring (every argument documented); the body is ~30 lines.
def evaluate_run(
    world,
    run_dir: str | Path,
    policy: str,
    budget: int | None,
    split: str = "val_unseen",
    num_envs: int = 64,
    seed: int = 0,
    *,
    protocol: str = "closed-loop",
    message_control: str | None = None,
    max_episodes: int | None = None,
    device: str = "cpu",
    include_steps: bool = True,
    record_hidden: bool = False,
    rate: float | None = None,
    threshold: float | None = None,
    out_dir: str | Path | None = None,
    threads: int | None = None,
) -> dict[str, Any]:
    """Evaluate a trained run with gate ``policy`` at ``budget`` on every episode of ``split``.

    ``threads``: torch CPU threads while evaluating (None: the run's ``TrainConfig.threads``).

    Args:
        world: the loaded World the run was trained on.
        run_dir: the run directory of :func:`agents.training.train`.
        policy: a gate name (:data:`agents.gating.GATE_NAMES`) or a model-free baseline
            (``"stop"``, ``"random-walk"``; ``run_dir`` is then only used for the env options).
        budget: transmissions per agent and episode (None = unlimited).
        split: the split to evaluate.
        num_envs: episodes stepped together.
        seed: env seed, and the seed of random gates, random walks and message controls.
        protocol: ``"closed-loop"`` (default) or ``"open-loop"`` (:func:`evaluate_open_loop`).
        message_control: None (real messages), ``"shuffled"`` (every sent message replaced by a
            real one from another episode of this evaluation) or ``"noise"`` (Gaussian noise
            with the per-dimension mean and std of real messages); sends, and so the budget
            the env enforces, are unchanged (``agents.agent.MessageControl``).
        max_episodes: only the first episodes of the split (smoke tests).
        device: torch device.
        include_steps: also return ``"steps"`` (default; model-based policies only).
        record_hidden: with ``include_steps``, also every hidden state (large).
        rate: override the random gate's firing rate (default: the run's calibration; the
            open-loop protocol uses :data:`OPEN_LOOP_RANDOM_RATE`).
        threshold: override the entropy gate's threshold (default: the run's calibration).
        out_dir: also write the returned dict as ``eval_{policy}_{split}_B{budget}.json``
            (closed loop: and one R2R submission file per agent, ``{split}_{agent}.json``).

    Returns:
        ``policy, budget, split, protocol, message_control, checkpoint, episodes, agents``;
        ``metrics`` {agent_id: {TL, NE, SR, OSR, SPL, nDTW, SDTW, CLS}} (open loop:
        {action_accuracy, SR_proxy, steps}); ``messages`` {total, blocked, per_episode,
        per_step: {agent_id | "team": float}}; ``gate`` (firing statistics,
        :func:`agents.analysis.firing_patterns` plus per-agent rates); ``per_episode`` (see
        :func:`per_episode_table`); ``steps`` (see :func:`step_table`; None for model-free).
    """
    _check_options(policy, protocol, message_control)
    config = TrainConfig.load(Path(run_dir) / "config.json")
    env_options = {
        "num_agents": config.num_agents,
        "max_steps": config.max_steps,
        "msg_dim": config.model.message_width,
        # The run's variant: an env other than the one it was trained in would be another task.
        "instruction_access": config.instruction_access,
        "finished_can_send": config.finished_can_send,
        "partner_heading": config.partner_heading,
    }
    common = dict(split=split, budget=budget, num_envs=num_envs, seed=seed, max_episodes=max_episodes)
    if policy in MODEL_FREE:
        out = _evaluate_model_free(world, policy, env_options, **common)
    else:
        old = torch.get_num_threads()
        torch.set_num_threads(config.threads if threads is None else threads)
        try:
            run = load_run(run_dir, world, device=device)
            if protocol == "open-loop" and policy == "random" and rate is None:
                rate = OPEN_LOOP_RANDOM_RATE
            agent = _build_agent(run, policy, budget, seed, rate, threshold, record_hidden, message_control)
            runner = evaluate_open_loop if protocol == "open-loop" else _evaluate_closed_loop
            out = {**runner(world, agent, env_options, **common), "checkpoint": run["checkpoint"]}
        finally:
            torch.set_num_threads(old)
    out = {"policy": policy, "protocol": protocol, "message_control": message_control, **out}
    result = out.pop("_result", None)
    if not include_steps:
        out.pop("steps", None)
    if out_dir is not None:
        _write(out, result, world, Path(out_dir))
    return out


def _build_agent(
    run: dict[str, Any],
    policy: str,
    budget: int | None,
    seed: int,
    rate: float | None,
    threshold: float | None,
    record_hidden: bool,
    message_control: str | None,
) -> CoopAgent:
    """The recording CoopAgent of a loaded run with gate ``policy`` (calibration overridable)."""
    if rate is not None:
        run["gate_stats"]["rate"] = float(rate)
    if threshold is not None:
        run["gate_stats"]["entropy_threshold"] = float(threshold)
    return CoopAgent(
        run["backbone"],
        build_gate(run, policy, budget, seed=seed),
        greedy=True,
        seed=seed,
        record="full" if record_hidden else "summary",
        message_control=message_control,
    )


def _write(out: dict[str, Any], result, world, out_dir: Path) -> None:
    from agents.training.checkpoint import atomic_write_json
    from coopvln_env.closed_loop import write_trajectories

    if result is not None:
        out["trajectory_files"] = [str(p) for p in write_trajectories(result, world, out_dir)]
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out_dir / f"eval_{out['policy']}_{out['split']}_B{out['budget']}.json", out)


def _evaluate_model_free(world, policy: str, env_options: dict, **common: Any) -> dict[str, Any]:
    factory = closed_loop.MODEL_FREE_POLICIES[policy]
    baseline = factory() if policy == "stop" else factory(seed=common["seed"])
    result = closed_loop.evaluate_policy(world, baseline, **common, **env_options)
    return _closed_loop_summary(result, None, env_options["max_steps"], checkpoint=None)


def _evaluate_closed_loop(world, agent: CoopAgent, env_options: dict, **common: Any) -> dict[str, Any]:
    from coopvln_env.closed_loop import evaluate_policy

    result = evaluate_policy(world, agent, **common, **env_options)
    labels = [(r.episode_index, r.instr_id, r.sent_steps) for r in result.records]
    steps = step_table(agent.records, labels, len(result.agents), env_options["max_steps"])
    return _closed_loop_summary(result, steps, env_options["max_steps"])


def _closed_loop_summary(result, steps: dict | None, max_steps: int, **extra: Any) -> dict[str, Any]:
    sent = np.array([[len(s) for s in r.sent_steps] for r in result.records], dtype=np.int64)
    taken = np.array([r.steps for r in result.records], dtype=np.int64)
    rows = [
        {**result.per_episode[i][a], "messages": int(sent[i, k]), "steps": int(taken[i, k])}
        for i in range(len(result.records))
        for k, a in enumerate(result.agents)
    ]
    per_agent = [rows[k :: len(result.agents)] for k in range(len(result.agents))]
    labels = [(r.episode_index, r.instr_id) for r in result.records]
    blocked = int(sum(sum(r.blocked) for r in result.records))
    return {
        "budget": result.budget,
        "split": result.split,
        "agents": list(result.agents),
        "episodes": result.episodes,
        "metrics": result.metrics,
        "messages": message_summary(sent, taken, result.agents, blocked),
        "gate": firing_statistics(steps, result.agents, sent, max_steps),
        "per_episode": per_episode_table(labels, result.agents, per_agent),
        "steps": _jsonable(steps),
        "_result": result,
        **extra,
    }


def message_summary(sent: np.ndarray, steps: np.ndarray, agents: list[str], blocked: int) -> dict[str, Any]:
    """Messages per episode and per step, per agent and for the team (coopvln_env.metrics).

    Args:
        sent: (P, N) transmissions per episode and agent.
        steps: (P, N) actions taken per episode and agent (STOP included).
        agents: the agent ids.
        blocked: sends the env refused for lack of budget.
    """
    if len(sent) == 0:
        zero = {a: 0.0 for a in [*agents, "team"]}
        return {"total": 0, "blocked": blocked, "per_episode": zero, "per_step": dict(zero)}
    comm = {a: communication_metrics(sent[:, k], steps[:, k]) for k, a in enumerate(agents)}
    comm["team"] = communication_metrics(sent.sum(axis=1), steps.sum(axis=1))
    return {
        "total": int(sent.sum()),
        "blocked": blocked,
        "per_episode": {a: c["messages_per_episode"] for a, c in comm.items()},
        "per_step": {a: c["messages_per_step"] for a, c in comm.items()},
    }


def per_episode_table(
    labels: list[tuple[int, str]], agents: list[str], per_agent: list[list[dict[str, float]]]
) -> list[dict[str, Any]]:
    """One entry per episode, in episode-index order: what paired tests need.

    Each entry is ``{"episode_index", "instr_id", "agents": {agent_id: row}}``; a closed-loop
    row holds the VLN suite (``SR`` success, ``OSR`` oracle success, ``NE`` navigation error,
    ``SPL``, ``nDTW``, ``SDTW``, ``CLS``, ``TL``), ``messages`` sent and ``steps`` taken.
    """
    order = np.argsort([ep for ep, _ in labels], kind="stable")
    return [
        {
            "episode_index": int(labels[i][0]),
            "instr_id": labels[i][1],
            "agents": {a: dict(per_agent[k][i]) for k, a in enumerate(agents)},
        }
        for i in order
    ]


def firing_statistics(
    steps: dict[str, np.ndarray] | None, agents: list[str], sent: np.ndarray, max_steps: int
) -> dict[str, Any]:
    """The gate's firing statistics: :func:`agents.analysis.firing_patterns` plus per agent.

    Without per-step records (model-free baselines) only the counts are given.
    """
    p = max(len(sent), 1)
    stats: dict[str, Any] = {
        "sends": int(sent.sum()),
        "messages_per_episode_by_agent": {a: float(sent[:, k].sum() / p) for k, a in enumerate(agents)},
    }
    if steps is None:
        return stats
    stats.update(analysis.firing_patterns({"steps": steps}, max_step=max_steps))
    act = steps["active"]
    snd = steps["send"] & act
    stats["rate_per_step_by_agent"] = {
        a: (snd[:, :, k].sum(axis=0) / np.maximum(act[:, :, k].sum(axis=0), 1)).tolist()
        for k, a in enumerate(agents)
    }
    return stats


def step_table(
    records: list[StepRecord],
    labels: list[tuple[int, str, list[list[int]]]],
    num_agents: int,
    max_steps: int,
) -> dict[str, np.ndarray]:
    """The agent's step records as per-episode arrays (P, T[, N]), rows in episode-index order.

    Each record names its episode by the env's ``episode_index``. Keys: ``episode_index`` and
    ``instr_id`` (P,); ``cosine`` (P, T): cos(h_0(t), h_1(t)) of the agents' GRU states after
    step t, NaN once the episode ended (a finished agent's state stays frozen at its last real
    one, so while the partner goes on the cosine compares with that last state); ``running``
    (P, T): any agent active; ``active``, ``send`` (the env's transmissions), ``eligible``
    (active with budget left), ``confidence`` (max softmax of the moves), ``entropy``,
    ``gate_probability`` (NaN for gates without one): (P, T, N); ``hidden`` (P, T, N, H) when
    recorded. T = max_steps + 1.

    Args:
        records: ``CoopAgent.records`` of the evaluation.
        labels: per episode ``(episode_index, instr_id, sent_steps)`` from the env's records;
            the sends are checked against them.
        num_agents: N.
        max_steps: the env's step cap.
    """
    order = sorted(range(len(labels)), key=lambda i: labels[i][0])
    row = {int(labels[i][0]): r for r, i in enumerate(order)}
    shape = (len(labels), max_steps + 1)
    out = {k: np.full(shape + (num_agents,), np.nan, dtype=np.float32) for k in analysis.STEP_FLOAT_KEYS[1:]}
    out.update({k: np.zeros(shape + (num_agents,), dtype=bool) for k in analysis.STEP_BOOL_KEYS[1:]})
    out["cosine"] = np.full(shape, np.nan, dtype=np.float32)
    out["running"] = np.zeros(shape, dtype=bool)
    owner: dict[int, tuple[int, int]] = {}
    for rec in records:
        for env in range(rec.slot.shape[0]):
            ep = int(rec.episode_index[env])
            if ep < 0:
                raise RuntimeError(
                    "a step record has no episode label: the env's infos never reached the agent"
                )
            if owner.setdefault(ep, (int(rec.slot[env]), env)) != (int(rec.slot[env]), env):
                continue  # a padding env running the same episode again
            t = int(rec.env_step[env])
            if ep in row and t < shape[1] and rec.active[env].any():
                _put(out, row[ep], t, rec, env)
    out["episode_index"] = np.array([labels[i][0] for i in order], dtype=np.int64)
    out["instr_id"] = [labels[i][1] for i in order]
    _check_sends(out, [labels[i][2] for i in order])
    return out


def _put(out: dict[str, np.ndarray], i: int, t: int, rec: StepRecord, env: int) -> None:
    act = rec.active[env]
    sent = rec.transmitted[env] if rec.transmitted is not None else rec.send[env].astype(bool)
    out["cosine"][i, t] = rec.cosine[env]
    out["running"][i, t] = True
    out["active"][i, t] = act
    out["send"][i, t] = sent & act
    out["eligible"][i, t] = rec.eligible[env] & act
    for key, value in (
        ("confidence", rec.confidence),
        ("entropy", rec.entropy),
        ("gate_probability", rec.gate_probability),
    ):
        out[key][i, t] = np.where(act, value[env], np.nan)
    if rec.hidden is not None:
        if "hidden" not in out:
            p, t_max, n = out["active"].shape
            out["hidden"] = np.full((p, t_max, n, rec.hidden.shape[-1]), np.nan, dtype=np.float32)
        out["hidden"][i, t] = rec.hidden[env]


def _check_sends(steps: dict[str, np.ndarray], sent_steps: list[list[list[int]]]) -> None:
    """Recorded sends must be exactly the env's transmissions, step by step.

    Raises RuntimeError: a mismatch is a bug in the labelling, not a user error, so it keeps
    its traceback (the CLI maps only the package's own errors).
    """
    for i, per_agent in enumerate(sent_steps):
        for k, ts in enumerate(per_agent):
            recorded = np.flatnonzero(steps["send"][i, :, k]).tolist()
            if recorded != [t for t in ts if t < steps["send"].shape[1]]:
                raise RuntimeError(
                    f"episode {int(steps['episode_index'][i])}, agent {k}: recorded sends at {recorded}, "
                    f"the env transmitted at {ts}"
                )


def _jsonable(steps: dict[str, Any] | None) -> dict[str, Any] | None:
    """Nested lists with NaN written as None (strict JSON); ``analysis.load_steps`` reads them."""
    if steps is None:
        return None
    out: dict[str, Any] = {}
    for key, value in steps.items():
        if isinstance(value, np.ndarray) and value.dtype.kind == "f":
            out[key] = np.where(np.isfinite(value), value, None).tolist()
        elif isinstance(value, np.ndarray):
            out[key] = value.astype(np.int64 if value.dtype.kind in "iu" else bool).tolist()
        else:
            out[key] = list(value)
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
    from agents.gating import EntropyGate

    res = evaluate_run(world, run_dir, "learned", budget, split, num_envs, seed, **kwargs)
    steps = analysis.load_steps(res["steps"])
    eligible = steps["eligible"]
    rate = float(steps["send"][eligible].mean()) if eligible.any() else 0.0
    ent = steps["entropy"][eligible]
    threshold = EntropyGate().calibrate(ent, rate) if ent.size else 1.0
    return {"rate": rate, "entropy_threshold": float(threshold), "eligible_steps": int(eligible.sum())}


# ------------------------------------------------------------------------- open loop
def evaluate_open_loop(
    world,
    agent: CoopAgent,
    env_options: dict[str, Any],
    *,
    split: str,
    budget: int | None,
    num_envs: int,
    seed: int,
    max_episodes: int | None,
) -> dict[str, Any]:
    """The seed paper's open-loop protocol, for comparison with the closed loop.

    Each agent is teacher-forced along its own reference sub-path ``path[start_k:]``: the env
    executes the gold move (the candidate toward the sub-path's next viewpoint, STOP at its
    end) whatever the agent chose, so it observes the reference path's features, and its state
    advances with the executed move. The move the agent *chose* from each observation is
    scored against the gold move. One gate decision, agent_0's, is used for every agent (an
    agent sends when agent_0's gate fires and it may send itself); ``random`` is
    Bernoulli(:data:`OPEN_LOOP_RANDOM_RATE`). Messages, budget and message controls go through
    the env as in the closed loop.

    It cannot produce real trajectories, so ``metrics`` per agent are: ``action_accuracy``
    (chosen == gold, pooled over the agent's active steps), ``SR_proxy`` (share of episodes
    where every chosen move, the final STOP included, was the gold one: the agent would have
    walked its sub-path and stopped at its goal) and ``steps`` (mean actions per episode).
    """
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    cfg = EnvConfig.from_kwargs(
        **env_options, split=split, budget=budget, autoreset=False, episode_order="sequential"
    )
    episodes = world.episodes(split)
    total = len(episodes) if max_episodes is None else min(max_episodes, len(episodes))
    e = max(1, min(num_envs, total))
    core = VectorCoopVLN(world, num_envs=e, config=cfg, seed=seed)
    tally: list[dict[str, Any]] = []
    for start in range(0, total, e):
        idx = np.arange(start, min(start + e, total))
        padded = np.concatenate([idx, np.full(e - len(idx), idx[-1])])
        tally += _open_loop_batch(world, core, agent, padded)[: len(idx)]
    return _open_loop_summary(tally, agent, list(core.agents), budget, split, cfg.max_steps)


def _open_loop_batch(world, core, agent: CoopAgent, indices: np.ndarray) -> list[dict[str, Any]]:
    """Run one batch teacher-forced; per env: episode, correct/total moves and sends per agent."""
    from coopvln_env.closed_loop import agent_reference

    e, n = core.num_envs, core.num_agents
    refs = [
        [[world.global_node(ep.scan, v) for v in agent_reference(ep, a, n)] for a in range(n)]
        for ep in (core.episodes[int(i)] for i in indices)
    ]
    obs, info = core.reset(options={"episode_indices": indices})
    agent.reset(np.ones(e, dtype=bool))
    agent.observe(info)
    correct, taken, all_right = np.zeros((e, n), int), np.zeros((e, n), int), np.ones((e, n), bool)
    sent: list[list[list[int]]] = [[[] for _ in range(n)] for _ in range(e)]
    t = 0
    while info["active"].any():
        gold = _gold_moves(core, refs, info)
        with torch.no_grad():
            res = agent.forward(obs)
            chosen = agent.choose_moves(res).cpu().numpy().reshape(e, n)
            own = agent.decide_send(res, torch.as_tensor(chosen.reshape(-1), device=agent.device))
            shared = own.reshape(e, n)[:, :1].expand(e, n).reshape(-1) & res.send_mask[:, 1] & res.active
            agent.advance(res, torch.as_tensor(gold.reshape(-1), device=agent.device), shared.long())
        send = shared.long().cpu().numpy().reshape(e, n)
        actions = {"move": gold, "send": send, "message": agent.messages(res, send)}
        active = info["active"]
        obs, _, _, _, info = core.step(actions)
        agent.observe(info)
        hit = (chosen == gold) & active
        correct += hit
        taken += active
        all_right &= hit | ~active
        for env_i, agent_i in zip(*np.nonzero(info["transmitted"])):
            sent[env_i][agent_i].append(t)
        t += 1
    return [
        {
            "episode_index": int(indices[i]),
            "instr_id": core.episodes[int(indices[i])].instr_id,
            "correct": correct[i],
            "steps": taken[i],
            "exact": all_right[i] & _reached_end(refs[i], info["viewpoint"][i]),
            "sent_steps": sent[i],
        }
        for i in range(e)
    ]


def _gold_moves(core, refs: list[list[list[int]]], info: dict[str, np.ndarray]) -> np.ndarray:
    """(E, N) the move toward each agent's next sub-path viewpoint (STOP at the end or when done)."""
    e, n = core.num_envs, core.num_agents
    gold = np.full((e, n), core.STOP, dtype=np.int64)
    for env_i, a in zip(*np.nonzero(info["active"])):
        path, pos = refs[env_i][a], int(info["step"][env_i, a])
        if pos + 1 >= len(path):
            continue
        node = int(info["viewpoint"][env_i, a])
        slots = np.flatnonzero(core.tables.neighbors[node, : core.tables.degree[node]] == path[pos + 1])
        if slots.size == 0:
            raise DataError(
                f"episode {int(info['episode_index'][env_i])}: the reference path leaves viewpoint "
                f"{node} along no edge of the graph"
            )
        gold[env_i, a] = int(slots[0])
    return gold


def _reached_end(refs: list[list[int]], viewpoints: np.ndarray) -> np.ndarray:
    return np.array([int(viewpoints[a]) == path[-1] for a, path in enumerate(refs)])


def _open_loop_summary(
    tally: list[dict[str, Any]], agent: CoopAgent, agents: list[str], budget, split: str, max_steps: int
) -> dict[str, Any]:
    n = len(agents)
    sent = np.array([[len(s) for s in r["sent_steps"]] for r in tally], dtype=np.int64).reshape(-1, n)
    taken = np.array([r["steps"] for r in tally], dtype=np.int64).reshape(-1, n)
    correct = np.array([r["correct"] for r in tally], dtype=np.int64).reshape(-1, n)
    exact = np.array([r["exact"] for r in tally], dtype=float).reshape(-1, n)
    per_agent = [
        [
            {
                "action_accuracy": float(correct[i, k] / taken[i, k]) if taken[i, k] else math.nan,
                "SR_proxy": float(exact[i, k]),
                "messages": int(sent[i, k]),
                "steps": int(taken[i, k]),
            }
            for i in range(len(tally))
        ]
        for k in range(n)
    ]
    metrics = {
        a: {
            "action_accuracy": float(correct[:, k].sum() / max(taken[:, k].sum(), 1)),
            "SR_proxy": float(exact[:, k].mean()) if len(exact) else 0.0,
            "steps": float(taken[:, k].mean()) if len(taken) else 0.0,
        }
        for k, a in enumerate(agents)
    }
    labels = [(r["episode_index"], r["instr_id"], r["sent_steps"]) for r in tally]
    steps = step_table(agent.records, labels, n, max_steps)
    return {
        "budget": budget,
        "split": split,
        "agents": agents,
        "episodes": len(tally),
        "metrics": metrics,
        "messages": message_summary(sent, taken, agents, blocked=0),
        "gate": firing_statistics(steps, agents, sent, max_steps),
        "per_episode": per_episode_table([lab[:2] for lab in labels], agents, per_agent),
        "steps": _jsonable(steps),
    }
