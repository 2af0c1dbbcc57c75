"""agents.benchmark: statistics against hand-computed values, verdict rules, resumability,
incremental seeds, the Ray path, and ``coopvln reproduce --quick`` as a subprocess."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.benchmark import aggregate, report
from agents.benchmark.spec import (
    BenchmarkSpec,
    CellKey,
    parse_budgets,
    parse_policy,
    parse_seeds,
)
from coopvln_env.errors import ConfigError, RunDirectoryError

# --------------------------------------------------------------------------- statistics


def test_t_interval_matches_hand_computation():
    r = aggregate.t_interval([1.0, 2.0, 3.0])
    # mean 2, sd 1, t_{0.975, 2} = 4.302653 -> half width 4.302653 / sqrt(3) = 2.484138
    assert r["mean"] == 2.0 and r["sd"] == 1.0 and r["n"] == 3
    assert r["half_width"] == pytest.approx(2.484138, abs=1e-6)
    assert (r["lo"], r["hi"]) == pytest.approx((2.0 - 2.484138, 2.0 + 2.484138), abs=1e-6)
    two = aggregate.t_interval([0.2, 0.4])  # sd 0.141421, t_{0.975, 1} = 12.706205
    assert two["half_width"] == pytest.approx(12.706205 * 0.141421356 / math.sqrt(2), rel=1e-6)
    one = aggregate.t_interval([0.5, float("nan")])  # NaN dropped; one value: no interval
    assert one["mean"] == 0.5 and math.isnan(one["half_width"])


def _row(policy, seed, sr, budget="3", agent="agent_0"):
    return {
        "world": "w",
        "protocol": "closed-loop",
        "split": "val_unseen",
        "policy": policy,
        "budget": budget,
        "seed": seed,
        "agent": agent,
        "SR": sr,
    }


def test_summarise_and_paired_comparison_hand_computed():
    rows = [_row("a", s, v) for s, v in zip((0, 1, 2), (1.0, 2.0, 4.0))]
    rows += [_row("b", s, v) for s, v in zip((0, 1, 2), (0.0, 1.0, 1.0))]
    summ = {e["policy"]: e for e in aggregate.summarise(rows, metrics=("SR",))}
    assert summ["a"]["SR"]["mean"] == pytest.approx(7 / 3)
    assert summ["a"]["SR"]["sd"] == pytest.approx(
        math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2)
    )
    assert summ["b"]["seeds"] == [0, 1, 2]
    cmp = aggregate.paired_over_seeds(rows, "SR", {"policy": "a"}, {"policy": "b"})
    # differences 1, 1, 3: mean 5/3, sd 1.1547; t = (5/3) / (1.1547 / sqrt 3) = 2.5, df 2 -> p = 0.12960
    assert cmp["diff"]["mean"] == pytest.approx(5 / 3)
    assert cmp["p"] == pytest.approx(0.129612, abs=1e-5)
    assert "ttest_rel" in cmp["test"]


def test_pooled_mcnemar_hand_computed():
    from agents.benchmark.outputs import mcnemar_exact

    # two-sided binomial: P(X <= 1) + P(X >= 5) for X ~ Bin(6, 1/2) = 14/64
    assert mcnemar_exact(5, 1) == pytest.approx(14 / 64)
    assert math.isnan(mcnemar_exact(0, 0))  # no discordant pair: the test does not exist ("n/a")


# --------------------------------------------------------------------------- the field's statistics


def test_holm_is_statsmodels_and_keeps_missing_tests_out_of_the_family():
    from statsmodels.stats.multitest import multipletests

    from agents.benchmark.statistics import holm

    p = [0.01, 0.04, 0.03, 0.2]
    assert holm(p) == pytest.approx(list(multipletests(p, method="holm")[1]))
    # by hand: sorted 0.01, 0.03, 0.04, 0.2 -> 4*0.01, 3*0.03, max(0.09, 2*0.04), 0.2
    assert holm(p) == pytest.approx([0.04, 0.09, 0.09, 0.2])
    out = holm([0.01, float("nan"), 0.04])  # family of two
    assert out[0] == pytest.approx(0.02) and math.isnan(out[1]) and out[2] == pytest.approx(0.04)


def test_iqm_and_bootstrap_match_rliable_on_a_known_array_and_are_deterministic():
    from rliable import library as rly
    from rliable import metrics

    from agents.benchmark import statistics as st

    x = np.array([0.1, 0.2, 0.3, 0.4, 10.0, 0.25, 0.35, 0.15])
    r = st.iqm(x)
    # IQM of 8 values: the mean of the middle 4 (0.2, 0.25, 0.3, 0.35), whatever the outlier
    assert r["point"] == pytest.approx(0.275)
    assert r == st.iqm(x)  # seeded: identical on a second call
    np.random.seed(123)
    before = np.random.random()
    np.random.seed(123)
    st.iqm(x)
    assert np.random.random() == before  # the caller's global RNG state is given back
    np.random.seed(st.BOOTSTRAP_SEED)
    point, ci = rly.get_interval_estimates(
        {"x": x.reshape(-1, 1)},
        metrics.aggregate_iqm,
        reps=st.BOOTSTRAP_REPS,
        random_state=np.random.RandomState(st.BOOTSTRAP_SEED),
    )
    assert (r["lo"], r["hi"]) == pytest.approx(tuple(np.ravel(ci["x"])))
    assert r["lo"] <= r["point"] <= r["hi"]
    one = st.iqm([0.3])
    assert one["point"] == 0.3 and math.isnan(one["lo"])  # one run: no interval


def test_seeds_by_episodes_bootstrap_gives_one_seed_an_interval():
    from agents.benchmark import statistics as st

    rng = np.random.default_rng(0)
    eps = (rng.random((3, 400)) < 0.3).astype(float)
    both = st.seeds_episodes_mean(eps)
    assert both["point"] == pytest.approx(eps.mean())
    assert both["lo"] < both["point"] < both["hi"] and both["resampled"].endswith("and seeds")
    single = st.seeds_episodes_mean(eps[:1])
    assert single["point"] == pytest.approx(eps[0].mean()) and single["resampled"] == "episodes within seeds"
    # a binomial proportion over 400 episodes: half-width about 1.96 * sqrt(p (1 - p) / 400)
    half = 1.96 * math.sqrt(single["point"] * (1 - single["point"]) / 400)
    assert single["hi"] - single["lo"] == pytest.approx(2 * half, rel=0.15)


def test_probability_of_improvement_matches_rliable():
    from rliable import metrics

    from agents.benchmark import statistics as st

    x, y = np.array([0.3, 0.4, 0.5]), np.array([0.1, 0.2, 0.45])
    r = st.probability_of_improvement(x, y)
    assert r["point"] == pytest.approx(metrics.probability_of_improvement(x[:, None], y[:, None]))
    assert r["point"] == pytest.approx(7 / 9)  # pairs with x > y: 7 of 9
    assert 0 <= r["lo"] <= r["point"] <= r["hi"] <= 1


def test_minimum_detectable_effect_is_the_power_solution_times_sd():
    from scipy import stats as sps

    from agents.benchmark.statistics import minimum_detectable_effect

    sd, n = 0.02, 5
    mde = minimum_detectable_effect(sd, n)
    # at the MDE the two-sided paired t-test has power 0.8: check with the noncentral t
    nc = mde / sd * math.sqrt(n)
    crit = sps.t.ppf(0.975, n - 1)
    power = 1 - sps.nct.cdf(crit, n - 1, nc) + sps.nct.cdf(-crit, n - 1, nc)
    assert power == pytest.approx(0.8, abs=1e-4)
    assert minimum_detectable_effect(2 * sd, n) == pytest.approx(2 * mde)
    assert math.isnan(minimum_detectable_effect(sd, 1)) and math.isnan(minimum_detectable_effect(0.0, 5))


def test_marl_eval_export_layout():
    from agents.benchmark.export import marl_eval_layout

    rows = []
    for pol in ("learned", "none"):
        for b in ("0", "3", "none"):
            if b == "0" and pol == "none":
                continue  # budget 0 has the learned weights only: left out of the export
            for seed in (0, 1):
                for agent in ("agent_0", "team"):
                    rows.append(
                        {
                            **_row(pol, seed, 0.2 + seed / 10, b, agent),
                            "episodes": 50,
                            "SPL": 0.1,
                            "sum_delta": 0.01,
                        }
                    )
    out = marl_eval_layout(rows)
    assert list(out) == ["coopvln_closed-loop"]
    env = out["coopvln_closed-loop"]
    assert sorted(env) == ["val_unseen_b3", "val_unseen_bnone"]
    for task in env.values():
        assert sorted(task) == ["learned", "none"]
        for algo in task.values():
            assert sorted(algo) == ["run_0", "run_1"]
            for run in algo.values():
                assert sorted(run) == ["absolute_metrics", "step_0"]
                assert run["step_0"]["step_count"] == 50
                for name in ("success_rate", "spl", "sum_delta"):
                    assert isinstance(run["step_0"][name], list)
                    assert run["absolute_metrics"][name] == run["step_0"][name]
    assert env["val_unseen_b3"]["learned"]["run_1"]["step_0"]["success_rate"] == [pytest.approx(0.3)]


# --------------------------------------------------------------------------- verdicts


SEEDS = (0, 1, 2, 3, 4)


def _grid_rows(values: dict[tuple, tuple]) -> list[dict]:
    """Rows of a hand-built grid: {(policy, budget, agent, metric): per-seed values}."""
    rows: dict[tuple, dict] = {}
    for (pol, b, agent, metric), vals in values.items():
        for s, v in zip(SEEDS, vals):
            r = rows.setdefault((pol, b, agent, s), _row(pol, s, None, b, agent))
            r[metric] = v
    return list(rows.values())


def _claim(rows, index):
    return report.claims(report.Grid(rows, "val_unseen"))[index]


def _sd(pol_a, pol_b, a, b, budget="3"):
    return {(pol_a, budget, "team", "sum_delta"): a, (pol_b, budget, "team", "sum_delta"): b}


def test_claims_reproduced_when_the_difference_is_clearly_positive():
    # claim 3: learned > random > entropy on ΣΔ, with seed noise and a clear gap
    rows = _grid_rows(
        {
            ("learned", "3", "team", "sum_delta"): (0.08, 0.07, 0.075, 0.085, 0.072),
            ("random", "3", "team", "sum_delta"): (0.03, 0.02, 0.026, 0.034, 0.021),
            ("entropy", "3", "team", "sum_delta"): (0.00, -0.01, 0.004, 0.002, -0.006),
        }
    )
    c = _claim(rows, 2)
    assert c["verdict"] == report.REPRODUCED, c["statistic"]
    assert "MDE" not in c["mde"] and "(n = 5)" in c["mde"]


def test_claims_not_reproduced_when_the_sign_is_opposite():
    rows = _grid_rows(
        {
            ("learned", "3", "team", "sum_delta"): (0.00, -0.01, 0.004, 0.002, -0.006),
            ("random", "3", "team", "sum_delta"): (0.08, 0.07, 0.075, 0.085, 0.072),
            ("entropy", "3", "team", "sum_delta"): (0.03, 0.02, 0.026, 0.034, 0.021),
        }
    )
    assert _claim(rows, 2)["verdict"] == report.NOT_REPRODUCED


def test_claims_paper_effect_excluded_when_the_interval_is_tight_around_zero():
    # ΣΔ learned − random ≈ 0 ± 0.002, the paper's +0.052 far outside; random − entropy likewise
    rows = _grid_rows(
        {
            ("learned", "3", "team", "sum_delta"): (0.001, -0.001, 0.0005, 0.0, -0.0004),
            ("random", "3", "team", "sum_delta"): (0.0, 0.0002, -0.0003, 0.0001, 0.0),
            ("entropy", "3", "team", "sum_delta"): (0.0001, -0.0001, 0.0, 0.0002, -0.0002),
        }
    )
    c = _claim(rows, 2)
    assert c["verdict"] == report.PAPER_EXCLUDED, c["statistic"]
    first = c["parts"][0]
    assert first["verdict"] == report.PAPER_EXCLUDED and first["p_holm"]["paper"] < 0.05


def test_claims_inconclusive_when_noise_covers_both_zero_and_the_paper():
    rows = _grid_rows(
        {
            ("learned", "3", "team", "sum_delta"): (0.10, -0.08, 0.05, -0.04, 0.02),
            ("random", "3", "team", "sum_delta"): (0.0, 0.0, 0.0, 0.0, 0.0),
            ("entropy", "3", "team", "sum_delta"): (0.07, -0.09, 0.03, -0.02, 0.01),
        }
    )
    assert _claim(rows, 2)["verdict"] == report.INCONCLUSIVE


def test_claims_degenerate_intervals_never_decide():
    # identical seeds: hindsight − REINFORCE = 0.000 ± 0.000 (the --quick failure of issue 21)
    same = (0.31, 0.27, 0.31, 0.27, 0.31)
    rows = _grid_rows({("learned", "3", "agent_0", "SR"): same, ("reinforce", "3", "agent_0", "SR"): same})
    c = _claim(rows, 7)
    assert c["verdict"].startswith(report.INCONCLUSIVE + " (degenerate"), c["verdict"]
    # one seed: no interval, no verdict
    rows1 = _grid_rows(
        {("learned", "3", "agent_0", "SR"): (0.3,), ("reinforce", "3", "agent_0", "SR"): (0.1,)}
    )
    assert _claim(rows1, 7)["verdict"].endswith("(degenerate: agent_0 SR hindsight − REINFORCE: n = 1 seed)")


def test_claim_4_builds_no_saturation_band_from_a_falling_rise():
    rows = _grid_rows(
        {
            ("learned", "1", "team", "sum_delta"): (0.02, 0.021, 0.019, 0.022, 0.02),
            ("learned", "3", "team", "sum_delta"): (0.01, 0.012, 0.009, 0.011, 0.01),
            ("learned", "5", "team", "sum_delta"): (0.01, 0.012, 0.009, 0.011, 0.01),
        }
    )
    c = _claim(rows, 3)
    assert c["verdict"] == report.NOT_REPRODUCED
    assert c["parts"][1]["skip"] and c["parts"][1]["verdict"] == "n/a"


def test_claim_5_margin_comes_from_the_papers_always_and_can_be_met():
    rows = _grid_rows(
        _sd("learned", "always", (0.01, 0.012, 0.011, 0.009, 0.01), (0.01, 0.011, 0.012, 0.01, 0.009))
    )
    c = _claim(rows, 4)
    assert c["parts"][0]["margin"] == pytest.approx(0.2 * 0.078)
    assert c["verdict"] == report.REPRODUCED and not c["trivial"]  # no shuffled / noise controls here


def test_claim_7_is_marked_trivial_when_the_controls_show_messages_carry_nothing():
    sr = (0.16, 0.15, 0.17, 0.16, 0.155)
    noise = (0.0001, -0.0001, 0.0, 0.0002, -0.0002)
    vals = {}
    for pol in ("learned", "none", "always", "always+shuffled", "always+noise"):
        for b in ("3", "none"):
            vals[(pol, b, "agent_0", "SR")] = sr
            vals[(pol, b, "team", "sum_delta")] = noise
    c = _claim(_grid_rows(vals), 6)
    assert c["verdict"].startswith(report.INCONCLUSIVE + " (degenerate")  # identical SRs: no test
    vals[("learned", "3", "agent_0", "SR")] = tuple(
        v + d for v, d in zip(sr, (0.001, -0.001, 0.0, 0.002, -0.002))
    )
    vals[("always", "none", "agent_0", "SR")] = vals[("learned", "3", "agent_0", "SR")]
    c = _claim(_grid_rows(vals), 6)
    assert c["verdict"] == report.REPRODUCED and c["trivial"] and "shuffled" in c["control"]


def test_claim_1_checks_the_papers_gate_profile_not_only_the_early_share():
    """A fast-spending gate (fires at every eligible step) passes 'share 0-2 > 0.5' but not Gate@3."""
    from agents.benchmark.cells import CellResult
    from agents.benchmark.spec import CellKey

    rng = np.random.default_rng(0)
    cells, vals = {}, {}
    for s in SEEDS:
        P, T = 40, 8
        active = np.ones((P, T, 2), dtype=bool)
        send = np.zeros((P, T, 2), dtype=bool)
        send[:, :3] = rng.random((P, 3, 2)) < 0.9  # fires in steps 0, 1 and 2 alike
        key = CellKey("closed-loop", "val_unseen", "learned", 3, s)
        cells[key] = CellResult(
            key, {"agents": ["agent_0", "agent_1"]}, {"step_active": active, "step_send": send}
        )
    for b, share in (("1", 0.95), ("3", 0.9), ("5", 0.85)):
        vals[("learned", b, "team", "share_steps_0_2")] = tuple(share + 0.01 * i for i in range(5))
    vals[("random", "3", "team", "share_steps_0_2")] = (0.4, 0.42, 0.41, 0.39, 0.43)
    vals[("learned", "3", "team", "share_steps_3_6")] = (0.01, 0.02, 0.0, 0.01, 0.015)
    c = report.claims(report.Grid(_grid_rows(vals), "val_unseen", cells=cells))[0]
    gate3 = next(p for p in c["parts"] if p["label"].startswith("Gate@3"))
    assert gate3["verdict"] == report.NOT_REPRODUCED and gate3["ci"]["mean"] > 0.8
    assert c["verdict"] == report.NOT_REPRODUCED


def test_parsers():
    assert parse_seeds("0-2,5") == (0, 1, 2, 5)
    assert parse_budgets("0,1,3,5,none") == (0, 1, 3, 5, None)
    assert parse_policy("always+noise").message_control == "noise"
    assert parse_policy("learned+plain").run_kind == "learned-plain"
    assert parse_policy("reinforce").run_kind == "reinforce"
    for bad in ("nope", "always+plain", "always+loud"):
        with pytest.raises(ConfigError):
            parse_policy(bad)
    with pytest.raises(ConfigError):
        parse_budgets("3,-1")


# --------------------------------------------------------------------------- a tiny real grid


def _tiny_train():
    from agents.benchmark.presets import tiny_train_config

    return tiny_train_config().replace(
        num_envs=16,
        phase1_updates=4,
        phase2_episodes=32,
        gate_epochs=2,
        phase3_updates=2,
        calibration_episodes=16,
    )


def _spec(seeds=(0,), **kw):
    base = dict(
        world={"world": None, "world_seed": 0},
        train=_tiny_train().to_dict(),
        policies=("learned", "none", "always+noise", "learned+plain"),
        budgets=(0, 3),
        seeds=seeds,
        splits=("val_unseen",),
        max_episodes=24,
        num_envs=8,
    )
    return BenchmarkSpec(**{**base, **kw})


class Counter:
    """Counts real cell evaluations (wraps agents.benchmark.cells.evaluate_cell)."""

    def __init__(self, monkeypatch):
        from agents.benchmark import cells

        self.n = 0
        real = cells.evaluate_cell

        def counted(*a, **k):
            self.n += 1
            return real(*a, **k)

        monkeypatch.setattr(cells, "evaluate_cell", counted)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of the tiny grid."""
    from agents.benchmark import run_benchmark

    root = tmp_path_factory.mktemp("bench_ref")
    out = run_benchmark(_spec(), root, plots=False)
    return root, out


