"""The paper's analyses on evaluation outputs: firing patterns, confidence, alignment, tests.

Inputs are the dictionaries :func:`agents.evaluation.evaluate_run` returns (or their
``"steps"`` part, as arrays or as the JSON lists with None for NaN), so analyses read results,
never a live env. Every comparison is paired by the env's episode index. Every test result
names its test under ``"test"``.

Step indices are 0-based (step t is the agent's t-th action) except ``Gate@t``, which is
1-based as in the paper's Table 4 (Gate@1 is the firing rate at the first action, t = 0).
With the env's ``talk_rounds`` the steps index moves as without them (t = 0 is the first move)
and the talk rounds are apart (``talk_send`` / ``talk_eligible`` (P, R, N), and the ``talk_*``
entries of :func:`firing_patterns`).

An agent "may send" at a step when it is active or eligible (:func:`may_send`): with the env's
``finished_can_send`` a finished scout with budget left is eligible, so its sends count in the
firing statistics; by default eligible agents are active ones and nothing changes.

Hidden-state alignment (Section 5.4): at every step t of an episode, the cosine similarity of
agent_0's and agent_1's GRU hidden states h(t) (a finished agent's state stays frozen at its
last real one). Delta_t = mean over episodes of [cos_policy(t) - cos_none(t)], on the same
episodes, over the steps that both runs reached (the episode still running in both); the
cumulative gain is sum_t Delta_t.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy import stats as sps

from coopvln_env.errors import MetricsInputError

STEP_FLOAT_KEYS = ("cosine", "confidence", "entropy", "gate_probability")
STEP_BOOL_KEYS = ("running", "active", "send", "eligible")
TALK_FLOAT_KEYS = ("talk_gate_probability",)
TALK_BOOL_KEYS = ("talk_send", "talk_eligible")
EARLY, MID = (0, 2), (3, 6)
PAIRED_T = "paired t-test (scipy.stats.ttest_rel)"
WELCH_T = "Welch's t-test (scipy.stats.ttest_ind, equal_var=False)"
MCNEMAR = "McNemar's exact test (scipy.stats.binomtest on discordant pairs, p=0.5, two-sided)"


def load_steps(steps: Mapping[str, Any]) -> dict[str, Any]:
    """The arrays of a ``"steps"`` dict (as returned, or read back from JSON)."""
    out: dict[str, Any] = {}
    for key, value in steps.items():
        if key in STEP_FLOAT_KEYS or key in TALK_FLOAT_KEYS or key == "hidden":
            out[key] = np.array(value, dtype=np.float64)
        elif key in STEP_BOOL_KEYS or key in TALK_BOOL_KEYS:
            out[key] = np.array(value, dtype=bool)
        elif key == "episode_index":
            out[key] = np.array(value, dtype=np.int64)
        else:
            out[key] = list(value)
    return out


def _steps(result: Mapping[str, Any]) -> dict[str, Any]:
    steps = result.get("steps", result)
    if steps is None or "cosine" not in steps:
        raise MetricsInputError("need per-step records: evaluate_run(...)['steps'] of a model-based policy")
    return load_steps(steps)


def _paired(a: Mapping[str, Any], b: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of the episodes present in both runs, in episode-index order."""
    ia = {int(e): i for i, e in enumerate(a["episode_index"])}
    ib = {int(e): i for i, e in enumerate(b["episode_index"])}
    common = sorted(set(ia) & set(ib))
    if not common:
        raise MetricsInputError("the two runs share no episode (evaluate them on the same split)")
    return np.array([ia[e] for e in common]), np.array([ib[e] for e in common])


