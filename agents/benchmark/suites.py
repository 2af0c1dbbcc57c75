"""Benchmark suites: frozen, versioned values saying what ``coopvln reproduce --suite NAME`` trains,
evaluates and claims.

A suite is the tune / confirm protocol in code (issue 21, deliverable 2). Its choices (the
training recipes and their extra choices, the policy grids and budgets, the tuning and the
confirmation split and seeds, the quick version, and the tuning-time values its claims are
checked against) are one frozen value; changing any of them means a new ``version``
(``tests/test_suites.py`` keeps a hash of every ``name@version``), so a report made with an
older version is told apart by the tag in its header.

- **Tuning** (``--tune``): ``val_unseen`` with seeds 0-4, where every recipe choice was made
  (docs/variants.md, the history).
- **Confirmation** (the default): the held-out ``test`` split with seeds 100-104, never used
  for a choice. A suite's published numbers (docs/reports/<suite>/) are confirmation runs.

Each :class:`Training` of a suite is one training config (a recipe plus choices, as
``coopvln benchmark`` builds it) with its policy grids; it runs as one benchmark directory.
The suite's *main* training (not prefixed) is the suite directory itself; the others (the
best model trained without messages, the instructed and the instruction-free controls) are
its subdirectories ``<name>/``, and their rows appear in the suite's results.csv with their
policy prefixed ``<name>/`` (e.g. ``no-messages/none``).

The module imports no torch: the CLI lists the suite names from it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

from coopvln_env.errors import ConfigError

ReportKind = Literal["paper", "variant", "instruction-value", "addressing"]


@dataclass(frozen=True)
class Grid:
    """Policies x budgets x protocols evaluated on one training's runs (``baseline`` is always added)."""

    policies: tuple[str, ...]
    budgets: tuple[int | None, ...]
    protocols: tuple[str, ...] = ("closed-loop",)


@dataclass(frozen=True)
class Training:
    """One training config of a suite and what is evaluated on it.

    Attributes:
        name: the benchmark subdirectory and the row prefix (``<name>/<policy>``).
        recipe: a key of :data:`agents.training.recipes.RECIPES` (None: no recipe).
        choices: the TrainConfig fields and model choices given to
            :func:`agents.training.recipes.configure`, as the ``coopvln benchmark`` flags do.
        grids: the policy grids (each one ``BenchmarkSpec``).
        quick_grids: the grids of the quick version (None: the same).
        prefixed: False for the suite's main training (its rows keep their policy names).
        about: what it measures, for the report.
    """

    name: str
    recipe: str | None
    choices: Mapping[str, Any]
    grids: tuple[Grid, ...]
    quick_grids: tuple[Grid, ...] | None = None
    prefixed: bool = True
    about: str = ""

    def grids_for(self, quick: bool) -> tuple[Grid, ...]:
        return self.quick_grids if quick and self.quick_grids is not None else self.grids

    def config(self, quick: bool, base=None):
        """The TrainConfig: the benchmark's base (tiny with ``quick``), the recipe and the choices.

        In the quick version the tiny base's phase-1 length wins over the recipe's floor and
        the choices (a quick run is a smoke test of the pipeline, not of the recipe). ``base``
        replaces the benchmark's base config (tests use a tinier one).
        """
        from agents.benchmark.presets import benchmark_train_config
        from agents.training.recipes import configure

        base = base if base is not None else benchmark_train_config(quick)
        choices = dict(self.choices)
        if quick:
            choices["phase1_updates"] = base.phase1_updates
        return configure(base, self.recipe, **choices)

    def policy(self, name: str) -> str:
        """The name of policy ``name`` of this training in the suite's rows."""
        return f"{self.name}/{name}" if self.prefixed else name


@dataclass(frozen=True)
class Protocol:
    """Where a suite is evaluated: the reported split, the seeds, and splits evaluated beside it."""

    split: str
    seeds: tuple[int, ...]
    extra_splits: tuple[str, ...] = ()


