"""``coopvln reproduce --suite NAME``: run a suite's trainings and write its report.

A suite (:mod:`agents.benchmark.suites`) runs each of its trainings as one benchmark
directory (the main one is the suite directory itself, the others ``<name>/``), then writes,
from all of their cells: ``results.csv`` and ``summary.md`` (the output machinery of
:mod:`agents.benchmark.outputs`, with the rows of the other trainings under their
``<name>/<policy>`` names), ``results.json``, ``suite.json`` (the suite's content, the
protocol and every verdict) and ``report.md``, whose header states the suite and version,
the recipe tags, split, seeds, tuning or confirmation, and the command that made it.

The reports:

- ``paper``: the paper's Tables 1-4 and claims (:func:`agents.benchmark.report.write_report`).
- ``variant`` (leader, split): the variant's claims as four-outcome verdicts
  (:mod:`agents.benchmark.verdicts`, one Holm family per report): (a) messages beat the best
  model trained without messages for the guided agent; (b) shuffled contents recover nothing;
  (c) learned beats the per-agent matched ``random``, ``guide-only`` and ``random@team`` at
  B = 1 or 3; (d) at least half of what the withheld instruction is worth is recovered; and
  the per-seed fractions, computed here, with t and bootstrap intervals.
- ``instruction-value``: instructed vs instruction-free SR per agent, the paired difference
  and the per-seed ratio with its intervals.
- ``addressing``: per N, direct against broadcast messages on the team's SR at equal budget,
  and real against shuffled contents under each mode.

The reference value of each minimum-effect test is the suite's tuning-time value (the
fourth outcome of verdicts.py, "paper's effect excluded", is printed here as
"tuning-time effect excluded").
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark import statistics as st
from agents.benchmark.aggregate import summarise, t_interval
from agents.benchmark.cells import CellResult
from agents.benchmark.execute import Execution, ProgressCallback, world_of
from agents.benchmark.report import Grid, degenerate_gates_line
from agents.benchmark.spec import BenchmarkSpec, CellKey, budget_label
from agents.benchmark.suites import LABEL_BUDGETS, LABEL_POLICIES, Suite, Training
from agents.benchmark.verdicts import (
    DECISION_RULE,
    INCONCLUSIVE,
    NOT_MEASURED,
    NOT_REPRODUCED,
    PAPER_EXCLUDED,
    REPRODUCED,
    Assessed,
    Part,
    assess,
    combine,
    describe,
    mde_text,
    summary,
)
from coopvln_env.errors import ConfigError, RunDirectoryError

logger = logging.getLogger(__name__)

SUITE_FILE = "suite.json"
TUNED_EXCLUDED = "tuning-time effect excluded"
"""How the variant reports print verdicts.py's "paper's effect excluded": the reference is the tuning-time value."""
HALF = 0.5
"""The variants' target: messages recover at least half of what the withheld instruction is worth."""


# ------------------------------------------------------------------ running a suite
def check_suite_dir(out_dir: Path, s: Suite, *, tune: bool, quick: bool) -> None:
    """A suite directory holds one suite version in one mode: refuse to mix (their cells would)."""
    from coopvln_env.io import read_json

    path = out_dir / SUITE_FILE
    if not path.exists():
        return
    saved = read_json(path, "suite file", expect=dict)
    have = (saved.get("suite"), saved.get("tune"), saved.get("quick"))
    want = (s.tag, tune, quick)
    if have != want:
        raise RunDirectoryError(
            f"{out_dir} holds suite {have[0]} ({_mode(bool(have[1]), bool(have[2]))}), not {s.tag} "
            f"({_mode(tune, quick)}); use another --out"
        )


def _mode(tune: bool, quick: bool) -> str:
    return ("tuning" if tune else "confirmation") + (", quick" if quick else "")


def resolve_split(s: Suite, world, tune: bool) -> tuple[str, str]:
    """The reported split on this world, and a note when it is not the suite's.

    A world without the confirmation split (real R2R data has no ``test`` paths) reports its
    val_unseen with the confirmation seeds, and the header says so.
    """
    split = s.protocol(tune).split
    if split in world.splits and world.episodes(split):
        return split, ""
    if not tune and "val_unseen" in world.splits and world.episodes("val_unseen"):
        return "val_unseen", (
            f"this world has no `{split}` split: val_unseen is its held-out split, "
            "evaluated with the confirmation seeds"
        )
    raise ConfigError(f"suite {s.tag}: this world has no {split!r} split (it has {sorted(world.splits)})")


def training_dir(out_dir: Path, t: Training) -> Path:
    return out_dir if not t.prefixed else out_dir / t.name