def test_uninterrupted_grid_has_every_row_and_honest_invariants(reference):
    root, out = reference
    rows = out["rows"]
    spec = _spec()
    assert len(rows) == len(spec.cells()) * 3  # agent_0, agent_1, team per cell
    for r in rows:
        if r["policy"] in ("none", "baseline") or r["budget"] == "0":
            assert r["messages_per_episode"] == 0.0, r
        if r["budget"] == "3":
            assert r["messages_per_episode"] <= 3.0
        if r["policy"] == "none" and r["agent"] == "team":
            assert r["sum_delta"] == 0.0  # against the independent env-budget-0 evaluation
        if r["agent"] == "team" and r["messages_per_episode"] == 0.0:
            assert r["sum_delta"] == 0.0, r  # silent on any weights: no gain against its own baseline
    noisy = [r for r in rows if r["policy"] == "always+noise" and r["budget"] == "3" and r["agent"] == "team"]
    assert noisy and noisy[0]["messages_per_episode"] > 0  # the control really sends
    assert {r["policy"] for r in rows} >= {"baseline", "baseline:learned-plain"}


def test_interrupted_then_resumed_gives_identical_results_and_skips_finished_cells(
    reference, tmp_path, monkeypatch
):
    from agents.benchmark import run_benchmark

    ref_root, _ = reference
    root = tmp_path / "bench"
    shutil.copytree(ref_root / "runs", root / "runs")  # same training; this test is about cells
    total = len(_spec().cells())
    first = Counter(monkeypatch)
    run_benchmark(_spec(), root, plots=False, max_cells=2)  # "killed" after two cells
    assert first.n == 2 and len(list((root / "cells").glob("*.npz"))) == 2
    second = Counter(monkeypatch)
    out = run_benchmark(_spec(), root, plots=False)
    assert second.n == total - 2
    assert out["counts"]["cells_reused"] == 2
    assert (root / "results.csv").read_text() == (ref_root / "results.csv").read_text()
    third = Counter(monkeypatch)
    run_benchmark(_spec(), root, plots=False)
    assert third.n == 0