@dataclass(frozen=True)
class Suite:
    """One benchmark suite (see the module docstring).

    Attributes:
        name, version: the tag ``name@version`` in every report's header.
        report: which report builder reads it (``paper``: the paper's Tables 1-4 and claims;
            ``variant``: a communication variant's claims; ``instruction-value``: what the
            instruction is worth; ``addressing``: direct against broadcast messages for N > 2).
        trainings: the training configs (at most one not prefixed: the main one).
        tune, confirm: the tuning and the confirmation protocols.
        guided: the agent whose success messages must raise (variant suites).
        tuned: the tuning-time value of each claim's estimand (docs/variants.md, val_unseen,
            seeds 0-4 or 0-2), tested as the reference value ("tuning-time effect excluded").
        quick_seeds: the quick version evaluates the first seeds of the protocol only.
        quick_max_episodes: and the first episodes of each split.
        about: one line for the report.
    """

    name: str
    version: int
    report: ReportKind
    trainings: tuple[Training, ...]
    tune: Protocol
    confirm: Protocol
    guided: str | None = None
    tuned: Mapping[str, float] = field(default_factory=dict)
    quick_seeds: int = 2
    quick_max_episodes: int = 100
    about: str = ""

    def __post_init__(self) -> None:
        if sum(not t.prefixed for t in self.trainings) > 1:
            raise ConfigError(f"suite {self.name!r}: at most one training may be unprefixed (the main one)")
        if len({t.name for t in self.trainings}) != len(self.trainings):
            raise ConfigError(f"suite {self.name!r}: training names must differ")
        if set(self.tune.seeds) & set(self.confirm.seeds):
            raise ConfigError(f"suite {self.name!r}: confirmation seeds must never be tuning seeds")

    @property
    def tag(self) -> str:
        return f"{self.name}@{self.version}"

    def training(self, name: str) -> Training:
        return next(t for t in self.trainings if t.name == name)

    @property
    def main(self) -> Training | None:
        return next((t for t in self.trainings if not t.prefixed), None)

    def protocol(self, tune: bool) -> Protocol:
        return self.tune if tune else self.confirm

    def seeds(self, tune: bool, quick: bool) -> tuple[int, ...]:
        seeds = self.protocol(tune).seeds
        return seeds[: self.quick_seeds] if quick else seeds

    def specs(
        self,
        training: Training,
        world: dict[str, Any],
        *,
        tune: bool,
        quick: bool,
        threads: int = 1,
        split: str | None = None,
        base=None,
    ):
        """The BenchmarkSpecs of one training (``split`` replaces the protocol's, e.g. on a world
        without a ``test`` split; ``base``: see :meth:`Training.config`)."""
        from agents.benchmark.spec import BenchmarkSpec

        proto = self.protocol(tune)
        splits = (*proto.extra_splits, split or proto.split)
        train = training.config(quick, base).to_dict()
        return [
            BenchmarkSpec(
                world=world,
                train=train,
                policies=g.policies,
                budgets=g.budgets,
                seeds=self.seeds(tune, quick),
                splits=splits,
                protocols=g.protocols,
                max_episodes=self.quick_max_episodes if quick else None,
                threads=threads,
            )
            for g in training.grids_for(quick)
        ]

    def content(self) -> dict[str, Any]:
        """Every choice of the suite as JSON-ready data (hashed by the version test; in suite.json)."""

        def grid(g: Grid) -> dict[str, Any]:
            return {"policies": list(g.policies), "budgets": list(g.budgets), "protocols": list(g.protocols)}

        def proto(p: Protocol) -> dict[str, Any]:
            return {"split": p.split, "seeds": list(p.seeds), "extra_splits": list(p.extra_splits)}

        return {
            "name": self.name,
            "version": self.version,
            "report": self.report,
            "guided": self.guided,
            "trainings": [
                {
                    "name": t.name,
                    "recipe": t.recipe,
                    "choices": dict(sorted(t.choices.items())),
                    "grids": [grid(g) for g in t.grids],
                    "quick_grids": None if t.quick_grids is None else [grid(g) for g in t.quick_grids],
                    "prefixed": t.prefixed,
                }
                for t in self.trainings
            ],
            "tune": proto(self.tune),
            "confirm": proto(self.confirm),
            "tuned": dict(sorted(self.tuned.items())),
            "quick_seeds": self.quick_seeds,
            "quick_max_episodes": self.quick_max_episodes,
        }


