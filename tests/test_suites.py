"""Benchmark suites (agents.benchmark.suites): frozen versions, the tune / confirm protocol, a
tiny suite end to end with its report, and ``coopvln reproduce --suite``'s errors."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import pytest

from agents.benchmark.suites import SUITES, Grid, suite
from coopvln_env.errors import ConfigError, RunDirectoryError

SUITE_CONTENT = {
    "paper@1": "e393c28dffc6",
    "leader@1": "79b294bd0fe3",
    "split@1": "f039e3bd8e88",
    "leader-talk@1": "34b694dfc99e",
    "split-counterfactual@1": "ec15c971ef1f",
    "addressing@1": "a1465d7c3c7d",
    "instruction-free@1": "86d5a7e6e74b",
}
"""A short hash of each suite version's choices: changing one without bumping the version fails."""


def _suite_hash(s) -> str:
    return hashlib.sha256(json.dumps(s.content(), sort_keys=True).encode()).hexdigest()[:12]


def test_a_suite_choice_cannot_change_without_a_new_version():
    got = {s.tag: _suite_hash(s) for s in SUITES.values()}
    assert got == SUITE_CONTENT, (
        "a suite's choices changed: give it a new version (and a new line here); reports made with "
        f"the old version must stay told apart. Now: {got}"
    )


def test_every_choice_enters_the_hash():
    s = SUITES["split"]
    recipe = s.trainings[0]
    changed = [
        dataclasses.replace(s, confirm=dataclasses.replace(s.confirm, seeds=(100, 101, 102, 103, 105))),
        dataclasses.replace(s, quick_max_episodes=50),
        dataclasses.replace(s, tuned={**s.tuned, "always - no-messages": 0.05}),
        dataclasses.replace(
            s, trainings=(dataclasses.replace(recipe, grids=(Grid(("learned",), (1,)),)), *s.trainings[1:])
        ),
        dataclasses.replace(
            s, trainings=(dataclasses.replace(recipe, choices={"label_rule": "sender"}), *s.trainings[1:])
        ),
    ]
    assert len({_suite_hash(x) for x in [s, *changed]}) == len(changed) + 1


def test_confirmation_never_reuses_tuning_seeds_and_uses_the_test_split():
    for s in SUITES.values():
        assert s.tune.split == "val_unseen" and s.tune.seeds == (0, 1, 2, 3, 4), s.tag
        assert s.confirm.split == "test" and len(s.confirm.seeds) >= 5, s.tag
        assert not set(s.tune.seeds) & set(s.confirm.seeds), s.tag
        assert s.seeds(tune=False, quick=True) == s.confirm.seeds[:2]
    with pytest.raises(ConfigError, match="never be tuning seeds"):
        dataclasses.replace(SUITES["split"], confirm=SUITES["split"].tune)


def test_unknown_suite_is_a_named_error():
    with pytest.raises(ConfigError, match="unknown suite 'nope'.*split"):
        suite("nope")


def test_variant_suites_train_the_recipe_and_the_docs_controls():
    from agents.benchmark.presets import benchmark_train_config
    from agents.training.recipes import configure

    world = {"world": None, "world_seed": 0}
    for name, guided in (("split", "agent_0"), ("leader", "agent_1")):
        s = SUITES[name]
        assert s.guided == guided
        cfg = {t.name: t.config(quick=False) for t in s.trainings}
        base = benchmark_train_config(False)
        assert cfg["recipe"] == configure(base, name)
        # docs/variants.md P0 / N: `--instruction-access NAME --phase1-messages off` (split: no memory)
        extra = {"message_memory": False} if name == "split" else {}
        assert cfg["no-messages"] == configure(base, name, phase1_messages="off", **extra)
        assert cfg["instruction-free"].recipe == "instruction-free@1"
        assert cfg["instructed"].recipe == "paper@1"
        for k in ("instructed", "instruction-free"):  # rows A and Z
            c = cfg[k]
            assert (c.partner_heading, c.phase1_updates, c.phase1_mode) == ("uniform", 400, "mixed")
        policies = s.trainings[0].grids[0].policies
        from agents.gating import gate_names

        assert {"entropy", "random", "random@team", "guide-only", "always", "none"} <= set(policies)
        assert {p.partition("+")[0] for p in policies} <= set(gate_names())
        assert s.trainings[0].grids[0].budgets == (1, 3, None)
        specs = s.specs(s.trainings[0], world, tune=False, quick=False)
        assert [(sp.splits, sp.seeds, sp.max_episodes) for sp in specs] == [
            (("test",), s.confirm.seeds, None)
        ]
        quick = s.specs(s.trainings[0], world, tune=True, quick=True)
        assert [(sp.splits, sp.seeds, sp.max_episodes) for sp in quick] == [(("val_unseen",), (0, 1), 100)]
        assert s.trainings[0].config(quick=True).phase1_updates == benchmark_train_config(True).phase1_updates