def reproduce_suite(
    world: dict[str, Any],
    out_dir: str | Path,
    s: Suite,
    *,
    tune: bool = False,
    quick: bool = False,
    execution: Execution | None = None,
    threads: int = 1,
    progress: ProgressCallback | None = None,
    command: str | None = None,
    plots: bool = True,
    base=None,
) -> Path:
    """Train and evaluate every training of suite ``s`` and write its report; returns report.md's path.

    ``base`` replaces the benchmark's base TrainConfig (tests use a tinier one; see
    :meth:`agents.benchmark.suites.Training.config`).
    """
    from agents.benchmark.benchmark import run_benchmarks
    from coopvln_env.io import atomic_write_text

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    check_suite_dir(out_dir, s, tune=tune, quick=quick)
    first = s.specs(s.trainings[0], world, tune=tune, quick=quick, threads=threads, base=base)[0]
    loaded = world_of(first)
    split, note = resolve_split(s, loaded, tune)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        out_dir / SUITE_FILE,
        json.dumps({"suite": s.tag, "tune": tune, "quick": quick, "content": s.content()}, indent=1) + "\n",
    )
    configs: dict[str, Any] = {}
    jobs: list[tuple[BenchmarkSpec, Path]] = []
    main_spec: BenchmarkSpec | None = None
    for t in s.trainings:
        specs = s.specs(t, world, tune=tune, quick=quick, threads=threads, split=split, base=base)
        configs[t.name] = t.config(quick, base)
        jobs += [(spec, training_dir(out_dir, t)) for spec in specs]
        if not t.prefixed:
            main_spec = specs[0]
    outputs = run_benchmarks(jobs, execution, progress=progress)  # every training in one queue
    per_training = {t.name: outputs[training_dir(out_dir, t)] for t in s.trainings}
    keep = {*s.protocol(tune).extra_splits, split}
    rows, cells = combine_outputs(s, per_training, keep, set(s.seeds(tune, quick)))
    drawn: list[str] = []
    if plots and main_spec is not None and s.report == "paper":  # the variant reports are tables
        from agents.benchmark.plots import draw_all

        main = per_training[s.main.name]  # type: ignore[union-attr]
        ordered = dataclasses.replace(main_spec, splits=(split, *(x for x in main_spec.splits if x != split)))
        drawn = draw_all(out_dir, ordered, main, loaded)
    seconds = time.perf_counter() - t0
    command = command or suite_command(s.name, tune=tune, quick=quick, out=str(out_dir))
    header = header_lines(s, tune=tune, quick=quick, split=split, note=note, rows=rows, configs=configs)
    _write_tables(out_dir, s, rows, cells)
    verdicts: list[dict[str, Any]] = []
    if s.report == "paper":
        from agents.benchmark.report import write_report

        main = {**per_training[s.main.name], "plots": drawn}  # type: ignore[union-attr]
        seen = next(iter(s.protocol(tune).extra_splits), split)
        path = write_report(out_dir, main, seconds, command, split=split, seen=seen, header=header)
    else:
        build = {
            "variant": variant_report,
            "instruction-value": instruction_value_report,
            "addressing": addressing_report,
        }[s.report]
        grid = Grid(rows, split, cells=cells)
        text, verdicts = build(s, grid, seconds=seconds, command=command, header=header, tune=tune)
        path = atomic_write_text(out_dir / "report.md", text)
    record = {"suite": s.tag, "tune": tune, "quick": quick, "split": split, "note": note}
    record |= {"seeds": list(s.seeds(tune, quick)), "command": command, "content": s.content()}
    record["recipes"] = {k: c.recipe for k, c in configs.items()}
    record["verdicts"] = verdicts
    atomic_write_text(out_dir / SUITE_FILE, json.dumps(_clean(record), indent=1, allow_nan=False) + "\n")
    return path


def combine_outputs(
    s: Suite, per_training: Mapping[str, Mapping[str, Any]], splits: set[str], seeds: set[int]
) -> tuple[list[dict[str, Any]], dict[CellKey, CellResult]]:
    """Every training's rows and cells, the prefixed trainings' policies renamed ``<name>/<policy>``."""
    rows: list[dict[str, Any]] = []
    cells: dict[CellKey, CellResult] = {}
    for t in s.trainings:
        out = per_training[t.name]
        for r in out["rows"]:
            if r["split"] in splits and r["seed"] in seeds:
                rows.append({**r, "policy": t.policy(r["policy"])})
        for k, c in out["cells"].items():
            if k.split in splits and k.seed in seeds:
                key = dataclasses.replace(k, policy=t.policy(k.policy))
                cells[key] = CellResult(key, c.meta, c.arrays)
    return rows, cells


def _write_tables(out_dir: Path, s: Suite, rows, cells) -> None:
    """results.csv, summary.md and results.json of the suite's rows (outputs.py's machinery)."""
    from agents.benchmark.outputs import comparisons, rows_to_csv, summary_markdown
    from coopvln_env.io import atomic_write_text, json_default

    summ = summarise(rows)
    comps = comparisons(rows, cells)
    atomic_write_text(out_dir / "results.csv", rows_to_csv(rows))
    md = summary_markdown(summ, comps)
    if any(t.prefixed for t in s.trainings):
        md += (
            f"\nRows named `<training>/<policy>` come from the suite's other trainings ({', '.join(f'`{t.name}/`' for t in s.trainings if t.prefixed)}; "
            "suite.json and report.md name their recipes).\n"
        )
    atomic_write_text(out_dir / "summary.md", md)
    payload = {"suite": s.tag, "rows": rows, "summary": summ, "comparisons": comps}
    atomic_write_text(
        out_dir / "results.json", json.dumps(_clean(payload), indent=1, default=json_default, allow_nan=False)
    )


