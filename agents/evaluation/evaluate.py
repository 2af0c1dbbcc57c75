"""The entry point: :func:`evaluate_run`, and the closed-loop protocol it runs by default."""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.agent import CoopAgent
from agents.evaluation.matching import match_rates
from agents.evaluation.open_loop import OPEN_LOOP_RANDOM_RATE, evaluate_open_loop
from agents.evaluation.records import (
    firing_statistics,
    jsonable,
    message_summary,
    per_episode_table,
    step_table,
)
from agents.evaluation.runs import MODEL_FREE, LoadedRun, build_gate, load_run, policy_names
from agents.options import MESSAGE_CONTROLS, PROTOCOLS
from agents.training.config import TrainConfig
from coopvln_env import closed_loop
from coopvln_env.errors import ConfigError
from coopvln_env.metrics import messages_per_episode

logger = logging.getLogger(__name__)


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
    rate: float | Sequence[float] | None = None,
    threshold: float | None = None,
    out_dir: str | Path | None = None,
    threads: int | None = None,
) -> dict[str, Any]:
    """Evaluate a trained run with gate ``policy`` at ``budget`` on every episode of ``split``.

    ``threads``: torch CPU threads while evaluating (None: the run's ``TrainConfig.threads``).

    Args:
        world: the loaded World the run was trained on.
        run_dir: the run directory of :func:`agents.training.train`.
        policy: a gate name (:func:`agents.gating.gate_names`) or a model-free baseline
            (``"stop"``, ``"random-walk"``; ``run_dir`` is then only used for the env options).
        budget: transmissions per agent and episode (None = unlimited).
        split: the split to evaluate.
        num_envs: episodes stepped together.
        seed: env seed, and the seed of random gates, random walks and message controls.
        protocol: ``"closed-loop"`` (default) or ``"open-loop"`` (:mod:`agents.evaluation.open_loop`).
        message_control: None (real messages), ``"shuffled"`` (every sent message replaced by a
            real one from another episode of this evaluation) or ``"noise"`` (Gaussian noise
            with the per-dimension mean and std of real messages); sends, and so the budget
            the env enforces, are unchanged (``agents.agent.MessageControl``).
        max_episodes: only the first episodes of the split (smoke tests).
        device: torch device.
        include_steps: also return ``"steps"`` (default; model-based policies only).
        record_hidden: with ``include_steps``, also every hidden state (large).
        rate: the random gates' firing rate, one or one per agent. Default for ``random`` in
            closed loop: matched per agent on this split and budget to the run's trained gate
            (:mod:`agents.evaluation.matching`; the output's ``"matching"`` says how); under the
            open-loop protocol :data:`OPEN_LOOP_RANDOM_RATE`; for ``random@team`` the run's
            team rate on train (``gate_stats.json``).
        threshold: override the entropy gate's threshold (default: the run's calibration).
        out_dir: also write the returned dict as ``eval_{policy}_{split}_B{budget}.json``
            (closed loop: and one R2R submission file per agent, ``{split}_{agent}.json``).

    Returns:
        ``policy, budget, split, protocol, message_control, checkpoint, episodes, agents``;
        ``metrics`` {agent_id: {TL, NE, SR, OSR, SPL, nDTW, SDTW, CLS}} (open loop:
        {action_accuracy, SR_proxy, steps}); ``messages`` {total, blocked, per_episode,
        per_step: {agent_id | "team": float}}; ``gate`` (firing statistics,
        :func:`agents.analysis.firing_patterns` plus per-agent rates); ``per_episode`` (see
        :func:`~agents.evaluation.records.per_episode_table`); ``steps`` (see
        :func:`~agents.evaluation.records.step_table`; None for model-free); ``matching``
        (matched ``random`` only: rates, targets and realised messages per agent).
    """
    _check_options(policy, protocol, message_control)
    config = TrainConfig.load(Path(run_dir) / "config.json")
    # The run's env (its variant too): an env other than the one it was trained in is another task.
    env_options = config.env_options()
    common = dict(split=split, budget=budget, num_envs=num_envs, seed=seed, max_episodes=max_episodes)
    if policy in MODEL_FREE:
        out = _evaluate_model_free(world, policy, env_options, **common)
    else:
        with _torch_threads(config.threads if threads is None else threads):
            run = load_run(run_dir, world, device=device)
            record = "full" if record_hidden else "summary"

            def agent(gate_rate: float | Sequence[float] | None) -> CoopAgent:
                gate = build_gate(run, policy, budget, seed=seed, rate=gate_rate, threshold=threshold)
                return CoopAgent(
                    run.backbone, gate, greedy=True, seed=seed, record=record, message_control=message_control
                )

            if protocol == "open-loop":
                rate = OPEN_LOOP_RANDOM_RATE if policy == "random" and rate is None else rate
                out = evaluate_open_loop(world, agent(rate), env_options, **common)
            elif policy == "random" and rate is None:
                out = _evaluate_matched_random(world, run, agent, env_options, common)
            else:
                out = _evaluate_closed_loop(world, agent(rate), env_options, **common)
            out["checkpoint"] = run.checkpoint
    out = {"policy": policy, "protocol": protocol, "message_control": message_control, **out}
    result = out.pop("_result", None)
    if not include_steps:
        out.pop("steps", None)
    if out_dir is not None:
        _write(out, result, world, Path(out_dir))
    return out


@contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _evaluate_matched_random(world, run: LoadedRun, agent, env_options: dict, common: dict) -> dict[str, Any]:
    """``random`` matched per agent on the evaluated split: the run's trained gate first, then
    the random gate at rates iterated until each agent sends as many messages per episode.

    The trained gate is evaluated here, with the same episodes, seed and batching as its own
    evaluation (so a benchmark cell of ``random`` needs no other cell); its messages per active
    step are the first rates (:func:`agents.evaluation.matching.match_rates`).
    """
    trained = CoopAgent(
        run.backbone,
        build_gate(run, run.config.gate_kind, common["budget"], seed=common["seed"]),
        greedy=True,
    )
    reference = closed_loop.evaluate_policy(world, trained, **common, **env_options)
    sent, taken = _sent_and_taken(reference)
    target = np.array([messages_per_episode(sent[:, k]) for k in range(sent.shape[1])])
    start = sent.sum(axis=0) / np.maximum(taken.sum(axis=0), 1)

    def measure(rates: tuple[float, ...]) -> tuple[dict[str, Any], np.ndarray]:
        out = _evaluate_closed_loop(world, agent(rates), env_options, **common)
        return out, np.array([out["messages"]["per_episode"][a] for a in out["agents"]])

    matching = match_rates(measure, target, start, episodes=len(sent))
    out = matching.result
    out["matching"] = {"target_policy": run.config.gate_kind, **matching.to_json(out["agents"])}
    logger.info(
        "random matched per agent on %s at B=%s in %d rounds: rates %s, messages/episode %s (target %s)",
        common["split"],
        common["budget"],
        matching.rounds,
        matching.rates,
        matching.realised,
        matching.target,
    )
    return out


def _sent_and_taken(result: closed_loop.EvaluationResult) -> tuple[np.ndarray, np.ndarray]:
    """(P, N) transmissions and actions per episode and agent of a closed-loop result."""
    sent = np.array([[len(s) for s in r.sent_steps] for r in result.records], dtype=np.int64)
    taken = np.array([r.steps for r in result.records], dtype=np.int64)
    n = len(result.agents)
    return sent.reshape(-1, n), taken.reshape(-1, n)


def _write(out: dict[str, Any], result, world, out_dir: Path) -> None:
    from agents.training.checkpoint import atomic_write_json

    if result is not None:
        out["trajectory_files"] = [str(p) for p in closed_loop.write_trajectories(result, world, out_dir)]
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out_dir / f"eval_{out['policy']}_{out['split']}_B{out['budget']}.json", out)


def _evaluate_model_free(world, policy: str, env_options: dict, **common: Any) -> dict[str, Any]:
    factory = closed_loop.MODEL_FREE_POLICIES[policy]
    baseline = factory() if policy == "stop" else factory(seed=common["seed"])
    result = closed_loop.evaluate_policy(world, baseline, **common, **env_options)
    return _closed_loop_summary(result, None, env_options["max_steps"], checkpoint=None)


def _evaluate_closed_loop(world, agent: CoopAgent, env_options: dict, **common: Any) -> dict[str, Any]:
    result = closed_loop.evaluate_policy(world, agent, **common, **env_options)
    labels = [(r.episode_index, r.instr_id, r.sent_steps) for r in result.records]
    steps = step_table(
        agent.records, labels, len(result.agents), env_options["max_steps"], env_options.get("talk_rounds", 0)
    )
    return _closed_loop_summary(result, steps, env_options["max_steps"])


def _closed_loop_summary(result, steps: dict | None, max_steps: int, **extra: Any) -> dict[str, Any]:
    sent, taken = _sent_and_taken(result)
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
        "steps": jsonable(steps),
        "_result": result,
        **extra,
    }