TUNING = Protocol("val_unseen", (0, 1, 2, 3, 4))
"""Where every choice was made: val_unseen, training seeds 0-4."""
CONFIRMATION = Protocol("test", (100, 101, 102, 103, 104))
"""Where a suite's published numbers come from: the held-out test split, seeds never tuned on."""

# ------------------------------------------------------------------ the paper's setting
_BUDGETS = (1, 3, 5, None)
MAIN_POLICIES = ("learned", "random", "entropy", "always", "none", "always+shuffled", "always+noise")
ABLATION_POLICIES = ("reinforce", "learned+plain")
OPEN_LOOP_POLICIES = ("learned", "random", "always", "none")

PAPER_GRIDS = (
    Grid((*MAIN_POLICIES, "late"), _BUDGETS),  # Tables 2-4, the claims
    Grid(("learned", "none"), (0,)),  # Table 1's "No Comm"
    Grid(ABLATION_POLICIES, _BUDGETS),  # REINFORCE and plain BCE
    Grid(OPEN_LOOP_POLICIES, (3, None), ("open-loop",)),  # Table 1 beside the closed loop
)
"""The grids of ``coopvln reproduce`` (:func:`reproduce_specs`)."""
PAPER_QUICK_GRIDS = (
    Grid(MAIN_POLICIES, _BUDGETS),
    Grid(("learned", "none"), (0,)),
    Grid(ABLATION_POLICIES, (3,)),
    Grid(OPEN_LOOP_POLICIES, (3, None), ("open-loop",)),
)
"""The grids of ``coopvln reproduce --quick``."""

# ------------------------------------------------------------------ the variants
VARIANT_POLICIES = (
    "learned",
    "random",  # matched per agent on the evaluated split
    "random@team",  # the tuning-time baseline: one team rate, calibrated on train
    "guide-only",  # the informed agents send at every step, the others never (who, not when)
    "entropy",
    "always",
    "none",
    "always+shuffled",
)
VARIANT_BUDGETS = (1, 3, None)
_SILENT = (Grid(("none",), (0,)),)
"""A model evaluated without messages (budget 0; the benchmark adds ``baseline``)."""

# The instruction-value control (docs/variants.md "What is the instruction worth?", rows A and
# Z): the guided recipes' training without messages (uniform partner headings, 400 mixed
# phase-1 updates), with and without the instruction.
_CONTROL_CHOICES = MappingProxyType(
    {"partner_heading": "uniform", "phase1_updates": 400, "phase1_mode": "mixed"}
)
INSTRUCTED = Training(
    "instructed",
    "paper",
    _CONTROL_CHOICES,
    _SILENT,
    about="every agent hears the whole instruction, trained and evaluated without messages (A)",
)
INSTRUCTION_FREE = Training(
    "instruction-free",
    "instruction-free",
    _CONTROL_CHOICES,
    _SILENT,
    about="nobody observes the instruction, the same training (Z)",
)


LABEL_POLICIES = ("learned", "random", "guide-only")
"""What a label-rule training is evaluated with: its gate and the two baselines that tell *when*
from *who* (``random`` matched per agent, ``guide-only``)."""
LABEL_BUDGETS = (1, 3)


def _controls(extra: Mapping[str, Any]) -> tuple[Training, Training]:
    """The instructed and instruction-free controls, with a suite's ``extra`` choices."""
    if not extra:
        return INSTRUCTED, INSTRUCTION_FREE
    choices = MappingProxyType({**_CONTROL_CHOICES, **extra})
    return (
        dataclasses.replace(INSTRUCTED, choices=choices),
        dataclasses.replace(INSTRUCTION_FREE, choices=choices),
    )