def test_the_paper_suite_is_the_reproduce_grid_on_the_suites_split_and_seeds():
    from agents.benchmark.suites import reproduce_specs

    world = {"world": None, "world_seed": 0}
    s = SUITES["paper"]
    for quick in (False, True):
        ours = s.specs(s.trainings[0], world, tune=True, quick=quick)
        legacy = reproduce_specs(world, quick=quick, seeds=s.seeds(True, quick), threads=1)
        strip = lambda sp: dataclasses.replace(sp, train={**sp.train, "recipe": None})  # noqa: E731
        assert [strip(x) for x in ours] == legacy
        assert ours[0].train["recipe"] == "paper@1"
    confirm = s.specs(s.trainings[0], world, tune=False, quick=False)
    assert {sp.splits for sp in confirm} == {("val_seen", "test")}


# --------------------------------------------------------------------------- a tiny suite end to end


def _tiny_suite():
    """The split suite on a smaller grid (its claims, its trainings and controls; 16 episodes)."""
    s = SUITES["split"]
    grid = Grid(("learned", "random", "guide-only", "always", "always+shuffled", "none"), (1, None))
    trainings = (dataclasses.replace(s.trainings[0], grids=(grid,)), *s.trainings[1:])
    return dataclasses.replace(s, trainings=trainings, quick_max_episodes=16)


def _tiny_base():
    """The benchmark's tiny training config, tinier still (16 episodes, a few updates per phase)."""
    from agents.benchmark.presets import tiny_train_config

    return tiny_train_config().replace(
        num_envs=16,
        phase1_updates=4,
        phase2_episodes=32,
        gate_epochs=2,
        phase3_updates=2,
        calibration_episodes=16,
    )


@pytest.fixture(scope="module")
def tiny_suite_run(tmp_path_factory):
    from agents.benchmark.suite_report import reproduce_suite

    base = _tiny_base()
    out = tmp_path_factory.mktemp("suite") / "split"
    s = _tiny_suite()
    path = reproduce_suite(
        {"world": None, "world_seed": 0},
        out,
        s,
        quick=True,
        base=base,
        plots=False,
        command="CMD --suite split",
    )
    return s, out, path, base


def test_a_suite_runs_end_to_end_and_writes_its_files(tiny_suite_run):
    s, out, path, _ = tiny_suite_run
    assert path == out / "report.md"
    for name in ("report.md", "summary.md", "results.csv", "results.json", "suite.json"):
        assert (out / name).is_file(), name
    for t in s.trainings[1:]:
        assert (out / t.name / "benchmark.json").is_file()  # one benchmark directory per training
    csv = (out / "results.csv").read_text().splitlines()
    policies = {line.split(",")[3] for line in csv[1:]}
    assert {"learned", "random", "no-messages/none", "instructed/none", "instruction-free/none"} <= policies
    assert {line.split(",")[2] for line in csv[1:]} == {"test"}  # the confirmation split only
    assert {int(line.split(",")[5]) for line in csv[1:]} == {100, 101}  # the confirmation seeds
    record = json.loads((out / "suite.json").read_text())
    assert record["suite"] == "split@1" and record["split"] == "test" and record["seeds"] == [100, 101]
    assert (
        record["recipes"]["recipe"] == "split@1"
        and record["recipes"]["instruction-free"] == "instruction-free@1"
    )


def test_the_header_states_suite_split_seeds_recipes_mode_and_command(tiny_suite_run):
    _, out, _, _ = tiny_suite_run
    head = (out / "report.md").read_text().split("## Verdicts", 1)[0]
    for text in (
        "`split@1`",
        "`test`",
        "100, 101 (n = 2)",
        "**confirmation**",
        "**quick**",
        "`CMD --suite split`",
    ):
        assert text in head, text
    for tag in ("`split@1`", "`paper@1`", "`instruction-free@1`"):
        assert tag in head, tag


def test_the_report_has_four_outcome_verdicts_and_the_per_seed_fractions(tiny_suite_run):
    from agents.benchmark.suite_report import TUNED_EXCLUDED

    _, out, _, _ = tiny_suite_run
    text = (out / "report.md").read_text()
    table = text.split("## Verdicts", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in table.splitlines() if ln.startswith("| ") and "**" in ln]
    assert len(rows) == 6  # (a), (b), learned vs random / guide-only / random@team, (d)
    allowed = ("**reproduced**", "**not reproduced**", f"**{TUNED_EXCLUDED}**", "**inconclusive", "**n/a**")
    assert all(r.split(" | ")[1].startswith(allowed) for r in rows), rows
    assert "Holm" in text and "bootstrap" in text and "P(a > b)" in text and "MDE" in text
    assert "fraction of the withheld part recovered" in text
    assert "msg/ep agent_0 | msg/ep agent_1" in text  # both agents' messages side by side