def _clean(o: Any) -> Any:
    from agents.benchmark.outputs import _clean as clean  # one home for strict JSON

    return clean(o)


def suite_command(name: str, *, tune: bool, quick: bool, out: str, extra: Sequence[str] = ()) -> str:
    """The command line of a suite run (the report's header names it)."""
    parts = ["coopvln reproduce", f"--suite {name}"]
    parts += ["--tune"] if tune else []
    parts += ["--quick"] if quick else []
    parts += [*extra, f"--out {out}"]
    return " ".join(parts)


# ------------------------------------------------------------------ the header
def _seeds_text(seeds: Sequence[int]) -> str:
    xs = sorted(seeds)
    if xs and xs == list(range(xs[0], xs[-1] + 1)) and len(xs) > 2:
        return f"{xs[0]}-{xs[-1]}"
    return ", ".join(map(str, xs))


def _choices_text(t: Training, cfg) -> str:
    shown = ", ".join(f"{k}={v}" for k, v in sorted(t.choices.items())) or "no other choices"
    return f"recipe `{cfg.recipe}`" + (f" with {shown}" if t.choices else "")


def header_lines(
    s: Suite, *, tune: bool, quick: bool, split: str, note: str, rows, configs: Mapping[str, Any]
) -> list[str]:
    """The header table of every suite report: suite, protocol, split, seeds, recipes."""
    seeds = s.seeds(tune, quick)
    episodes = sorted({int(r["episodes"]) for r in rows if r["split"] == split and r["agent"] == "agent_0"})
    mode = (
        "**tuning** (val_unseen and the tuning seeds: where the recipes' choices were made; not the suite's "
        "published numbers)"
        if tune
        else "**confirmation** (the held-out split and seeds never used for tuning: the suite's published numbers)"
    )
    if quick:
        mode += (
            f"; **quick**: tiny training, the first {s.quick_seeds} seeds, the first {s.quick_max_episodes} "
            "episodes (a smoke test of the pipeline, not evidence)"
        )
    trainings = "; ".join(
        f"`{t.name}{'/' if t.prefixed else ''}`{' (main)' if not t.prefixed else ''}: {_choices_text(t, configs[t.name])}"
        + (f" ({t.about})" if t.about else "")
        for t in s.trainings
    )
    extra = s.protocol(tune).extra_splits
    return [
        "| suite | protocol | split | seeds | recipes (TrainConfig.recipe) |",
        "|---|---|---|---|---|",
        f"| `{s.tag}`: {s.about} | {mode} | `{split}`"
        + (f" (also `{'`, `'.join(extra)}`)" if extra else "")
        + f", {'/'.join(map(str, episodes)) or '?'} episodes per cell"
        + (f"; {note}" if note else "")
        + f" | {_seeds_text(seeds)} (n = {len(seeds)}) | "
        + ", ".join(sorted({f"`{c.recipe}`" for c in configs.values()}))
        + " |",
        "",
        f"Trainings: {trainings}.",
    ]


# ------------------------------------------------------------------ shared pieces
def _display(verdict: str) -> str:
    return verdict.replace(PAPER_EXCLUDED, TUNED_EXCLUDED)


def _describe(a: Assessed) -> str:
    return describe(a).replace("; paper ", "; tuning-time ")


def combine_any(assessed: Sequence[Assessed]) -> str:
    """A claim that holds when *any* part holds (e.g. "at B = 1 or 3"), its parts Holm-corrected.

    reproduced: some part reproduced; not reproduced: every part measured and not reproduced;
    paper's effect excluded: every part measured and either that or not reproduced; else inconclusive.
    """
    vs = [a.verdict for a in assessed if a.verdict != NOT_MEASURED]
    if not vs:
        return NOT_MEASURED
    if REPRODUCED in vs:
        return REPRODUCED
    if len(vs) == len(assessed):
        if all(v == NOT_REPRODUCED for v in vs):
            return NOT_REPRODUCED
        if all(v in (NOT_REPRODUCED, PAPER_EXCLUDED) for v in vs):
            return PAPER_EXCLUDED
    deg = [a for a in assessed if a.degenerate]
    if deg:
        return f"{INCONCLUSIVE} (degenerate: {deg[0].part.label}: {deg[0].degenerate})"
    return INCONCLUSIVE


@dataclasses.dataclass(frozen=True)
class Claim:
    """One claim of a suite report: its parts, how they combine, and the messages shown beside it."""

    text: str
    parts: list[Part]
    rule: Callable[[Sequence[Assessed]], str] = combine
    messages: str = ""