def test_adding_a_seed_computes_only_its_cells(reference, tmp_path, monkeypatch):
    from agents.benchmark import run_benchmark

    ref_root, _ = reference
    root = tmp_path / "bench"
    shutil.copytree(ref_root, root)
    count = Counter(monkeypatch)
    out = run_benchmark(_spec(seeds=(0, 1)), root, plots=False)
    assert count.n == len(_spec(seeds=(1,)).cells())
    assert out["counts"]["runs_trained"] > 0
    assert {r["seed"] for r in out["rows"]} == {0, 1}


def test_other_settings_in_the_same_directory_are_refused(reference):
    from agents.benchmark import run_benchmark

    root, _ = reference
    with pytest.raises(RunDirectoryError, match="max_episodes"):
        run_benchmark(_spec(max_episodes=10), root, plots=False)


def test_ray_gives_the_same_rows_as_one_worker(reference, tmp_path):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'coopvln[ray]')")
    from agents.benchmark import Execution, run_benchmark

    ref_root, _ = reference
    root = tmp_path / "bench"
    shutil.copytree(ref_root / "runs", root / "runs")
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        run_benchmark(_spec(), root, Execution(workers=1, ray="local"), plots=False)
    finally:
        ray.shutdown()
    assert (root / "results.csv").read_text() == (ref_root / "results.csv").read_text()


