"""The field's statistics, from its libraries (thin, seeded wrappers; no formula of our own).

- ``rliable`` (Agarwal et al., "Deep RL at the edge of the statistical precipice"): the
  interquartile mean, stratified bootstrap intervals, the probability of improvement and
  performance profiles.
- ``statsmodels``: Holm's correction (``multipletests``), the power of the paired t-test
  (``TTestPower``, for the minimum detectable effect) and the paired equivalence test (TOST).
- ``scipy``: the one-sample t-test against a value other than zero (a minimum-effect test).

Scores follow rliable's layout: an array ``(runs, tasks)``. Over seeds, the runs are the
seeds; in the seeds x episodes bootstrap, the runs are one seed's episodes and each seed is
a stratum (``task_bootstrap=True`` also resamples the seeds). Every bootstrap uses
:data:`BOOTSTRAP_REPS` resamples from :data:`BOOTSTRAP_SEED`, so the outputs are
deterministic.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

CONFIDENCE = 0.95
ALPHA = 1.0 - CONFIDENCE
POWER = 0.8
BOOTSTRAP_REPS = 2000
BOOTSTRAP_SEED = 0


@contextmanager
def _seeded(seed: int) -> Iterator[np.random.RandomState]:
    """A RandomState for rliable, with numpy's global RNG seeded for the call and then restored.

    rliable's stratified bootstraps draw their resamples with ``np.random.choice`` (the global
    RNG) whatever ``random_state`` they are given, so both are seeded; the caller's global
    state is given back untouched.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            # arch >= 7 deprecates the RandomState that rliable 1.2 passes; the draws are the same.
            warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
            yield np.random.RandomState(seed)
    finally:
        np.random.set_state(state)


def _nan_interval(point: float = math.nan) -> dict[str, float]:
    return {"point": point, "lo": math.nan, "hi": math.nan}


def _finite(values: Sequence[float] | np.ndarray) -> np.ndarray:
    x = np.asarray(values, dtype=np.float64).ravel()
    return x[np.isfinite(x)]


def _estimate(
    scores: Any,
    func: Callable[..., float],
    *,
    task_bootstrap: bool = False,
    reps: int = BOOTSTRAP_REPS,
    seed: int = BOOTSTRAP_SEED,
) -> dict[str, float]:
    """``rliable.library.get_interval_estimates`` of one score array (or pair of arrays)."""
    from rliable import library as rly

    with _seeded(seed) as rs:
        point, ci = rly.get_interval_estimates(
            {"x": scores},
            func,
            reps=reps,
            confidence_interval_size=CONFIDENCE,
            random_state=rs,
            task_bootstrap=task_bootstrap,
        )
    lo, hi = np.asarray(ci["x"], dtype=np.float64).ravel()[:2]
    return {"point": float(np.asarray(point["x"]).ravel()[0]), "lo": float(lo), "hi": float(hi)}


def iqm(scores: Sequence[float] | np.ndarray, **kw: Any) -> dict[str, Any]:
    """Interquartile mean over runs (``rliable.metrics.aggregate_iqm``), stratified bootstrap CI.

    ``scores`` is ``(runs,)`` or ``(runs, tasks)``; with fewer than two runs there is no
    interval (NaN).
    """
    from rliable import metrics

    x = np.asarray(scores, dtype=np.float64)
    x = x.reshape(-1, 1) if x.ndim == 1 else x
    x = x[np.isfinite(x).all(axis=1)]
    if x.shape[0] == 0:
        return {**_nan_interval(), "n": 0, "statistic": "IQM"}
    if x.shape[0] < 2:
        return {**_nan_interval(float(metrics.aggregate_iqm(x))), "n": 1, "statistic": "IQM"}
    return {**_estimate(x, metrics.aggregate_iqm, **kw), "n": int(x.shape[0]), "statistic": "IQM"}


def bootstrap_mean(values: Sequence[float] | np.ndarray, **kw: Any) -> dict[str, Any]:
    """Mean over seeds with rliable's stratified bootstrap CI over seeds (NaN for n < 2)."""
    from rliable import metrics

    x = _finite(values)
    if x.size < 2:
        return {**_nan_interval(float(x.mean()) if x.size else math.nan), "n": int(x.size)}
    return {**_estimate(x.reshape(-1, 1), metrics.aggregate_mean, **kw), "n": int(x.size)}


def seeds_episodes_mean(per_seed: Sequence[Sequence[float]] | np.ndarray, **kw: Any) -> dict[str, Any]:
    """Mean of per-episode outcomes with a seeds x episodes stratified bootstrap CI.

    ``per_seed`` is ``(seeds, episodes)`` (e.g. agent_0's success per episode in each seed, or
    paired per-episode differences). Each seed is a stratum whose episodes are resampled; with
    two or more seeds the seeds are resampled too (rliable's ``task_bootstrap``), so one seed's
    episodes carry the within-seed uncertainty and the seeds the between-seed one.
    """
    from rliable import metrics

    x = np.asarray(per_seed, dtype=np.float64)
    if x.ndim != 2 or x.size == 0:
        return {**_nan_interval(), "seeds": 0, "episodes": 0}
    scores = x.T  # rliable: (runs = episodes, tasks = seeds)
    out = _estimate(scores, metrics.aggregate_mean, task_bootstrap=x.shape[0] > 1, **kw)
    if scores.shape[0] < 2:
        out = _nan_interval(out["point"])
    resample = "episodes within seeds" + (" and seeds" if x.shape[0] > 1 else "")
    return {**out, "seeds": int(x.shape[0]), "episodes": int(x.shape[1]), "resampled": resample}