def decide(claims: Sequence[Claim]) -> list[dict[str, Any]]:
    """Every claim's verdict; all parts of all claims form one Holm family."""
    flat = [p for c in claims for p in c.parts]
    assessed = assess(flat)
    out, i = [], 0
    for c in claims:
        mine = assessed[i : i + len(c.parts)]
        i += len(c.parts)
        ns = [a.ci["n"] for a in mine if a.ci["n"]]
        out.append(
            {
                "claim": c.text,
                "verdict": c.rule(mine),
                "statistic": "; ".join(_describe(a) for a in mine),
                "mde": "; ".join(t for t in (mde_text(a) for a in mine) if t),
                "n": min(ns) if ns else 0,
                "messages": c.messages,
                **summary(mine),
            }
        )
    return out


def verdict_table(
    decided: Sequence[Mapping[str, Any]], messages: str = "messages per episode (agent_0 / agent_1)"
) -> list[str]:
    rule = DECISION_RULE.replace(
        "**paper's effect excluded** (neither, but the paper's value is rejected: a minimum-effect test)",
        f"**{TUNED_EXCLUDED}** (neither, but the tuning-time value is rejected: a minimum-effect test; "
        "verdicts.py's *paper's effect excluded*)",
    ).replace(
        "where the paper gives it on the same scale, the paper's value",
        "where the suite has one, its tuning-time value",
    )
    lines = [
        rule,
        "",
        f"| claim | verdict | n | deciding statistics | MDE at n | {messages} |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {c['claim']} | **{_display(c['verdict'])}** | {c['n']} | {c['statistic']} | {c['mde'] or '—'} | "
        f"{c['messages'] or '—'} |"
        for c in decided
    ]
    return lines


def _paired_extra(g: Grid, a: tuple, b: tuple, agent: str, full: bool = True) -> str:
    """Bootstrap CI of the mean paired difference, P(a > b) over seeds and the seeds × episodes CI.

    ``full=False`` (the long tables): P(a > b) without its interval and no seeds × episodes
    bootstrap (each costs about a second of bootstrap resamples).
    """
    d = g.diff_values("SR", a, b, agent)
    parts = []
    bm = st.bootstrap_mean(d)
    if math.isfinite(bm["lo"]):
        parts.append(f"bootstrap [{bm['lo']:+.3f}, {bm['hi']:+.3f}]")
    poi = st.probability_of_improvement(g.values("SR", *a, agent), g.values("SR", *b, agent), interval=full)
    if math.isfinite(poi["point"]):
        iv = f" [{poi['lo']:.2f}, {poi['hi']:.2f}]" if math.isfinite(poi["lo"]) else ""
        parts.append(f"P(a > b) {poi['point']:.2f}{iv}")
    ep = g.episode_diffs(a, b, agent) if full else None
    if ep is not None:
        r = st.seeds_episodes_mean(ep)
        if math.isfinite(r["lo"]):
            parts.append(f"seeds × episodes [{r['lo']:+.3f}, {r['hi']:+.3f}]")
    return ", ".join(parts)


def _msgs(g: Grid, policy: str, budget: int | None) -> str:
    vals = [g.ci("messages_per_episode", policy, budget, a)["mean"] for a in ("agent_0", "agent_1")]
    return " / ".join("—" if not math.isfinite(v) else f"{v:.2f}" for v in vals)


def _ci(ci: Mapping[str, float], digits: int = 3) -> str:
    if not ci or ci.get("n", 0) == 0 or not math.isfinite(ci.get("mean", math.nan)):
        return "—"
    h = ci.get("half_width", math.nan)
    return f"{ci['mean']:.{digits}f} ± {h:.{digits}f}" if math.isfinite(h) else f"{ci['mean']:.{digits}f}"


def _iv(r: Mapping[str, float], digits: int = 3) -> str:
    lo, hi = r.get("lo", math.nan), r.get("hi", math.nan)
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]" if math.isfinite(lo) and math.isfinite(hi) else "n/a"


def per_seed_ratio(num: Mapping[int, float], den: Mapping[int, float]) -> tuple[dict[int, float], list[int]]:
    """num / den seed by seed (the seeds both have); seeds with a zero denominator are left out (returned)."""
    out, dropped = {}, []
    for s in sorted(set(num) & set(den)):
        if den[s] == 0:
            dropped.append(s)
        else:
            out[s] = num[s] / den[s]
    return out, dropped


def ratio_row(
    label: str, num: Mapping[int, float], den: Mapping[int, float], bound: float | None = None
) -> str:
    """One row of a ratio table: per-seed values, their t-CI and bootstrap CI, and the ratio of means."""
    r, dropped = per_seed_ratio(num, den)
    x = list(r.values())
    ci, bm = t_interval(x), st.bootstrap_mean(x)
    common = sorted(set(num) & set(den))
    mn, md = (np.mean([d[s] for s in common]) if common else math.nan for d in (num, den))
    of_means = f"{mn / md:.3f}" if common and md != 0 else "n/a"
    per = ", ".join(f"s{s}: {v:.2f}" for s, v in r.items()) or "—"
    note = f" (seeds {', '.join(map(str, dropped))} left out: zero denominator)" if dropped else ""
    return f"| {label} | {len(x)} | {per}{note} | {_ci(ci)} | {_iv(bm)} | {of_means} |"