def test_two_grids_in_one_queue_compute_each_item_once_and_write_what_one_grid_writes(
    reference, tmp_path, monkeypatch
):
    """``reproduce`` and the suites run their grids as one queue (run_benchmarks): an item two
    grids share is computed once, and the directory's results equal the one-grid run's."""
    from agents.benchmark.benchmark import run_benchmarks

    ref_root, _ = reference
    a = _spec(policies=("learned", "none"))
    b = _spec(policies=("always+noise", "learned+plain"))
    assert set(a.cells()) | set(b.cells()) == set(_spec().cells())
    assert set(a.cells()) & set(b.cells())  # the baseline cells are shared
    root = tmp_path / "bench"
    shutil.copytree(ref_root / "runs", root / "runs")
    count = Counter(monkeypatch)
    out = run_benchmarks([(a, root), (b, root)])
    assert count.n == len(_spec().cells())
    assert out[root]["counts"]["cells_evaluated"] == count.n
    assert (root / "results.csv").read_bytes() == (ref_root / "results.csv").read_bytes()


def test_the_queue_runs_each_item_after_the_run_it_reads_and_long_work_first(monkeypatch):
    from agents.benchmark import execute
    from agents.benchmark.runs import RunKey

    spec = _spec(seeds=(0, 1), policies=("learned", "learned+plain"))
    root = Path("/nonexistent-bench")
    tasks, reused = execute.missing_tasks(spec, root)
    assert reused == ()
    ran: list = []
    monkeypatch.setattr(execute, "run_item", lambda spec, root, item, source=None: ran.append(item))
    labels = list(execute.run_tasks(list(reversed(tasks)), execute.Execution(), lambda t, r: None))
    assert len(labels) == len(ran) == len(tasks)
    assert ran[:2] == [RunKey(1, "phase1"), RunKey(0, "phase1")]  # the longest work first
    position = {item: i for i, item in enumerate(ran)}
    for t in tasks:
        if t.needs is not None:
            assert position[t.needs[1]] < position[t.item], t.item
    cells = [i for i, item in enumerate(ran) if isinstance(item, CellKey)]
    assert min(cells) > max(i for i, item in enumerate(ran) if isinstance(item, RunKey))


