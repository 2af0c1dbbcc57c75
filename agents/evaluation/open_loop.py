"""The seed paper's open-loop protocol, for comparison with the closed loop only.

Each agent is teacher-forced along its own reference sub-path ``path[start_k:]``: the env
executes the gold move (the candidate toward the sub-path's next viewpoint, STOP at its end)
whatever the agent chose, so it observes the reference path's features, and its state advances
with the executed move. The move the agent *chose* from each observation is scored against the
gold move. One gate decision, agent_0's, is used for every agent (an agent sends when agent_0's
gate fires and it may send itself); ``random`` is Bernoulli(:data:`OPEN_LOOP_RANDOM_RATE`).
Messages, budget and message controls go through the env as in the closed loop. Talk rounds
(the env's ``talk_rounds``) are run as in the closed loop (the gold move there is the no-op K)
and are not scored: the agent has no move of its own to choose. With the env's
``finished_can_send`` a finished scout may send too (agent_0's decision, within its own budget).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from agents.agent import CoopAgent, StepResult, finished_senders
from agents.evaluation.records import (
    firing_statistics,
    jsonable,
    message_summary,
    per_episode_table,
    step_table,
)
from coopvln_env.closed_loop import agent_reference, evaluation_core, padded_batches
from coopvln_env.errors import DataError

OPEN_LOOP_RANDOM_RATE = 0.4
"""The seed code's random gate under the open-loop protocol: Bernoulli(0.4) at every step."""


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
    """Run every episode of ``split`` once under the open-loop protocol (the module docstring).

    It cannot produce real trajectories, so ``metrics`` per agent are: ``action_accuracy``
    (chosen == gold, pooled over the agent's active steps), ``SR_proxy`` (share of episodes
    where every chosen move, the final STOP included, was the gold one: the agent would have
    walked its sub-path and stopped at its goal) and ``steps`` (mean actions per episode).
    """
    core, total = evaluation_core(
        world,
        split=split,
        budget=budget,
        num_envs=num_envs,
        seed=seed,
        max_episodes=max_episodes,
        **env_options,
    )
    tally: list[dict[str, Any]] = []
    for idx, padded in padded_batches(total, core.num_envs):
        tally += open_loop_batch(world, core, agent, padded)[: len(idx)]
    return open_loop_summary(
        tally, agent, list(core.agents), budget, split, core.config.max_steps, core.config.talk_rounds
    )


def open_loop_batch(world, core, agent: CoopAgent, indices: np.ndarray) -> list[dict[str, Any]]:
    """Run one batch teacher-forced; per env: episode, correct/total moves and sends per agent."""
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

    def agent_0_decides(result: StepResult, moves: Tensor) -> Tensor:
        own = agent.decide_send(result, moves).reshape(e, n)[:, :1].expand(e, n).reshape(-1)
        return (own & result.send_mask[:, 1] & (result.active | finished_senders(result))).long()

    while info["active"].any():
        gold = _gold_moves(core, refs, info)
        talking = np.asarray(obs["talk_round"]).reshape(e, n).astype(bool) if "talk_round" in obs else None
        if talking is not None:
            gold[talking] = core.STOP  # K: the talk round's no-op
        with torch.no_grad():
            step = agent.decide(obs, choose_send=agent_0_decides)
            chosen = step.moves.cpu().numpy().reshape(e, n)
            agent.advance(step.result, torch.as_tensor(gold.reshape(-1), device=agent.device), step.sends)
        send = step.sends.cpu().numpy().reshape(e, n)
        actions = {"move": gold, "send": send, "message": agent.messages(step.result, send)}
        active = info["active"] if talking is None else info["active"] & ~talking  # scored moves
        if step.to is not None:  # addressing="direct": the agent's recipients
            actions["to"] = (step.to.detach() > 0.5).cpu().numpy().reshape(e, n, n).astype(np.int8)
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


def open_loop_summary(
    tally: list[dict[str, Any]],
    agent: CoopAgent,
    agents: list[str],
    budget,
    split: str,
    max_steps: int,
    talk_rounds: int = 0,
) -> dict[str, Any]:
    """The open-loop output of :func:`evaluate_open_loop` from the batches' tallies."""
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
    steps = step_table(agent.records, labels, n, max_steps, talk_rounds)
    return {
        "budget": budget,
        "split": split,
        "agents": agents,
        "episodes": len(tally),
        "metrics": metrics,
        "messages": message_summary(sent, taken, agents, blocked=0),
        "gate": firing_statistics(steps, agents, sent, max_steps),
        "per_episode": per_episode_table([lab[:2] for lab in labels], agents, per_agent),
        "steps": jsonable(steps),
    }
