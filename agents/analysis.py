"""The paper's analyses on evaluation outputs: alignment, firing patterns, paired t-tests.

Inputs are the dictionaries :func:`agents.evaluation.evaluate_run` returns with
``include_steps=True`` (or their ``"steps"`` part), so analyses read results, never a live
env. Every comparison is paired by split episode index.

Hidden-state alignment (Section 5.4): at every step t of an episode, the cosine similarity of
agent_0's and agent_1's GRU hidden states h(t) (a finished agent's state is its last one).
Delta_t = mean over episodes of [cos_policy(t) - cos_none(t)], on the same episodes, over the
steps that both runs reached (the episode still running in both); the cumulative gain is
sum_t Delta_t.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy import stats as sps


def _steps(result: Mapping[str, Any]) -> dict[str, np.ndarray]:
    steps = result.get("steps", result)
    if "cosine" not in steps:
        raise ValueError("need per-step records: evaluate_run(..., include_steps=True)")
    return {k: np.asarray(v) for k, v in steps.items()}


def _paired(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of the episodes present in both runs, in a common order."""
    ia = {int(e): i for i, e in enumerate(a["episode_index"])}
    ib = {int(e): i for i, e in enumerate(b["episode_index"])}
    common = sorted(set(ia) & set(ib))
    if not common:
        raise ValueError("the two runs share no episode (evaluate them on the same split)")
    return np.array([ia[e] for e in common]), np.array([ib[e] for e in common])