def test_a_phase1_two_directories_share_is_trained_once_and_copied_bit_for_bit(
    reference, tmp_path, monkeypatch
):
    """A suite's trainings that differ in a phase-2 choice (the label rule) share phase 1: the
    queue copies it from the directory that has it, and the copy's directory writes what a
    directory that trained its own phase 1 writes, byte for byte."""
    import torch

    from agents.benchmark import execute, run_benchmark
    from agents.benchmark.benchmark import run_benchmarks
    from agents.benchmark.runs import RunKey

    ref_root, _ = reference
    other = _spec(train={**_tiny_train().to_dict(), "label_rule": "sender"})
    alone = tmp_path / "alone"
    run_benchmark(other, alone, plots=False)  # trains its own phase 1
    shared = tmp_path / "shared"
    trained: list = []
    real = execute.runs_mod.train_one
    monkeypatch.setattr(
        execute.runs_mod,
        "train_one",
        lambda w, spec, root, key: trained.append(key) or real(w, spec, root, key),
    )
    first = tmp_path / "first"
    shutil.copytree(ref_root / "runs", first / "runs")
    run_benchmarks([(_spec(), first), (other, shared)])
    assert RunKey(0, "phase1") not in trained  # copied from `first`, whose phase 1 is finished
    phase1 = RunKey(0, "phase1").path(shared)
    assert json.loads((phase1 / "config.json").read_text())["label_rule"] == "sender"
    from agents.training.checkpoint import load_checkpoint

    wa, wb = (
        load_checkpoint(RunKey(0, "phase1").path(r) / "checkpoints" / "phase1.pt") for r in (alone, shared)
    )
    assert wa["config"] == wb["config"]  # (the summaries differ in their wall-clock times only)
    assert wa["backbone"].keys() == wb["backbone"].keys()
    for k, v in wa["backbone"].items():
        assert torch.equal(v, wb["backbone"][k]), k
    assert (shared / "results.csv").read_bytes() == (alone / "results.csv").read_bytes()


