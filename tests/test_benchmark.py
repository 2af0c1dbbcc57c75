"""agents.benchmark: statistics against hand-computed values, verdict rules, resumability,
incremental seeds, the Ray path, and ``coopvln reproduce --quick`` as a subprocess."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys

import pytest

from agents.benchmark import aggregate, report
from agents.benchmark.spec import (
    BenchmarkSpec,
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
    assert mcnemar_exact(0, 0) == 1.0


def test_verdict_rules():
    assert report.greater({"lo": 0.01, "hi": 0.2}) == report.REPRODUCED
    assert report.greater({"lo": -0.3, "hi": -0.01}) == report.NOT_REPRODUCED
    assert report.greater({"lo": -0.01, "hi": 0.2}) == report.INCONCLUSIVE  # CI covers 0: no result
    assert report.greater({"lo": float("nan"), "hi": float("nan")}) == report.INCONCLUSIVE
    assert report.equivalent({"lo": -0.01, "hi": 0.02}, 0.05) == report.REPRODUCED
    assert report.equivalent({"lo": 0.06, "hi": 0.09}, 0.05) == report.NOT_REPRODUCED
    assert report.equivalent({"lo": -0.01, "hi": 0.09}, 0.05) == report.INCONCLUSIVE
    assert report.both(report.REPRODUCED, report.INCONCLUSIVE) == report.INCONCLUSIVE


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
    verdicts = [ln for ln in text.splitlines() if ln.startswith("| ") and "**" in ln]
    assert len(verdicts) == 8
    assert all(
        any(v in ln for v in ("**reproduced**", "**not reproduced**", "**inconclusive**")) for ln in verdicts
    )