RATIO_HEADER = [
    "| quantity | n | per seed | mean ± 95% t | bootstrap CI (seeds) | ratio of the means |",
    "|---|---|---|---|---|---|",
]


def _policy_rows(g: Grid, entries: Sequence[tuple[str, str, int | None]]) -> list[str]:
    out = [
        "| training / policy | B | n | SR agent_0 | SR agent_1 | msg/ep agent_0 | msg/ep agent_1 |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, pol, b in entries:
        a0, a1 = g.ci("SR", pol, b, "agent_0"), g.ci("SR", pol, b, "agent_1")
        if not a0["n"] and not a1["n"]:
            continue
        m0, m1 = (g.ci("messages_per_episode", pol, b, a) for a in ("agent_0", "agent_1"))
        out.append(
            f"| {label} | {budget_label(b)} | {a0['n']} | {_ci(a0)} | {_ci(a1)} | {_ci(m0, 2)} | {_ci(m1, 2)} |"
        )
    return out


def _title(s: Suite, tune: bool, split: str) -> str:
    return f"# Suite `{s.tag}` ({'tuning' if tune else 'confirmation'}, {split})"


def _made_by(g: Grid, seconds: float, command: str) -> str:
    world = g.rows[0]["world"] if g.rows else "?"
    return (
        f"Made by `{command}` in {seconds:.0f} s on world `{world}`. SR of each agent: mean ± 95% t-interval "
        "half-width over training seeds; differences paired by seed (the trainings share seeds and episodes)."
    )


# ------------------------------------------------------------------ variant suites
NO_MESSAGES = "no-messages/none"
INSTRUCTED = "instructed/none"
INSTRUCTION_FREE = "instruction-free/none"
GATE_BASELINES = ("random", "guide-only", "random@team")


def label_trainings(s: Suite) -> list[Training]:
    """The suite's trainings that change only the phase-2 label rule (``<rule>-label``)."""
    return [t for t in s.trainings if t.name.endswith("-label")]


def variant_claims(s: Suite, g: Grid) -> list[Claim]:
    """The claims of a variant suite (leader, split) on grid ``g`` (the suite's combined rows)."""
    ag, tuned = s.guided or "agent_0", s.tuned
    unl, p0 = ("always", None), (NO_MESSAGES, 0)
    shuf = ("always+shuffled", None)

    def diff(label: str, a: tuple, b: tuple, tuned_key: str, claimed: str = "greater") -> Part:
        """The per-seed paired SR difference a − b of the guided agent, with its robust extras."""
        return Part(
            f"{ag} SR {label}",
            g.diff_values("SR", a, b, ag),
            claimed,
            paper=tuned.get(tuned_key),
            extra=_paired_extra(g, a, b, ag),
        )

    claims = [
        Claim(
            f"Messages (`always`, unlimited budget) beat the best model trained without messages ({ag} SR)",
            [diff("always − no-messages (B=0)", unl, p0, "always - no-messages")],
            messages=f"always: {_msgs(g, 'always', None)}",
        ),
        Claim(
            "Shuffled contents recover nothing (below the model trained without messages, and below real messages)",
            [
                diff(
                    "always+shuffled − no-messages (B=0), unlimited",
                    shuf,
                    p0,
                    "always+shuffled - no-messages",
                    "less",
                ),
                diff("always − always+shuffled, unlimited", unl, shuf, "always - always+shuffled"),
            ],
            messages=f"always+shuffled: {_msgs(g, 'always+shuffled', None)}",
        ),
    ]
    for base, why in (
        ("random", "matched per agent on the evaluated split"),
        ("guide-only", "the guides send at every step, the others never: who, not when"),
        ("random@team", "one team rate calibrated on train: the tuning-time baseline"),
    ):
        claims.append(
            Claim(
                f"learned beats `{base}` ({why}) at B = 1 or 3 ({ag} SR; holds if either budget holds)",
                [
                    diff(f"learned − {base}, B={b}", ("learned", b), (base, b), f"learned - {base}, B={b}")
                    for b in (1, 3)
                ],
                rule=combine_any,
                messages="; ".join(
                    f"B={b}: learned {_msgs(g, 'learned', b)}, {base} {_msgs(g, base, b)}" for b in (1, 3)
                ),
            )
        )
    for t in label_trainings(s):
        for base in ("random", "guide-only"):
            learned, other = t.policy("learned"), t.policy(base)
            claims.append(
                Claim(
                    f"With the {t.name}, learned beats `{base}` on the same weights at B = 1 or 3 "
                    f"({ag} SR; when to talk, not only who)",
                    [
                        diff(
                            f"{learned} − {other}, B={b}",
                            (learned, b),
                            (other, b),
                            f"{t.name}: learned - {base}",
                        )
                        for b in LABEL_BUDGETS
                    ],
                    rule=combine_any,
                    messages="; ".join(
                        f"B={b}: learned {_msgs(g, learned, b)}, {base} {_msgs(g, other, b)}"
                        for b in LABEL_BUDGETS
                    ),
                )
            )
    always, none0 = g.per_seed("SR", *unl, ag), g.per_seed("SR", *p0, ag)
    gain = {k: always[k] - none0[k] for k in sorted(set(always) & set(none0))}
    instructed = g.per_seed("SR", INSTRUCTED, 0, ag)
    withheld = {k: instructed[k] - none0[k] for k in sorted(set(instructed) & set(none0))}
    frac, _ = per_seed_ratio(gain, withheld)
    claims.append(
        Claim(
            f"Messages recover at least half of what the withheld instruction is worth to {ag} "
            "((always − no-messages) / (instructed − no-messages), per seed)",
            [
                Part(
                    "fraction of the withheld part recovered",
                    tuple(frac.values()),
                    "greater",
                    HALF,
                    paper=tuned.get("fraction of the withheld part recovered"),
                )
            ],
        )
    )
    return claims


def variant_fractions(s: Suite, g: Grid) -> list[str]:
    """The per-seed fractions of the instruction's value that messages recover, with their CIs."""
    ag = s.guided or "agent_0"
    sr = {
        p: g.per_seed("SR", p, b, ag)
        for p, b in (("always", None), (NO_MESSAGES, 0), (INSTRUCTED, 0), (INSTRUCTION_FREE, 0))
    }

    def minus(a: str, b: str) -> dict[int, float]:
        return {k: sr[a][k] - sr[b][k] for k in sorted(set(sr[a]) & set(sr[b]))}

    gain, withheld, whole = (
        minus("always", NO_MESSAGES),
        minus(INSTRUCTED, NO_MESSAGES),
        minus(INSTRUCTED, INSTRUCTION_FREE),
    )
    ones = {k: 1.0 for k in gain}
    rows = [
        ratio_row("messages' gain: always (B=∞) − no-messages", gain, ones),
        ratio_row(
            "value of the withheld part: instructed − no-messages", withheld, {k: 1.0 for k in withheld}
        ),
        ratio_row(
            "value of the whole instruction: instructed − instruction-free", whole, {k: 1.0 for k in whole}
        ),
        ratio_row(
            "**fraction of the withheld part recovered**: gain / (instructed − no-messages)", gain, withheld
        ),
        ratio_row(
            "fraction of the whole instruction's value recovered: gain / (instructed − instruction-free)",
            gain,
            whole,
        ),
    ]
    held = {
        k: sr["always"][k] - sr[INSTRUCTION_FREE][k]
        for k in sorted(set(sr["always"]) & set(sr[INSTRUCTION_FREE]))
    }
    rows.append(
        ratio_row(
            "share of the whole held with messages: (always − instruction-free) / (instructed − instruction-free)",
            held,
            whole,
        )
    )
    return [
        f"{ag} SR, seed by seed (each training's seed s against the others' seed s; the differences rows are "
        "per-seed differences, their 'ratio of the means' column the mean difference):",
        "",
        *RATIO_HEADER,
        *rows,
    ]


def variant_report(
    s: Suite, g: Grid, *, seconds: float, command: str, header: Sequence[str], tune: bool
) -> tuple[str, list[dict[str, Any]]]:
    """report.md of a variant suite, and its decided claims."""
    ag = s.guided or "agent_0"
    decided = decide(variant_claims(s, g))
    entries = [
        (p, p, b)
        for b in (1, 3, None)
        for p in ("learned", *GATE_BASELINES, "entropy", "always", "always+shuffled", "none")
    ]
    entries += [(p, p, 0) for p in (NO_MESSAGES, INSTRUCTED, INSTRUCTION_FREE)]
    entries += [
        (t.policy(p), t.policy(p), b)
        for t in label_trainings(s)
        for b in LABEL_BUDGETS
        for p in LABEL_POLICIES
    ]
    pairs = [
        ("always", "none"),
        ("always", "always+shuffled"),
        ("learned", "random"),
        ("learned", "guide-only"),
        ("learned", "random@team"),
        ("learned", "entropy"),
        ("learned", "none"),
    ]
    paired = [
        "| a − b | B | n | mean ± 95% t | bootstrap, P(a > b), seeds × episodes |",
        "|---|---|---|---|---|",
    ]
    label_pairs = [
        (t.policy(x), t.policy(y))
        for t in label_trainings(s)
        for x, y in (("learned", "random"), ("learned", "guide-only"))
    ]
    label_pairs += [(t.policy("learned"), "learned") for t in label_trainings(s)]
    for b in (1, 3, None):
        for x, y in [*pairs, ("always", NO_MESSAGES), *(label_pairs if b in LABEL_BUDGETS else [])]:
            yb = 0 if y == NO_MESSAGES else b
            d = g.diff_values("SR", (x, b), (y, yb), ag)
            if d:
                paired.append(
                    f"| {x} − {y} | {budget_label(b)} | {len(d)} | {_ci(t_interval(d))} | "
                    f"{_paired_extra(g, (x, b), (y, yb), ag, full=False) or '—'} |"
                )
    lines = [
        _title(s, tune, g.split),
        "",
        _made_by(g, seconds, command),
        "",
        *header,
        "",
        f"## Verdicts ({ag}, the agent that must be guided)",
        "",
        *verdict_table(decided),
        "",
        "## What messages recover of the instruction's value (per seed)",
        "",
        *variant_fractions(s, g),
        "",
        "## SR and messages per episode by policy and budget",
        "",
        "`random` is matched per agent on the evaluated split, `random@team` to one team rate on train; "
        "`guide-only`: the informed agents send at every step, the others never. `no-messages/`, `instructed/` and "
        "`instruction-free/` are the suite's other trainings, at budget 0.",
        "",
        *_policy_rows(g, entries),
        "",
        f"## Paired differences, {ag} SR",
        "",
        *paired,
        "",
        degenerate_gates_line(g),
        "",
        "Per-cell statistics and every paired comparison of agent_0: summary.md; the rows: results.csv; "
        "the suite's content and the verdicts: suite.json.",
    ]
    return "\n".join(lines) + "\n", decided


# ------------------------------------------------------------------ the instruction-value suite
def instruction_value_claims(s: Suite, g: Grid) -> list[Claim]:
    out = []
    for ag in ("agent_0", "agent_1"):
        a, z = g.per_seed("SR", INSTRUCTED, 0, ag), g.per_seed("SR", INSTRUCTION_FREE, 0, ag)
        ratio, _ = per_seed_ratio(a, z)
        out.append(
            Claim(
                f"The instruction raises {ag}'s SR (instructed vs instruction-free, no messages)",
                [
                    Part(
                        f"{ag} SR instructed − instruction-free",
                        g.diff_values("SR", (INSTRUCTED, 0), (INSTRUCTION_FREE, 0), ag),
                        paper=s.tuned.get(f"{ag} instructed - instruction-free"),
                        extra=_paired_extra(g, (INSTRUCTED, 0), (INSTRUCTION_FREE, 0), ag),
                    ),
                    Part(
                        f"{ag} per-seed ratio instructed / instruction-free",
                        tuple(ratio.values()),
                        "greater",
                        1.0,
                        paper=s.tuned.get(f"{ag} instructed / instruction-free"),
                    ),
                ],
            )
        )
    return out


def instruction_value_report(
    s: Suite, g: Grid, *, seconds: float, command: str, header: Sequence[str], tune: bool
) -> tuple[str, list[dict[str, Any]]]:
    decided = decide(instruction_value_claims(s, g))
    table = [
        "| agent | instructed | instruction-free | paired difference (mean ± 95% t) | bootstrap, P(a > b), seeds × episodes |",
        "|---|---|---|---|---|",
    ]
    ratios = []
    for ag in ("agent_0", "agent_1"):
        a, z = g.per_seed("SR", INSTRUCTED, 0, ag), g.per_seed("SR", INSTRUCTION_FREE, 0, ag)
        d = g.diff_values("SR", (INSTRUCTED, 0), (INSTRUCTION_FREE, 0), ag)
        table.append(
            f"| {ag} | {_ci(t_interval(a.values()))} | {_ci(t_interval(z.values()))} | {_ci(t_interval(d))} | "
            f"{_paired_extra(g, (INSTRUCTED, 0), (INSTRUCTION_FREE, 0), ag) or '—'} |"
        )
        ratios.append(ratio_row(f"{ag}: instructed / instruction-free", a, z))
    lines = [
        _title(s, tune, g.split),
        "",
        _made_by(g, seconds, command),
        "",
        *header,
        "",
        "## Verdicts",
        "",
        *verdict_table(decided),
        "",
        "## What the instruction is worth (SR, no messages)",
        "",
        *table,
        "",
        "## The ratio, seed by seed",
        "",
        *RATIO_HEADER,
        *ratios,
        "",
        *_policy_rows(g, [(p, p, 0) for p in (INSTRUCTED, INSTRUCTION_FREE)]),
        "",
        "The rows: results.csv; the suite's content and the verdicts: suite.json.",
    ]
    return "\n".join(lines) + "\n", decided


# ------------------------------------------------------------------ the addressing suite (N > 2)
TEAM = "team"


def _team_msgs(g: Grid, policy: str, budget: int | None) -> str:
    v = g.ci("messages_per_episode", policy, budget, TEAM)["mean"]
    return "—" if not math.isfinite(v) else f"{v:.2f}"


EQUAL_BUDGET_PAIRS: tuple[tuple[str, int | None], ...] = (("learned", 1), ("learned", 3), ("always", None))
"""(policy, budget) pairs compared across addressing modes: the gate at B = 1, 3 and always at B = ∞."""


def addressing_claims(s: Suite, g: Grid) -> list[Claim]:
    """Per N: direct beats broadcast at equal budget (team SR), and under each mode the contents carry
    information (real against shuffled messages, B = ∞)."""
    from agents.benchmark.suites import ADDRESSING_SIZES

    out = []
    for n in ADDRESSING_SIZES:
        broadcast, direct = s.training(f"broadcast-{n}"), s.training(f"direct-{n}")

        def diff(a: tuple, b: tuple, label: str) -> Part:
            return Part(label, g.diff_values("SR", a, b, TEAM), extra=_paired_extra(g, a, b, TEAM))

        out.append(
            Claim(
                f"With N = {n}, direct addressing beats broadcast at equal budget (team SR; the gate at "
                "B = 1 or 3, or `always` at B = ∞; holds if any holds)",
                [
                    diff(
                        (direct.policy(p), b),
                        (broadcast.policy(p), b),
                        f"{direct.policy(p)} − {broadcast.policy(p)}, B={budget_label(b)}",
                    )
                    for p, b in EQUAL_BUDGET_PAIRS
                ],
                rule=combine_any,
                messages="; ".join(
                    f"{p} B={budget_label(b)}: direct {_team_msgs(g, direct.policy(p), b)}, "
                    f"broadcast {_team_msgs(g, broadcast.policy(p), b)}"
                    for p, b in EQUAL_BUDGET_PAIRS
                ),
            )
        )
        out.append(
            Claim(
                f"With N = {n}, the contents carry information under both modes (team SR, `always` − "
                "`always+shuffled`, B = ∞)",
                [
                    diff(
                        (t.policy("always"), None),
                        (t.policy("always+shuffled"), None),
                        f"{t.policy('always')} − {t.policy('always+shuffled')}, B=∞",
                    )
                    for t in (broadcast, direct)
                ],
            )
        )
    return out


def addressing_report(
    s: Suite, g: Grid, *, seconds: float, command: str, header: Sequence[str], tune: bool
) -> tuple[str, list[dict[str, Any]]]:
    """report.md of the addressing suite, and its decided claims."""
    from agents.benchmark.suites import ADDRESSING_BUDGETS, ADDRESSING_POLICIES, ADDRESSING_SIZES

    decided = decide(addressing_claims(s, g))
    table = [
        "| training / policy | B | n | team SR | SR per agent (agent_0, agent_1, ...) | msg/ep per agent (team mean) |",
        "|---|---|---|---|---|---|",
    ]
    paired = [
        "| direct − broadcast | B | n | mean ± 95% t | bootstrap, P(a > b), seeds × episodes |",
        "|---|---|---|---|---|",
    ]
    for n in ADDRESSING_SIZES:
        agents = [f"agent_{k}" for k in range(n)]
        for mode in ("broadcast", "direct"):
            t = s.training(f"{mode}-{n}")
            entries = [(p, b) for p in ADDRESSING_POLICIES for b in ADDRESSING_BUDGETS] + [("none", 0)]
            for p, b in entries:
                pol = t.policy(p)
                team = g.ci("SR", pol, b, TEAM)
                if not team["n"]:
                    continue
                per_agent = ", ".join(f"{g.ci('SR', pol, b, a)['mean']:.3f}" for a in agents)
                msgs = g.ci("messages_per_episode", pol, b, TEAM)
                table.append(
                    f"| {pol} | {budget_label(b)} | {team['n']} | {_ci(team)} | {per_agent} | {_ci(msgs, 2)} |"
                )
        for p, b in [*((p, b) for p in ADDRESSING_POLICIES for b in ADDRESSING_BUDGETS), ("none", 0)]:
            a, z = (f"direct-{n}/{p}", b), (f"broadcast-{n}/{p}", b)
            d = g.diff_values("SR", a, z, TEAM)
            if d:
                paired.append(
                    f"| N = {n}, {p} | {budget_label(b)} | {len(d)} | {_ci(t_interval(d))} | "
                    f"{_paired_extra(g, a, z, TEAM, full=False) or '—'} |"
                )
    lines = [
        _title(s, tune, g.split),
        "",
        _made_by(g, seconds, command).replace("SR of each agent", "Team SR (the mean over agents)"),
        "",
        *header,
        "",
        "## Verdicts (team SR: the mean of the agents' SR)",
        "",
        *verdict_table(decided, "messages per episode (the team's mean per agent)"),
        "",
        "## SR and messages per episode by training, policy and budget",
        "",
        "`broadcast-N/`: every message reaches every partner and a receiver reads the mean of its inbox; "
        "`direct-N/`: a sender head picks each message's recipients (one unit of budget whatever they are) "
        "and a receiver attends over its per-partner inbox. Budgets are per agent.",
        "",
        *table,
        "",
        "## Paired differences, team SR (direct − broadcast, same N, policy and budget)",
        "",
        *paired,
        "",
        "Per-cell statistics: summary.md; the rows: results.csv; the suite's content and the verdicts: suite.json.",
    ]
    return "\n".join(lines) + "\n", decided