def test_share_phase1_makes_copies_only_of_the_same_signature(tmp_path):
    from agents.benchmark import execute

    a, b = _spec(), _spec(train={**_tiny_train().to_dict(), "label_rule": "sender"})
    c = _spec(train={**_tiny_train().to_dict(), "phase1_updates": 5})  # a phase-1 field differs
    jobs = [(a, tmp_path / "a"), (b, tmp_path / "b"), (c, tmp_path / "c")]
    tasks = execute.share_phase1(jobs, [t for s, r in jobs for t in execute.missing_tasks(s, r)[0]])
    phase1 = {t.root.name: t for t in tasks if getattr(t.item, "kind", "") == "phase1"}
    assert phase1["a"].source is None and phase1["c"].source is None
    assert phase1["b"].source == tmp_path / "a" and phase1["b"].needs == (
        str(tmp_path / "a"),
        phase1["a"].item,
    )
    assert phase1["b"].rank == 1  # a copy is short work


@pytest.mark.slow
def test_two_workers_train_and_evaluate_exactly_what_one_does(reference, tmp_path):
    """Results do not depend on the machine: one torch thread per job, parallelism from workers,
    so ``--workers 2`` (training included) writes the same ``results.csv`` as ``--workers 1``."""
    import os

    from agents.benchmark import Execution, run_benchmark

    if (os.cpu_count() or 1) < 2:
        pytest.skip("two workers need two cores (workers x threads may not exceed the cores)")
    ref_root, _ = reference
    root = tmp_path / "bench"
    out = run_benchmark(_spec(), root, Execution(workers=2), plots=False)
    assert out["counts"]["runs_trained"] > 1  # the runs were trained here, two at a time
    assert (root / "results.csv").read_bytes() == (ref_root / "results.csv").read_bytes()