def paired_ttest(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Paired t-test of a vs b across episodes (pairs with a NaN are dropped).

    Returns:
        ``{"t", "p", "n", "mean_diff"}``; t and p are NaN with fewer than two pairs or zero
        variance of the differences.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    n = int(ok.sum())
    diff = float(np.mean(a - b)) if n else float("nan")
    if n < 2 or np.allclose(a - b, (a - b)[0]):
        return {"t": float("nan"), "p": float("nan"), "n": n, "mean_diff": diff}
    res = sps.ttest_rel(a, b)
    return {"t": float(res.statistic), "p": float(res.pvalue), "n": n, "mean_diff": diff}


def hidden_state_alignment(with_comm: Mapping[str, Any], no_comm: Mapping[str, Any]) -> dict[str, Any]:
    """Per-step alignment gain of a communication policy over the no-comm run.

    Args:
        with_comm: evaluate_run output (``include_steps=True``) of the policy.
        no_comm: the same for ``policy="none"`` on the same split.

    Returns:
        ``similarity`` and ``similarity_none`` (mean cosine per step over paired episodes),
        ``delta`` (per step), ``cumulative`` (running sum of delta), ``total`` (sum of delta),
        ``n`` (paired episodes per step), ``ttest`` (paired t-test per step), and
        ``per_transmission`` (total / mean messages per episode, the paper's efficiency).
    """
    a, b = _steps(with_comm), _steps(no_comm)
    ra, rb = _paired(a, b)
    ca, cb = a["cosine"][ra].astype(np.float64), b["cosine"][rb].astype(np.float64)
    t_max = min(ca.shape[1], cb.shape[1])
    ca, cb = ca[:, :t_max], cb[:, :t_max]
    both = np.isfinite(ca) & np.isfinite(cb)
    sim, sim0, delta, n, tests = [], [], [], [], []
    for t in range(t_max):
        m = both[:, t]
        n.append(int(m.sum()))
        if not m.any():
            sim.append(float("nan"))
            sim0.append(float("nan"))
            delta.append(0.0)
            tests.append({"t": float("nan"), "p": float("nan"), "n": 0, "mean_diff": float("nan")})
            continue
        sim.append(float(ca[m, t].mean()))
        sim0.append(float(cb[m, t].mean()))
        delta.append(float((ca[m, t] - cb[m, t]).mean()))
        tests.append(paired_ttest(ca[m, t], cb[m, t]))
    last = max((t for t in range(t_max) if n[t] > 0), default=-1)
    cut = last + 1
    cumulative = np.cumsum(delta[:cut]).tolist()
    total = float(cumulative[-1]) if cumulative else 0.0
    sends = a["send"][ra].sum(axis=(1, 2)) if "send" in a else None
    msgs = float(sends.mean()) if sends is not None else float("nan")
    return {
        "similarity": sim[:cut],
        "similarity_none": sim0[:cut],
        "delta": delta[:cut],
        "cumulative": cumulative,
        "total": total,
        "n": n[:cut],
        "ttest": tests[:cut],
        "messages_per_episode": msgs,
        "per_transmission": total / msgs if msgs and math.isfinite(msgs) and msgs > 0 else float("nan"),
    }


def alignment_table(
    results: Mapping[str, Mapping[str, Any]], baseline: str = "none"
) -> dict[str, dict[str, float]]:
    """Cumulative alignment gain of every policy against ``results[baseline]`` (Table 3).

    Also gives each policy's per-transmission efficiency and, per policy, the paired t-test at
    steps 1, 2 and 5 against the baseline and against ``random`` when present.
    """
    base = results[baseline]
    out: dict[str, dict[str, float]] = {}
    for name, res in results.items():
        al = hidden_state_alignment(res, base)
        row: dict[str, Any] = {"total": al["total"], "per_transmission": al["per_transmission"]}
        for t in (1, 2, 5):
            if t < len(al["ttest"]):
                row[f"delta_step{t}"] = al["delta"][t]
                row[f"p_step{t}"] = al["ttest"][t]["p"]
        if "random" in results and name != "random":
            row["vs_random"] = compare_policies(res, results["random"])
        out[name] = row
    return out


def compare_policies(
    a: Mapping[str, Any], b: Mapping[str, Any], steps: tuple[int, ...] = (1, 2, 5)
) -> dict[str, Any]:
    """Paired t-test of two policies' hidden-state cosine at the given steps (same episodes)."""
    sa, sb = _steps(a), _steps(b)
    ra, rb = _paired(sa, sb)
    out = {}
    for t in steps:
        if t < sa["cosine"].shape[1] and t < sb["cosine"].shape[1]:
            out[f"step{t}"] = paired_ttest(sa["cosine"][ra, t], sb["cosine"][rb, t])
    return out


def firing_patterns(result: Mapping[str, Any], max_step: int | None = None) -> dict[str, Any]:
    """Firing statistics of one evaluation: rate per step, early/mid/late shares, confidence.

    Recomputed from the per-step records when present (so that any step window can be
    asked), else taken from ``result["gate"]``.
    """
    if "steps" not in result and "cosine" not in result:
        return dict(result.get("gate", {}))
    s = _steps(result)
    act = s["active"].astype(bool)
    snd = s["send"].astype(bool) & act
    t_max = act.shape[1] if max_step is None else min(act.shape[1], max_step + 1)
    act, snd = act[:, :t_max], snd[:, :t_max]
    total = int(snd.sum())
    per_t = snd.sum(axis=(0, 2))

    def share(lo: int, hi: int | None) -> float:
        return float(per_t[lo : (hi + 1 if hi is not None else None)].sum() / total) if total else 0.0

    conf = s["confidence"][:, :t_max]
    ent = s["entropy"][:, :t_max]
    return {
        "rate_per_step": (per_t / np.maximum(act.sum(axis=(0, 2)), 1)).tolist(),
        "share_steps_0_2": share(0, 2),
        "share_steps_3_6": share(3, 6),
        "share_steps_7_plus": share(7, None),
        "confidence_send": float(np.nanmean(conf[snd])) if snd.any() else None,
        "confidence_no_send": float(np.nanmean(conf[act & ~snd])) if (act & ~snd).any() else None,
        "confidence_ttest": _unpaired(conf[snd], conf[act & ~snd]),
        "entropy_send": float(np.nanmean(ent[snd])) if snd.any() else None,
        "entropy_no_send": float(np.nanmean(ent[act & ~snd])) if (act & ~snd).any() else None,
        "messages_per_episode": float(total / max(len(act), 1)),
        "sends": total,
    }


def _unpaired(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Welch's t-test (confidence at send vs no-send steps are not paired samples)."""
    a = a[np.isfinite(a)]
    b = b[np.isfinite(b)]
    if len(a) < 2 or len(b) < 2:
        return {"t": float("nan"), "p": float("nan")}
    res = sps.ttest_ind(a, b, equal_var=False)
    return {"t": float(res.statistic), "p": float(res.pvalue)}