def _variant(
    name: str,
    guided: str,
    tuned: Mapping[str, float],
    about: str,
    *,
    recipe: str | None = None,
    extra: Mapping[str, Any] = MappingProxyType({}),
    label_rules: tuple[str, ...] = (),
) -> Suite:
    """A variant suite: the recipe, the best model trained without messages, the two controls
    and, per rule of ``label_rules``, the recipe trained with that phase-2 label (``<rule>-label``).

    ``recipe`` is the training recipe (default: the suite's name); ``extra`` choices enter every
    training (e.g. talk rounds), so the controls differ from the recipe in messages only.
    """
    recipe = recipe or name
    instructed, instruction_free = _controls(extra)
    no_messages = {"phase1_messages": "off", **({"message_memory": False} if recipe == "split" else {})}
    labels = tuple(
        Training(
            f"{rule}-label",
            recipe,
            MappingProxyType({**extra, "label_rule": rule}),
            (Grid(LABEL_POLICIES, LABEL_BUDGETS),),
            about=f"the recipe with the {rule} hindsight label (`--label-rule {rule}`)",
        )
        for rule in label_rules
    )
    return Suite(
        name,
        1,
        "variant",
        (
            Training(
                "recipe",
                recipe,
                MappingProxyType(dict(extra)),
                (Grid(VARIANT_POLICIES, VARIANT_BUDGETS),),
                prefixed=False,
                about=f"the {recipe} recipe (`--instruction-access {recipe}`)"
                + "".join(f", {k}={v}" for k, v in extra.items()),
            ),
            # docs/history/variants-tuning.md rows N and P0: `--phase1-messages off` (and under
            # split `--no-message-memory`), `--policies none --budgets 0`.
            Training(
                "no-messages",
                recipe,
                MappingProxyType({**extra, **no_messages}),
                _SILENT,
                about="the best model trained without messages: the recipe with phase 1 silent, budget 0",
            ),
            instructed,
            instruction_free,
            *labels,
        ),
        TUNING,
        CONFIRMATION,
        guided=guided,
        tuned=MappingProxyType(dict(tuned)),
        about=about,
    )


# ------------------------------------------------------------------ addressed messages (N > 2)
ADDRESSING_SIZES = (3, 4)
ADDRESSING_POLICIES = ("learned", "always", "always+shuffled")
ADDRESSING_BUDGETS = (1, 3, None)
DIRECT_CHOICES = MappingProxyType(
    {"addressing": "direct", "message_aggregation": "attention", "address_head": True}
)
"""Issue 17's addressed messages as a whole: a recipient mask chosen by a sender head, read by
TarMAC-style attention over the per-partner inbox (against the env's broadcast and the mean)."""


def addressing_training(mode: str, n: int) -> Training:
    """The split recipe with ``n`` agents (each hears its share of the sentences), ``mode`` broadcast or direct."""
    choices = {"num_agents": n, **(DIRECT_CHOICES if mode == "direct" else {})}
    return Training(
        f"{mode}-{n}",
        "split",
        MappingProxyType(choices),
        (Grid(ADDRESSING_POLICIES, ADDRESSING_BUDGETS), *_SILENT),
        about=f"N = {n}, "
        + (
            "direct: a sender head picks the recipients, receivers attend over their inbox"
            if mode == "direct"
            else "broadcast: every message to every partner, the mean of the inbox"
        ),
    )


