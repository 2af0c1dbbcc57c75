"""The per-step records of an evaluation, and the tables built from them.

:func:`step_table` turns the agent's :class:`~agents.agent.StepRecord` list into per-episode
arrays (P, T[, N]) in episode-index order, checked step by step against the env's own
transmissions; :func:`per_episode_table`, :func:`message_summary` and
:func:`firing_statistics` are the other blocks of an evaluation's output; :func:`jsonable`
writes the step arrays as strict JSON (``agents.analysis.load_steps`` reads them back).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents import analysis
from agents.agent import StepRecord
from coopvln_env.metrics import communication_metrics


def step_table(
    records: list[StepRecord],
    labels: list[tuple[int, str, list[list[int]]]],
    num_agents: int,
    max_steps: int,
    talk_rounds: int = 0,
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

    Moves are indexed from 0 whatever the env's ``talk_rounds`` R: t is the move index (the env's
    loop step minus R). With R > 0 the talk rounds are tables apart, (P, R, N): ``talk_send``
    (the env's transmissions), ``talk_eligible`` and ``talk_gate_probability``.

    Finished agents that may still send (the env's ``finished_can_send``: their ``eligible``
    records) count as able to send: their transmissions are in ``send`` though they are not
    ``active`` (by default a finished agent's send mask is closed, so this adds nothing).

    An episode the env runs twice at once (the padding envs of a last, short batch) is recorded
    once, from the lowest env index, which is the real one.

    Args:
        records: ``CoopAgent.records`` of the evaluation.
        labels: per episode ``(episode_index, instr_id, sent_steps)`` from the env's records;
            the sends are checked against them.
        num_agents: N.
        max_steps: the env's step cap.
        talk_rounds: the env's ``talk_rounds`` R (0: none).
    """
    order = sorted(range(len(labels)), key=lambda i: labels[i][0])
    row = {int(labels[i][0]): r for r, i in enumerate(order)}
    shape = (len(labels), max_steps + 1)
    out = {k: np.full(shape + (num_agents,), np.nan, dtype=np.float32) for k in analysis.STEP_FLOAT_KEYS[1:]}
    out.update({k: np.zeros(shape + (num_agents,), dtype=bool) for k in analysis.STEP_BOOL_KEYS[1:]})
    out["cosine"] = np.full(shape, np.nan, dtype=np.float32)
    out["running"] = np.zeros(shape, dtype=bool)
    if talk_rounds:
        talk_shape = (len(labels), talk_rounds, num_agents)
        out["talk_send"] = np.zeros(talk_shape, dtype=bool)
        out["talk_eligible"] = np.zeros(talk_shape, dtype=bool)
        out["talk_gate_probability"] = np.full(talk_shape, np.nan, dtype=np.float32)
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
            t = int(rec.env_step[env]) - talk_rounds
            if ep not in row or not rec.active[env].any():
                continue
            if t < 0:
                _put_talk(out, row[ep], t + talk_rounds, rec, env)
            elif t < shape[1]:
                _put(out, row[ep], t, rec, env)
    out["episode_index"] = np.array([labels[i][0] for i in order], dtype=np.int64)
    out["instr_id"] = [labels[i][1] for i in order]
    _check_sends(out, [labels[i][2] for i in order], talk_rounds)
    return out


def _sent(rec: StepRecord, env: int) -> np.ndarray:
    return rec.transmitted[env] if rec.transmitted is not None else rec.send[env].astype(bool)


def _put_talk(out: dict[str, np.ndarray], i: int, r: int, rec: StepRecord, env: int) -> None:
    act = rec.active[env]
    out["talk_send"][i, r] = _sent(rec, env) & act
    out["talk_eligible"][i, r] = rec.eligible[env] & act
    out["talk_gate_probability"][i, r] = np.where(act, rec.gate_probability[env], np.nan)


def _put(out: dict[str, np.ndarray], i: int, t: int, rec: StepRecord, env: int) -> None:
    act = rec.active[env]
    may_send = act | rec.eligible[env]  # active, or a finished scout the env lets send
    out["cosine"][i, t] = rec.cosine[env]
    out["running"][i, t] = True
    out["active"][i, t] = act
    out["send"][i, t] = _sent(rec, env) & may_send
    out["eligible"][i, t] = rec.eligible[env] & may_send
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


def _check_sends(
    steps: dict[str, np.ndarray], sent_steps: list[list[list[int]]], talk_rounds: int = 0
) -> None:
    """Recorded sends must be exactly the env's transmissions, step by step.

    ``sent_steps`` count the env's loop steps (talk rounds first); the records index moves from 0.

    Raises RuntimeError: a mismatch is a bug in the labelling, not a user error, so it keeps
    its traceback (the CLI maps only the package's own errors).
    """
    for i, per_agent in enumerate(sent_steps):
        for k, ts in enumerate(per_agent):
            recorded = np.flatnonzero(steps["send"][i, :, k]).tolist()
            if talk_rounds:
                recorded = np.flatnonzero(steps["talk_send"][i, :, k]).tolist() + [
                    t + talk_rounds for t in recorded
                ]
            if recorded != [t for t in ts if t < steps["send"].shape[1] + talk_rounds]:
                raise RuntimeError(
                    f"episode {int(steps['episode_index'][i])}, agent {k}: recorded sends at {recorded}, "
                    f"the env transmitted at {ts}"
                )


def jsonable(steps: dict[str, Any] | None) -> dict[str, Any] | None:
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


def firing_statistics(
    steps: dict[str, np.ndarray] | None, agents: list[str], sent: np.ndarray, max_steps: int
) -> dict[str, Any]:
    """The gate's firing statistics: :func:`agents.analysis.firing_patterns` plus per agent.

    ``sends`` and ``messages_per_episode_by_agent`` count every transmission (talk rounds too);
    the per-step rates index moves (talk rounds: ``talk_*`` of ``firing_patterns``). Without
    per-step records (model-free baselines) only the counts are given.
    """
    p = max(len(sent), 1)
    stats: dict[str, Any] = {
        "sends": int(sent.sum()),
        "messages_per_episode_by_agent": {a: float(sent[:, k].sum() / p) for k, a in enumerate(agents)},
    }
    if steps is None:
        return stats
    stats.update(analysis.firing_patterns({"steps": steps}, max_step=max_steps))
    live, snd = analysis.may_send(steps), steps["send"]
    stats["rate_per_step_by_agent"] = {
        a: analysis.firing_rate_by_step(snd[:, :, k], live[:, :, k]).tolist() for k, a in enumerate(agents)
    }
    return stats