def paired_ttest(a: Any, b: Any) -> dict[str, Any]:
    """Paired t-test of a vs b across episodes (pairs with a NaN are dropped).

    Returns:
        ``{"test", "t", "p", "n", "mean_diff"}``; t and p are NaN with fewer than two pairs or
        constant differences (e.g. identical runs).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    n = int(ok.sum())
    diff = float(np.mean(a - b)) if n else math.nan
    out = {"test": PAIRED_T, "t": math.nan, "p": math.nan, "n": n, "mean_diff": diff}
    if n >= 2 and not np.allclose(a - b, (a - b)[0], rtol=0.0, atol=0.0):
        res = quiet_test(sps.ttest_rel, a, b)
        out.update(t=float(res.statistic), p=float(res.pvalue))
    return out


def quiet_test(test: Any, *args: Any, **kwargs: Any) -> Any:
    """Run a scipy test without its "precision loss" warning on nearly identical samples.

    Such samples are common here (a gate that changes nothing gives equal SRs up to rounding);
    the p-value is then meaningless but harmless, and the warning would flood every log.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Precision loss occurred", category=RuntimeWarning)
        return test(*args, **kwargs)


def welch_ttest(a: Any, b: Any) -> dict[str, Any]:
    """Welch's t-test of two unpaired samples (NaN dropped): ``{"test", "t", "p", "n_a", "n_b"}``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    out = {"test": WELCH_T, "t": math.nan, "p": math.nan, "n_a": len(a), "n_b": len(b)}
    if len(a) >= 2 and len(b) >= 2:
        res = quiet_test(sps.ttest_ind, a, b, equal_var=False)
        out.update(t=float(res.statistic), p=float(res.pvalue))
    return out


def _mean(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else None


# ------------------------------------------------------------------ firing patterns
def may_send(steps: Mapping[str, Any]) -> np.ndarray:
    """(P, T, N) bool: the agent-steps that may send: active, or eligible (a finished scout)."""
    return np.asarray(steps["active"], dtype=bool) | np.asarray(steps["eligible"], dtype=bool)


def firing_rate_by_step(send: Any, active: Any, among: Any | None = None) -> np.ndarray:
    """The firing rate at each step index t (0-based): sends by active agents at t / agent-steps at t.

    The one home of the per-step firing rate (Table 2's rates, the Gate@t of Table 4, the
    benchmark report's Gate@t): every other place calls this.

    Args:
        send: (P, T, ...) send decisions (bool or 0/1) per episode, step and (optionally) agent.
        active: the same shape: whether the agent was still acting at that step (a send by an
            inactive agent is not counted).
        among: the same shape: the agent-steps of the denominator (default ``active``; e.g. the
            eligible ones, active with budget left).

    Returns:
        (T,) float64 rates, pooled over episodes and the trailing axes (0 where the denominator
        is empty); pass one agent's columns for that agent's rate.
    """
    snd, act = np.asarray(send).astype(bool), np.asarray(active).astype(bool)
    den = act if among is None else np.asarray(among).astype(bool)
    if snd.shape != act.shape or den.shape != act.shape or snd.ndim < 2:
        raise MetricsInputError(
            f"send, active and among must share a (P, T, ...) shape, got {snd.shape}, {act.shape} "
            f"and {den.shape}"
        )
    axes = (0, *range(2, snd.ndim))
    return (snd & act).sum(axis=axes) / np.maximum(den.sum(axis=axes), 1)


def firing_patterns(result: Mapping[str, Any], max_step: int | None = None) -> dict[str, Any]:
    """Firing statistics of one evaluation (Table 2 and the Gate@t of Table 4).

    Returns:
        ``sends``; ``share_steps_0_2`` / ``share_steps_3_6`` / ``share_steps_7_plus`` (shares
        of all sends); ``rate_per_step`` (0-based t: sends / active agent-steps,
        :func:`firing_rate_by_step`); ``gate_at`` {"1": ..} and ``gate_at_eligible`` (1-based:
        sends / active, and sends / eligible agent-steps); ``active_per_step``; ``firing_rate``
        and ``firing_rate_eligible``; ``messages_per_episode``; mean ``confidence`` /
        ``entropy`` at send and no-send (all active no-send steps; see
        :func:`confidence_at_send`). Rates count the agent-steps that may send
        (:func:`may_send`: the active ones by default).

        With talk rounds the per-step entries (``rate_per_step``, ``gate_at*``,
        ``active_per_step``, confidence, entropy) index moves, and the talk rounds are apart:
        ``talk_sends``, ``share_talk_rounds``, ``talk_rate_per_round`` and
        ``talk_rate_eligible_per_round`` (per round r, 0-based); the totals (``sends``, the
        shares' denominator, ``firing_rate*``, ``messages_per_episode``) count both.
    """
    s = _steps(result)
    t_max = s["active"].shape[1] if max_step is None else min(s["active"].shape[1], max_step + 1)
    act, elig = may_send(s)[:, :t_max], s["eligible"][:, :t_max]
    snd = s["send"][:, :t_max] & act
    talk = _talk_patterns(s) if "talk_send" in s else {}
    talk_steps, talk_eligible = (s["talk_send"].size, int(s["talk_eligible"].sum())) if talk else (0, 0)
    total = int(snd.sum()) + talk.get("talk_sends", 0)
    per_t = snd.sum(axis=(0, 2))

    def share(lo: int, hi: int | None) -> float:
        return float(per_t[lo : (hi + 1 if hi is not None else None)].sum() / total) if total else 0.0

    if talk:
        talk["share_talk_rounds"] = talk["talk_sends"] / total if total else 0.0
    rate = firing_rate_by_step(snd, act).tolist()
    rate_eligible = firing_rate_by_step(snd, act, among=elig).tolist()
    conf, ent = s["confidence"][:, :t_max], s["entropy"][:, :t_max]
    silent = s["active"][:, :t_max] & ~snd
    return {
        "sends": total,
        "share_steps_0_2": share(*EARLY),
        "share_steps_3_6": share(*MID),
        "share_steps_7_plus": share(MID[1] + 1, None),
        "rate_per_step": rate,
        "gate_at": {str(t + 1): r for t, r in enumerate(rate)},
        "gate_at_eligible": {str(t + 1): r for t, r in enumerate(rate_eligible)},
        "active_per_step": s["active"][:, :t_max].sum(axis=(0, 2)).astype(int).tolist(),
        "firing_rate": float(total / max(int(act.sum()) + talk_steps, 1)),
        "firing_rate_eligible": float(total / max(int(elig.sum()) + talk_eligible, 1)),
        "messages_per_episode": float(total / max(len(act), 1)),
        "confidence_send": _mean(conf[snd]),
        "confidence_no_send": _mean(conf[silent]),
        "entropy_send": _mean(ent[snd]),
        "entropy_no_send": _mean(ent[silent]),
        **talk,
    }


def _talk_patterns(s: Mapping[str, Any]) -> dict[str, Any]:
    """The talk rounds' sends and rates per round (every agent talks in every round)."""
    snd, elig = s["talk_send"], s["talk_eligible"]
    every = np.ones_like(snd, dtype=bool)
    return {
        "talk_sends": int(snd.sum()),
        "talk_rate_per_round": firing_rate_by_step(snd, every).tolist(),
        "talk_rate_eligible_per_round": firing_rate_by_step(snd, every, among=elig).tolist(),
    }


def confidence_at_send(result: Mapping[str, Any]) -> dict[str, Any]:
    """Confidence (max softmax of the moves) at send vs no-send, with the confounds apart.

    Pooling every no-send step mixes in steps where no send was possible (budget spent), so
    the send steps are compared with all active no-send steps, with the *eligible* no-send
    steps (active, budget left) and, within each step index t, with the eligible no-send steps
    of that t. Each comparison is :func:`welch_ttest` (send and no-send steps are not pairs).
    """
    s = _steps(result)
    act, conf = s["active"], s["confidence"]
    snd = s["send"] & act
    silent, silent_eligible = act & ~snd, s["eligible"] & act & ~snd
    per_step = []
    for t in range(act.shape[1]):
        a, b = conf[:, t][snd[:, t]], conf[:, t][silent_eligible[:, t]]
        if a.size or b.size:
            per_step.append({"step": t, "send": _mean(a), "no_send_eligible": _mean(b), **welch_ttest(a, b)})
    return {
        "test": WELCH_T,
        "send": _mean(conf[snd]),
        "no_send": _mean(conf[silent]),
        "no_send_eligible": _mean(conf[silent_eligible]),
        "vs_no_send": welch_ttest(conf[snd], conf[silent]),
        "vs_eligible_no_send": welch_ttest(conf[snd], conf[silent_eligible]),
        "per_step": per_step,
    }


def active_agents(result: Mapping[str, Any]) -> dict[str, Any]:
    """How many agents still act at each step t (a confound of "early" firing).

    Returns:
        ``episodes_running`` (episodes with any agent active at t), ``mean_active`` (active
        agents per running episode) and ``share_active`` (per agent index, the share of all
        episodes where that agent is active at t).
    """
    s = _steps(result)
    act = s["active"]
    running = act.any(axis=2)
    count = running.sum(axis=0)
    return {
        "episodes_running": count.astype(int).tolist(),
        "mean_active": [
            float(act[:, t][running[:, t]].sum(axis=1).mean()) if count[t] else 0.0
            for t in range(act.shape[1])
        ],
        "share_active": {
            f"agent_{k}": act[:, :, k].mean(axis=0).tolist() if len(act) else [] for k in range(act.shape[2])
        },
    }


# ----------------------------------------------------------------- alignment
def hidden_state_alignment(with_comm: Mapping[str, Any], no_comm: Mapping[str, Any]) -> dict[str, Any]:
    """Per-step alignment gain of a communication policy over the no-comm run (Tables 3, 4).

    Args:
        with_comm: evaluate_run output of the policy.
        no_comm: the same for ``policy="none"`` on the same split (an independent run).

    Returns:
        ``similarity`` and ``similarity_none`` (mean cosine per step over paired episodes),
        ``delta`` (Delta_t), ``cumulative`` (running sum), ``total`` (sum_t Delta_t), ``n``
        (paired episodes per step), ``ttest`` (:func:`paired_ttest` per step), ``test``,
        ``messages_per_episode`` and ``per_transmission`` (total / messages per episode).
    """
    a, b = _steps(with_comm), _steps(no_comm)
    ra, rb = _paired(a, b)
    t_max = min(a["cosine"].shape[1], b["cosine"].shape[1])
    ca, cb = a["cosine"][ra, :t_max], b["cosine"][rb, :t_max]
    both = np.isfinite(ca) & np.isfinite(cb)
    n = both.sum(axis=0)
    cut = int(np.flatnonzero(n)[-1]) + 1 if n.any() else 0
    sim, sim0, delta, tests = [], [], [], []
    for t in range(cut):
        m = both[:, t]
        sim.append(float(ca[m, t].mean()) if m.any() else math.nan)
        sim0.append(float(cb[m, t].mean()) if m.any() else math.nan)
        delta.append(float((ca[m, t] - cb[m, t]).mean()) if m.any() else 0.0)
        tests.append(paired_ttest(ca[m, t], cb[m, t]))
    cumulative = np.cumsum(delta).tolist()
    total = float(cumulative[-1]) if cumulative else 0.0
    msgs = float((a["send"][ra] & a["active"][ra]).sum(axis=(1, 2)).mean())
    return {
        "test": PAIRED_T,
        "similarity": sim,
        "similarity_none": sim0,
        "delta": delta,
        "cumulative": cumulative,
        "total": total,
        "n": n[:cut].astype(int).tolist(),
        "ttest": tests,
        "messages_per_episode": msgs,
        "per_transmission": total / msgs if msgs > 0 else math.nan,
    }


def compare_policies(
    a: Mapping[str, Any], b: Mapping[str, Any], steps: tuple[int, ...] = (1, 2, 5)
) -> dict[str, Any]:
    """Paired t-tests of two policies' hidden-state cosine on the same episodes.

    ``step{t}`` compares cos(t) per episode (learned vs random at step 5 is the paper's);
    ``cumulative`` compares, per episode, the sum of cos(t) over the steps both runs reached
    (against the same ``none`` run this is the per-episode sum_t Delta_t difference).
    """
    sa, sb = _steps(a), _steps(b)
    ra, rb = _paired(sa, sb)
    t_max = min(sa["cosine"].shape[1], sb["cosine"].shape[1])
    ca, cb = sa["cosine"][ra, :t_max], sb["cosine"][rb, :t_max]
    out: dict[str, Any] = {"test": PAIRED_T}
    for t in steps:
        if t < t_max:
            out[f"step{t}"] = paired_ttest(ca[:, t], cb[:, t])
    both = np.isfinite(ca) & np.isfinite(cb)
    out["cumulative"] = paired_ttest(np.where(both, ca, 0.0).sum(axis=1), np.where(both, cb, 0.0).sum(axis=1))
    return out


def alignment_table(
    results: Mapping[str, Mapping[str, Any]], baseline: str = "none"
) -> dict[str, dict[str, Any]]:
    """Cumulative alignment gain of every policy against ``results[baseline]`` (Table 3).

    Also gives each policy's per-transmission efficiency, Delta and its paired t-test at steps
    1, 2 and 5, and the comparison with ``random`` when present.
    """
    base = results[baseline]
    out: dict[str, dict[str, Any]] = {}
    for name, res in results.items():
        al = hidden_state_alignment(res, base)
        row: dict[str, Any] = {
            "total": al["total"],
            "per_transmission": al["per_transmission"],
            "test": PAIRED_T,
        }
        for t in (1, 2, 5):
            if t < len(al["ttest"]):
                row[f"delta_step{t}"] = al["delta"][t]
                row[f"p_step{t}"] = al["ttest"][t]["p"]
        if "random" in results and name != "random":
            row["vs_random"] = compare_policies(res, results["random"])
        out[name] = row
    return out


# ------------------------------------------------------------------ outcomes
def _outcomes(result: Mapping[str, Any], agent: str, metric: str) -> dict[int, float]:
    rows = result.get("per_episode")
    if rows is None:
        raise MetricsInputError("need evaluate_run(...)['per_episode']")
    return {int(r["episode_index"]): float(r["agents"][agent][metric]) for r in rows}


def paired_outcome_test(
    a: Mapping[str, Any], b: Mapping[str, Any], agent: str = "agent_0", metric: str = "SPL"
) -> dict[str, Any]:
    """:func:`paired_ttest` of a per-episode metric between two evaluations, by episode index."""
    oa, ob = _outcomes(a, agent, metric), _outcomes(b, agent, metric)
    common = sorted(set(oa) & set(ob))
    return {
        "metric": metric,
        "agent": agent,
        **paired_ttest([oa[e] for e in common], [ob[e] for e in common]),
    }


def discordant_pairs(
    policy: Mapping[str, Any], baseline: Mapping[str, Any], agent: str = "agent_0", metric: str = "SR"
) -> dict[str, Any]:
    """Episodes whose success a policy changes against ``baseline`` (e.g. ``none``), with McNemar.

    Returns:
        ``n`` (paired episodes), ``gained`` (success only with the policy), ``lost`` (only
        without), their episode indices, ``discordant`` = gained + lost, and ``p`` of the exact
        McNemar test (1.0 with no discordant pair).
    """
    op, ob = _outcomes(policy, agent, metric), _outcomes(baseline, agent, metric)
    common = sorted(set(op) & set(ob))
    gained = [e for e in common if op[e] > 0.5 >= ob[e]]
    lost = [e for e in common if ob[e] > 0.5 >= op[e]]
    k = len(gained) + len(lost)
    p = float(sps.binomtest(len(gained), k, 0.5).pvalue) if k else 1.0
    return {
        "test": MCNEMAR,
        "metric": metric,
        "agent": agent,
        "n": len(common),
        "gained": len(gained),
        "lost": len(lost),
        "discordant": k,
        "p": p,
        "episodes_gained": gained,
        "episodes_lost": lost,
    }