@pytest.mark.slow
def test_reproduce_quick_cli(tmp_path):
    """The CI smoke test: the public command end to end, as a user runs it."""
    out = tmp_path / "rep"
    proc = subprocess.run(
        [sys.executable, "-m", "agents.cli", "reproduce", "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("report.md", "results.csv", "results.json", "summary.md"):
        assert (out / name).is_file(), name
    pngs = list((out / "plots").glob("*.png"))
    assert len(pngs) >= 4 and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    text = (out / "report.md").read_text()
    table = text.split("## Verdicts", 1)[1].split("###", 1)[0]
    verdicts = [ln for ln in table.splitlines() if ln.startswith("| ") and "**" in ln]
    assert len(verdicts) == 8
    cols = [ln.split(" | ")[1] for ln in verdicts]
    allowed = ("**reproduced**", "**not reproduced**", "**paper's effect excluded**", "**inconclusive")
    assert all(c.startswith(allowed) for c in cols), cols
    # the quick grid's REINFORCE and hindsight seeds are few: a decided claim-8 verdict needs a real interval
    if not cols[7].startswith("**inconclusive"):
        assert "degenerate" not in verdicts[7]
    assert "Holm" in text and "MDE" in text and "P(learned > policy)" in text
    assert (out / "results_marl_eval.json").is_file()
