"""Closed-loop evaluation of a batched policy on every episode of a split.

Each agent observes what its own moves lead to: actions are chosen from the observation the
env returns after the previous action, never from a replay of the reference path. Metrics
(VLN-CONVENTIONS section 4) are computed per agent against that agent's own sub-path
``path[start_k:]``; agent_0's sub-path is the full reference path, the paper's primary number.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.data.episodes import Episode, agent_start_indices
from coopvln_env.graph.geometry import VIEW_ELEVATIONS, VIEW_HEADINGS
from coopvln_env.metrics import aggregate, communication_by_agent, episode_metrics, write_submission
from coopvln_env.worlds import World


class BatchedPolicy(Protocol):
    """What :func:`evaluate_policy` drives: one decision for every agent of every env."""

    def reset(self, env_mask: np.ndarray) -> None:
        """(E,) bool: these envs start a new episode (clear recurrent state there)."""

    def act(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Batched actions ``{"move": (E, N), "send": (E, N)[, "message": (E, N, M)]}``."""


def silent_message(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The ``message`` action field of a policy that never sends, shaped after ``obs``: zeros of
    the float inbox's shape, or token id 0 per token (``message_source="token"``); none with
    ``message_source="observation"``."""
    if "message" in obs:
        return {"message": np.zeros(obs["message"].shape, dtype=np.float32)}
    if "message_ids" in obs:  # (E, N, N-1, T): T ids per agent
        e, n = obs["message_ids"].shape[:2]
        return {"message": np.zeros((e, n, obs["message_ids"].shape[-1]), dtype=np.int64)}
    return {}


class StopPolicy:
    """Never moves: STOP at the first step (the standard lower bound)."""

    def reset(self, env_mask: np.ndarray) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        e, n, k1 = obs["move_mask"].shape
        out = {"move": np.full((e, n), k1 - 1, dtype=np.int64), "send": np.zeros((e, n), dtype=np.int64)}
        out.update(silent_message(obs))
        return out


class RandomWalkPolicy:
    """A model-free random walk: uniform over the legal moves (candidates and STOP); never sends. Seeded.

    Not to be confused with the ``random`` gate of ``agents`` (a trained navigator whose sends
    fire at random at a matched rate).
    """

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, env_mask: np.ndarray) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        mask = obs["move_mask"].astype(np.float64)
        u = self.rng.random(mask.shape) * mask
        e, n = mask.shape[:2]
        out = {"move": u.argmax(axis=-1).astype(np.int64), "send": np.zeros((e, n), dtype=np.int64)}
        out.update(silent_message(obs))
        return out


MODEL_FREE_POLICIES = {"stop": StopPolicy, "random-walk": RandomWalkPolicy}
"""The policies ``coopvln eval`` runs without a trained model, by CLI name."""


@dataclass
class EpisodeRecord:
    """What happened to every agent in one episode."""

    instr_id: str
    episode_index: int
    trajectories: list[list[int]]  # per agent: global node ids, one per viewpoint change
    view_indices: list[list[int]]  # per agent: view index at each trajectory entry
    sent_steps: list[list[int]]  # per agent: step indices (0-based) at which a message was transmitted
    steps: list[int]  # per agent: moves made (STOP included)
    blocked: list[int]  # per agent: sends refused for lack of budget


@dataclass
class EvaluationResult:
    """Metrics and records of one closed-loop evaluation."""

    split: str
    agents: list[str]
    budget: int | None
    metrics: dict[str, dict[str, float]]
    episodes: int
    messages: dict[str, object]
    records: list[EpisodeRecord] = field(repr=False)
    per_episode: list[dict[str, dict[str, float]]] = field(repr=False)

    def to_json(self) -> dict:
        """The JSON layout printed by ``coopvln eval --json``."""
        return {
            "split": self.split,
            "budget": self.budget,
            "episodes": self.episodes,
            "metrics": self.metrics,
            "messages": self.messages,
        }


def evaluate_policy(
    world: World,
    policy: BatchedPolicy,
    *,
    split: str = "val_unseen",
    budget: int | None = 3,
    num_envs: int = 64,
    seed: int = 0,
    max_episodes: int | None = None,
    **env_options,
) -> EvaluationResult:
    """Run every episode of ``split`` once, closed loop, and score each agent.

    Args:
        world: a loaded World.
        policy: a BatchedPolicy (e.g. ``agents.CoopAgent`` or :class:`RandomWalkPolicy`).
        split: episode split.
        budget: transmissions per agent per episode (None: unlimited).
        num_envs: episodes stepped together.
        seed: env seed.
        max_episodes: evaluate only the first ``max_episodes`` episodes (smoke tests).
        **env_options: further :class:`EnvConfig` fields (num_agents, max_steps, ...).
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
    episodes = core.episodes
    e, n = core.num_envs, core.num_agents
    records: list[EpisodeRecord] = []
    for idx, padded in padded_batches(total, e):
        valid = len(idx)
        obs, info = core.reset(options={"episode_indices": padded})
        policy.reset(np.ones(e, dtype=bool))
        _tell(policy, info)
        traj = [[[int(v)] for v in row] for row in info["viewpoint"]]
        views = [[[int(v)] for v in row] for row in info["view_index"]]
        sent = [[[] for _ in range(n)] for _ in range(e)]
        blocked = np.zeros((e, n), dtype=np.int64)
        t = 0
        while info["active"].any():
            actions = policy.act(obs)
            obs, _, _, _, info = core.step(actions)
            _tell(policy, info)
            vp, vi, tx = info["viewpoint"], info["view_index"], info["transmitted"]
            blocked += info["send_blocked"]
            for env_i, agent_i in zip(*np.nonzero(tx)):
                sent[env_i][agent_i].append(t)
            for env_i in range(valid):
                for a in range(n):
                    if vp[env_i, a] != traj[env_i][a][-1]:
                        traj[env_i][a].append(int(vp[env_i, a]))
                        views[env_i][a].append(int(vi[env_i, a]))
            t += 1
        steps = info["step"]
        for env_i in range(valid):
            ep_i = int(idx[env_i])
            records.append(
                EpisodeRecord(
                    instr_id=episodes[ep_i].instr_id,
                    episode_index=ep_i,
                    trajectories=traj[env_i],
                    view_indices=views[env_i],
                    sent_steps=sent[env_i],
                    steps=[int(s) for s in steps[env_i]],
                    blocked=[int(b) for b in blocked[env_i]],
                )
            )
    return _score(world, core, records, split, budget)


def evaluation_core(
    world: World,
    *,
    split: str,
    budget: int | None,
    num_envs: int,
    seed: int,
    max_episodes: int | None = None,
    **env_options,
) -> tuple[VectorCoopVLN, int]:
    """The core an evaluation steps, and how many episodes of ``split`` it runs.

    Episodes are started explicitly, in split order (``autoreset=False``,
    ``episode_order="sequential"``), E = min(``num_envs``, episodes) at a time; both protocols
    of ``agents.evaluation`` run on it through :func:`padded_batches`.
    """
    cfg = EnvConfig.from_kwargs(
        **env_options, split=split, budget=budget, autoreset=False, episode_order="sequential"
    )
    available = len(world.episodes(split))
    total = available if max_episodes is None else min(max_episodes, available)
    core = VectorCoopVLN(world, num_envs=max(1, min(num_envs, total)), config=cfg, seed=seed)
    return core, total


def padded_batches(total: int, num_envs: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``(indices, padded)`` of each batch of the first ``total`` episodes, E = ``num_envs`` at a time.

    ``padded`` (E,) is what the core resets to: the last, short batch repeats its last episode in
    the spare envs, whose results the caller drops (only ``indices`` are real).
    """
    for start in range(0, total, num_envs):
        idx = np.arange(start, min(start + num_envs, total))
        yield idx, np.concatenate([idx, np.full(num_envs - len(idx), idx[-1])])


def _tell(policy: BatchedPolicy, info: dict[str, np.ndarray]) -> None:
    """Hand the env's infos to a policy with the optional ``observe(infos)`` hook.

    A policy that records per-step data labels it with ``infos["episode_index"]`` (and the
    env's own ``transmitted``) this way, instead of inferring episodes from batch order.
    """
    observe = getattr(policy, "observe", None)
    if observe is not None:
        observe(info)


def agent_reference(episode: Episode, agent: int, num_agents: int) -> tuple[str, ...]:
    """Agent ``agent``'s own reference sub-path ``path[floor(k*T/N):]``."""
    return episode.path[agent_start_indices(len(episode.path), num_agents)[agent] :]


def _score(
    world: World, core: VectorCoopVLN, records: list[EpisodeRecord], split: str, budget: int | None
) -> EvaluationResult:
    n = core.num_agents
    episodes = core.episodes
    per_episode = []
    for rec in records:
        ep = episodes[rec.episode_index]
        g = world.graphs[ep.scan]
        off = world.node_offset[ep.scan]
        row = {}
        for a in range(n):
            ref = [g.index[v] for v in agent_reference(ep, a, n)]
            pred = [v - off for v in rec.trajectories[a]]
            row[core.agents[a]] = episode_metrics(pred, ref, g.distances)
        per_episode.append(row)
    metrics = {a: aggregate([row[a] for row in per_episode]) for a in core.agents}
    sent = np.array([[len(s) for s in r.sent_steps] for r in records]).reshape(-1, n)
    steps = np.array([r.steps for r in records]).reshape(-1, n)
    messages = {
        **communication_by_agent(sent, steps, core.agents),
        "blocked": int(sum(sum(r.blocked) for r in records)),
    }
    return EvaluationResult(
        split=split,
        agents=list(core.agents),
        budget=budget,
        metrics=metrics,
        episodes=len(records),
        messages=messages,
        records=records,
        per_episode=per_episode,
    )


def write_trajectories(result: EvaluationResult, world: World, out_dir: str | Path) -> list[Path]:
    """One R2R submission file per agent: ``{out_dir}/{split}_{agent}.json``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for a, agent in enumerate(result.agents):
        entries = []
        for rec in result.records:
            traj = []
            for node, view in zip(rec.trajectories[a], rec.view_indices[a]):
                traj.append(
                    [world.viewpoint_names[node], float(VIEW_HEADINGS[view]), float(VIEW_ELEVATIONS[view])]
                )
            entries.append({"instr_id": rec.instr_id, "trajectory": traj})
        paths.append(write_submission(out_dir / f"{result.split}_{agent}.json", entries))
    return paths


def agent_episodes(world: World, split: str, agent: int, num_agents: int) -> list[Episode]:
    """The split's episodes with each path cut to ``agent``'s sub-path, for offline scoring."""
    return [
        dataclasses.replace(ep, path=agent_reference(ep, agent, num_agents)) for ep in world.episodes(split)
    ]