SUITES: Mapping[str, Suite] = MappingProxyType(
    {
        "paper": Suite(
            "paper",
            1,
            "paper",
            (
                Training(
                    "paper",
                    "paper",
                    MappingProxyType({}),
                    PAPER_GRIDS,
                    PAPER_QUICK_GRIDS,
                    prefixed=False,
                    about="the paper's setting: every agent hears the whole instruction",
                ),
            ),
            Protocol("val_unseen", TUNING.seeds, ("val_seen",)),
            Protocol("test", CONFIRMATION.seeds, ("val_seen",)),
            about="the paper's Tables 1-4 and claims (val_seen: Table 1's seen column)",
        ),
        # Tuning-time values: docs/variants.md, val_unseen, the leader rows L / N (3 seeds), the
        # split rows PM / P0 (5 seeds); `random` was then matched per team (now `random@team`).
        "leader": _variant(
            "leader",
            "agent_1",
            {
                "always - no-messages": 0.020,
                "always+shuffled - no-messages": -0.025,
                "always - always+shuffled": 0.046,
                "learned - random@team, B=1": -0.009,
                "learned - random@team, B=3": -0.015,
            },
            "only agent_0 hears the instruction; agent_1 must be guided",
        ),
        "split": _variant(
            "split",
            "agent_0",
            {
                "always - no-messages": 0.041,
                "always+shuffled - no-messages": -0.025,
                "always - always+shuffled": 0.066,
                "learned - random@team, B=1": 0.022,
                "learned - random@team, B=3": 0.022,
                "fraction of the withheld part recovered": 0.52,
            },
            "agent_0 hears the first sentences, agent_1 the last (the goal); agent_0 must be guided",
        ),
        # Issue 17: talk before moving, and a label that asks who holds what the partner needs.
        # Chosen before any measurement (one talk round; the counterfactual rule beside the
        # paper's and the sender's), so no tuning-time value exists: the verdicts have three
        # outcomes.
        "leader-talk": _variant(
            "leader-talk",
            "agent_1",
            {},
            "the leader variant with one talk round before the first move, and three label rules",
            recipe="leader",
            extra=MappingProxyType({"talk_rounds": 1}),
            label_rules=("counterfactual", "sender"),
        ),
        "split-counterfactual": _variant(
            "split-counterfactual",
            "agent_0",
            {},
            "the split variant with the counterfactual and sender labels beside the paper's",
            recipe="split",
            label_rules=("counterfactual", "sender"),
        ),
        # Issue 17, item 3: chosen before any measurement (the split recipe as it is, the
        # TarMAC-style receiver and the sender head as a whole), so no tuning-time value exists.
        "addressing": Suite(
            "addressing",
            1,
            "addressing",
            tuple(addressing_training(mode, n) for n in ADDRESSING_SIZES for mode in ("broadcast", "direct")),
            TUNING,
            CONFIRMATION,
            about="split with N = 3 and N = 4 agents: direct (addressed) against broadcast messages at equal budget",
        ),
        "instruction-free": Suite(
            "instruction-free",
            1,
            "instruction-value",
            (INSTRUCTED, INSTRUCTION_FREE),
            TUNING,
            CONFIRMATION,
            tuned=MappingProxyType(
                {
                    "agent_0 instructed - instruction-free": 0.127,
                    "agent_1 instructed - instruction-free": 0.112,
                    "agent_0 instructed / instruction-free": 2.19,
                }
            ),
            about="what the instruction is worth: instructed vs instruction-free SR per agent",
        ),
    }
)
"""Every suite by name."""
SUITE_NAMES = tuple(SUITES)


def suite(name: str) -> Suite:
    """The suite ``name`` (a ConfigError naming the known ones otherwise)."""
    if name not in SUITES:
        raise ConfigError(f"unknown suite {name!r}; choose one of {', '.join(SUITE_NAMES)}")
    return SUITES[name]


def reproduce_specs(
    world: dict[str, Any], *, quick: bool, seeds: tuple[int, ...] | None, threads: int
) -> list:
    """The grids ``reproduce`` runs into one directory (each also evaluates ``baseline``).

    main: the paper's policies and the message controls at B = 1, 3, 5, unlimited (Tables 2-4,
    the claims); no-comm: B = 0 (Table 1's "No Comm"); ablation: REINFORCE and plain BCE
    (at B = 3 with ``--quick``, every budget otherwise); open loop: Table 1 beside the closed loop.
    The grids are the ``paper`` suite's (:data:`agents.benchmark.suites.PAPER_GRIDS`); without
    ``--suite`` they run on val_seen and val_unseen with seeds 0-2 (``--quick``: 0-1) and the
    training config without a recipe tag, as ``coopvln reproduce`` always has.
    """
    from agents.benchmark.presets import benchmark_train_config
    from agents.benchmark.spec import BenchmarkSpec

    train = benchmark_train_config(quick).to_dict()
    seeds = seeds or ((0, 1) if quick else (0, 1, 2))
    common: dict[str, Any] = dict(
        world=world,
        train=train,
        seeds=seeds,
        splits=("val_seen", "val_unseen"),
        max_episodes=100 if quick else None,
        threads=threads,
    )
    grids = PAPER_QUICK_GRIDS if quick else PAPER_GRIDS
    return [
        BenchmarkSpec(policies=g.policies, budgets=g.budgets, protocols=g.protocols, **common) for g in grids
    ]