def test_the_reports_fraction_is_computed_seed_by_seed_from_the_rows(tiny_suite_run):
    import csv

    from agents.benchmark.aggregate import t_interval

    _, out, _, _ = tiny_suite_run
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))

    def sr(policy, budget):
        return {
            int(r["seed"]): float(r["SR"])
            for r in rows
            if (r["policy"], r["budget"], r["agent"]) == (policy, budget, "agent_0")
        }

    always, p0, a = sr("always", "none"), sr("no-messages/none", "0"), sr("instructed/none", "0")
    frac = [(always[k] - p0[k]) / (a[k] - p0[k]) for k in sorted(always) if a[k] != p0[k]]
    record = json.loads((out / "suite.json").read_text())
    part = record["verdicts"][-1]["parts"][0]
    assert part["label"] == "fraction of the withheld part recovered"
    assert part["ci"]["n"] == len(frac)
    if frac:
        assert part["ci"]["mean"] == pytest.approx(t_interval(frac)["mean"])


def test_rerunning_resumes_and_another_mode_is_refused(tiny_suite_run, monkeypatch):
    from agents.benchmark import cells
    from agents.benchmark.suite_report import reproduce_suite

    s, out, _, base = tiny_suite_run
    before = (out / "results.csv").read_text()
    calls = []
    real = cells.evaluate_cell
    monkeypatch.setattr(cells, "evaluate_cell", lambda *a, **k: calls.append(1) or real(*a, **k))
    world = {"world": None, "world_seed": 0}
    reproduce_suite(world, out, s, quick=True, base=base, plots=False, command="CMD --suite split")
    assert not calls and (out / "results.csv").read_text() == before
    with pytest.raises(RunDirectoryError, match="tuning"):
        reproduce_suite(world, out, s, tune=True, quick=True, base=base, plots=False)


def test_the_instruction_value_report_on_the_same_rows(tiny_suite_run):
    from agents.benchmark.report import Grid as Rows
    from agents.benchmark.suite_report import instruction_value_report

    _, out, _, _ = tiny_suite_run
    rows = json.loads((out / "results.json").read_text())["rows"]  # null: a missing value, skipped
    text, decided = instruction_value_report(
        SUITES["instruction-free"],
        Rows(rows, "test"),
        seconds=1.0,
        command="CMD",
        header=["HEADER"],
        tune=False,
    )
    assert [len(c["parts"]) for c in decided] == [2, 2]  # per agent: the difference and the ratio
    assert "agent_0: instructed / instruction-free" in text and "HEADER" in text


# --------------------------------------------------------------------------- the command


def _cli(capsys, *argv):
    from agents.cli import main

    try:
        code = main(list(argv))
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    return code, capsys.readouterr().err


def test_reproduce_suite_rejects_unknown_names_and_frozen_choices(capsys, tmp_path):
    code, err = _cli(capsys, "reproduce", "--suite", "nope", "--out", str(tmp_path / "x"))
    assert code == 2 and "--suite" in err and "nope" in err and "split" in err
    code, err = _cli(capsys, "reproduce", "--suite", "split", "--seeds", "0-4", "--out", str(tmp_path / "x"))
    assert code == 2 and "a suite's seeds are part of it" in err
    code, err = _cli(capsys, "reproduce", "--tune", "--out", str(tmp_path / "x"))
    assert code == 2 and "--tune needs --suite" in err
    assert not (tmp_path / "x").exists()


def test_the_suite_command_line_names_every_flag_given():
    from agents.benchmark.commands import _suite_command
    from agents.cli import build_parser

    args = build_parser().parse_args(["reproduce", "--suite", "leader", "--tune", "--world-seed", "7"])
    assert _suite_command(args, "out") == "coopvln reproduce --suite leader --tune --world-seed 7 --out out"


def test_the_paper_report_takes_the_suites_split_and_header(tmp_path):
    from agents.benchmark.report import write_report

    rows = [
        {
            "world": "w",
            "protocol": "closed-loop",
            "split": split,
            "policy": pol,
            "budget": "3",
            "seed": seed,
            "agent": "agent_0",
            "SR": 0.2 + 0.01 * (seed - 100) + (0.05 if split == "test" else 0.0),
        }
        for split in ("val_seen", "test")
        for pol in ("learned", "none")
        for seed in (100, 101, 102)
    ]
    path = write_report(
        tmp_path, {"rows": rows, "cells": {}}, 1.0, "CMD", split="test", header=["HEADER-LINE"]
    )
    text = path.read_text()
    assert text.index("HEADER-LINE") < text.index("## Verdicts")
    assert (
        "## Controls and confounds (test)" in text and "| Policy | paper val_seen | ours val_seen |" in text
    )
    table1 = text.split("## Table 1", 1)[1].split("## Table 2", 1)[0]
    hindsight = table1.split("| Hindsight gate (B=3) |")[1].split(" | ")
    assert hindsight[1].startswith("21.0 ± ") and hindsight[4].startswith("26.0 ± ")  # seen, then test