def probability_of_improvement(
    x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, interval: bool = True, **kw: Any
) -> dict[str, Any]:
    """P(X > Y) of per-run scores (``rliable.metrics.probability_of_improvement``), bootstrap CI.

    ``x`` and ``y`` are ``(runs,)`` or ``(runs, tasks)`` (ties count one half). With fewer than
    two runs on either side, or ``interval=False``, there is no interval (point estimate only).
    """
    from rliable import metrics

    a, b = (np.asarray(v, dtype=np.float64) for v in (x, y))
    a, b = (v.reshape(-1, 1) if v.ndim == 1 else v for v in (a, b))
    a, b = a[np.isfinite(a).all(axis=1)], b[np.isfinite(b).all(axis=1)]
    if a.shape[0] == 0 or b.shape[0] == 0:
        return {**_nan_interval(), "n_x": int(a.shape[0]), "n_y": int(b.shape[0])}
    if min(a.shape[0], b.shape[0]) < 2 or not interval:
        out = _nan_interval(float(metrics.probability_of_improvement(a, b)))
    else:
        out = _estimate((a, b), metrics.probability_of_improvement, **kw)
    return {**out, "n_x": int(a.shape[0]), "n_y": int(b.shape[0])}


def performance_profiles(
    scores: Mapping[str, np.ndarray], taus: Sequence[float] | np.ndarray, **kw: Any
) -> dict[str, dict[str, list[float]]]:
    """Run-score distributions, P(score > tau), with CIs (``rliable.library.create_performance_profile``).

    ``scores`` maps a name to ``(runs, tasks)``; returns per name ``tau``, ``profile``, ``lo``
    and ``hi`` as lists.
    """
    from rliable import library as rly

    taus = np.asarray(taus, dtype=np.float64)
    data = {k: (np.asarray(v, dtype=np.float64).reshape(len(v), -1)) for k, v in scores.items() if len(v)}
    if not data:
        return {}
    with _seeded(kw.get("seed", BOOTSTRAP_SEED)):
        prof, cis = rly.create_performance_profile(
            data, taus, reps=kw.get("reps", BOOTSTRAP_REPS), confidence_interval_size=CONFIDENCE
        )
    return {
        k: {
            "tau": taus.tolist(),
            "profile": np.asarray(prof[k], dtype=np.float64).tolist(),
            "lo": np.asarray(cis[k][0], dtype=np.float64).tolist(),
            "hi": np.asarray(cis[k][1], dtype=np.float64).tolist(),
        }
        for k in data
    }


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-adjusted p-values (``statsmodels.stats.multitest.multipletests(method="holm")``).

    NaN p-values (tests that do not exist) stay NaN and are not counted in the family.
    """
    from statsmodels.stats.multitest import multipletests

    p = np.asarray([math.nan if v is None else float(v) for v in pvalues], dtype=np.float64)
    out = np.full(p.shape, math.nan)
    ok = np.isfinite(p)
    if ok.any():
        out[ok] = multipletests(p[ok], alpha=ALPHA, method="holm")[1]
    return out.tolist()


def minimum_detectable_effect(sd: float, n: int, alpha: float = ALPHA, power: float = POWER) -> float:
    """Smallest mean difference a two-sided paired t-test detects at ``alpha`` with ``power``.

    The standardised effect d solves the power equation of the one-sample (paired) t-test at
    ``n`` (``statsmodels.stats.power.TTestPower().solve_power``); MDE = d * sd, with sd the
    observed standard deviation of the paired differences. NaN where n < 2 or sd is not
    positive (no test exists).
    """
    from statsmodels.stats.power import TTestPower

    if n < 2 or sd is None or not math.isfinite(sd) or sd <= 0:
        return math.nan
    d = TTestPower().solve_power(effect_size=None, nobs=n, alpha=alpha, power=power, alternative="two-sided")
    return float(np.asarray(d).ravel()[0]) * float(sd)


def ttest_against(values: Sequence[float] | np.ndarray, value: float) -> float:
    """Two-sided p of the one-sample t-test of ``values`` against ``value`` (scipy); NaN if none exists."""
    from scipy import stats as sps

    from agents.analysis import quiet_test

    x = _finite(values)
    if x.size < 2 or np.ptp(x) == 0 or not math.isfinite(value):
        return math.nan
    return float(quiet_test(sps.ttest_1samp, x, value).pvalue)


def equivalence_p(values: Sequence[float] | np.ndarray, margin: float) -> float:
    """TOST p that the mean of ``values`` lies within ``+-margin`` (statsmodels ``ttost_paired``)."""
    from statsmodels.stats.weightstats import ttost_paired

    x = _finite(values)
    if x.size < 2 or np.ptp(x) == 0 or not (math.isfinite(margin) and margin > 0):
        return math.nan
    return float(ttost_paired(x, np.zeros_like(x), -margin, margin)[0])