def test_the_leader_talk_suite_trains_talk_rounds_everywhere_and_claims_each_label(tmp_path):
    """Issue 17's suite end to end on a tiny grid: every training has the talk round (so the
    controls differ from the recipe in messages only), each label rule is its own training,
    and the report judges the counterfactual gate against per-agent random and guide-only."""
    from agents.benchmark.suite_report import reproduce_suite

    s = SUITES["leader-talk"]
    assert [t.name for t in s.trainings] == [
        "recipe",
        "no-messages",
        "instructed",
        "instruction-free",
        "counterfactual-label",
        "sender-label",
    ]
    small = Grid(("learned", "random", "guide-only", "always", "always+shuffled", "none"), (1, None))
    labels = Grid(("learned", "random", "guide-only"), (1,))
    trainings = (
        dataclasses.replace(s.trainings[0], grids=(small,)),
        *s.trainings[1:4],
        dataclasses.replace(s.trainings[4], grids=(labels,)),
    )
    tiny = dataclasses.replace(s, trainings=trainings, quick_max_episodes=16)
    base = _tiny_base()
    out = tmp_path / "leader-talk"
    reproduce_suite(
        {"world": None, "world_seed": 0}, out, tiny, quick=True, base=base, plots=False, command="CMD"
    )
    for t in tiny.trainings:
        assert t.config(True, base).talk_rounds == 1, t.name
    assert tiny.trainings[4].config(True, base).label_rule == "counterfactual"
    rows = (out / "results.csv").read_text()
    assert "counterfactual-label/learned" in rows and "counterfactual-label/guide-only" in rows
    report = (out / "report.md").read_text()
    for base_policy in ("random", "guide-only"):
        assert f"With the counterfactual-label, learned beats `{base_policy}`" in report
    assert "counterfactual-label/learned − counterfactual-label/random" in report


def test_the_addressing_suite_compares_direct_with_broadcast_at_equal_budget(tmp_path, monkeypatch):
    """Issue 17, item 3, end to end on a tiny grid: per N a broadcast and a direct training of the
    split recipe (direct: recipient mask from a sender head, attention over the inbox), the
    report's claims on the team's SR, and the N agents' rows."""
    from agents.benchmark.suite_report import reproduce_suite

    s = SUITES["addressing"]
    assert [t.name for t in s.trainings] == ["broadcast-3", "direct-3", "broadcast-4", "direct-4"]
    base = _tiny_base()
    for t in s.trainings:
        cfg = t.config(False)
        n = int(t.name[-1])
        assert cfg.recipe == "split@1" and cfg.num_agents == n and cfg.phase1_updates == 400
        direct = t.name.startswith("direct")
        assert cfg.addressing == ("direct" if direct else "broadcast")
        assert cfg.model.address_head is direct
        assert cfg.model.message_aggregation == ("attention" if direct else "mean")
    small = Grid(("learned", "always", "always+shuffled"), (1, None))
    tiny = dataclasses.replace(
        s,
        trainings=tuple(dataclasses.replace(t, grids=(small,)) for t in s.trainings[:2]),
        quick_max_episodes=12,
    )
    import agents.benchmark.suites as suites_module

    monkeypatch.setattr(suites_module, "ADDRESSING_SIZES", (3,))
    out = tmp_path / "addressing"
    reproduce_suite(
        {"world": None, "world_seed": 0}, out, tiny, quick=True, base=base, plots=False, command="CMD"
    )
    rows = (out / "results.csv").read_text().splitlines()
    agents = {line.split(",")[6] for line in rows[1:]}
    assert agents == {"agent_0", "agent_1", "agent_2", "team"}
    policies = {line.split(",")[3] for line in rows[1:]}
    assert {"direct-3/learned", "broadcast-3/always+shuffled", "direct-3/always"} <= policies
    report = (out / "report.md").read_text()
    assert "With N = 3, direct addressing beats broadcast at equal budget" in report
    assert "direct-3/learned − broadcast-3/learned, B=1" in report
    assert "direct-3/always − direct-3/always+shuffled, B=∞" in report
    verdicts = json.loads((out / "suite.json").read_text())["verdicts"]
    assert len(verdicts) == 2 and all(v["n"] == 2 for v in verdicts)  # two quick seeds
