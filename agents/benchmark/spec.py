"""What a benchmark is: the grid axes, the pseudo-policies, cell keys and the settings file.

A *cell* is one closed-loop (or open-loop) evaluation: protocol x split x policy x budget x
seed. A policy name is a registered gate (:func:`agents.gating.gate_names`), optionally with one
modifier after a ``+``:

- ``always+shuffled`` / ``always+noise``: the gate's messages replaced by a real message of an
  unrelated episode, or by Gaussian noise of the same scale (controls: information vs noise);
- ``learned+plain``: the learned gate of a run trained with the paper's plain BCE instead of
  the class-balanced BCE (the gate-loss ablation).

``baseline`` is added to every grid: the same weights as ``learned`` run with the
environment's budget at 0, an evaluation independent of the ``none`` gate; every alignment
gain Delta_t is measured against it, so Delta(none) = 0 is a check, not an identity.
Policies on other weights get their own (``baseline:reinforce``, ``baseline:learned-plain``).
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.flags import parse_budget
from agents.options import MAX_SEED, MESSAGE_CONTROLS, PROTOCOLS  # noqa: F401  (re-exported)
from coopvln_env.errors import ConfigError, RunDirectoryError

GATE_LOSS_MODIFIERS = ("plain",)
BASELINE = "baseline"
DEFAULT_POLICIES = ("learned", "random", "entropy", "always", "none", "late", "reinforce")
CONTROL_POLICIES = ("always+shuffled", "always+noise", "learned+plain")
AGENT_TEAM = "team"


@dataclass(frozen=True)
class PolicySpec:
    """How a (pseudo-)policy name is evaluated: which gate, which run, which message contents."""

    name: str
    gate: str
    message_control: str | None = None
    gate_loss: str | None = None  # None = the TrainConfig default
    baseline_of: str | None = None  # a baseline: the run kind whose weights it runs silent

    @property
    def run_kind(self) -> str:
        """The run directory kind whose weights the cell uses."""
        if self.baseline_of is not None:
            return self.baseline_of
        if self.gate == "reinforce":
            return "reinforce"
        return "learned-plain" if self.gate_loss == "plain" else "learned"

    @property
    def env_budget_zero(self) -> bool:
        return self.baseline_of is not None

    @property
    def baseline(self) -> str:
        """The baseline policy its alignment is measured against (same weights, env budget 0)."""
        return baseline_name(self.run_kind)


def baseline_name(run_kind: str) -> str:
    """``baseline`` for the hindsight run's weights, ``baseline:reinforce`` etc. for the others."""
    return BASELINE if run_kind == "learned" else f"{BASELINE}:{run_kind}"


def parse_policy(name: str) -> PolicySpec:
    """``learned``, ``always+noise``, ``learned+plain``, ``baseline`` ... -> PolicySpec."""
    if name == BASELINE or name.startswith(BASELINE + ":"):
        kind = name.partition(":")[2] or "learned"
        if kind not in ("learned", "reinforce", "learned-plain"):
            raise ConfigError(
                f"unknown baseline {name!r}; the run kinds are learned, reinforce, learned-plain"
            )
        return PolicySpec(name, "none", baseline_of=kind)
    gate, _, mod = name.partition("+")
    from agents.gating import gate_names  # torch: only when a policy is parsed

    if gate not in gate_names():  # read now: gates registered after import count too
        raise ConfigError(f"unknown policy {name!r}: {gate!r} is not a gate ({', '.join(gate_names())})")
    if not mod:
        return PolicySpec(name, gate)
    if mod in MESSAGE_CONTROLS:
        return PolicySpec(name, gate, message_control=mod)
    if mod in GATE_LOSS_MODIFIERS:
        if gate != "learned":
            raise ConfigError(f"policy {name!r}: '+{mod}' (the gate loss) applies to 'learned' only")
        return PolicySpec(name, gate, gate_loss=mod)
    raise ConfigError(
        f"policy {name!r}: unknown modifier {mod!r}; use one of {MESSAGE_CONTROLS + GATE_LOSS_MODIFIERS}"
    )


MAX_SEEDS = 10_000
"""More training seeds than any grid needs; a longer range is a typo, refused before it is built."""


def _items(text: str, flag: str, what: str) -> list[str]:
    """The comma-separated items of ``text``; an empty item or an empty list is an error naming ``flag``."""
    parts = [p.strip() for p in text.split(",")]
    if not any(parts):
        raise ConfigError(f"{flag} {text!r}: no {what} given")
    if not all(parts):
        raise ConfigError(f"{flag} {text!r}: an empty item between commas")
    return parts


def parse_budgets(text: str, flag: str = "--budgets") -> tuple[int | None, ...]:
    """``"0,1,3,5,none"`` -> (0, 1, 3, 5, None); ``none``/``inf``/``unlimited`` is unlimited."""
    return tuple(dict.fromkeys(parse_budget(part, flag) for part in _items(text, flag, "budget")))


def parse_seeds(text: str, flag: str = "--seeds") -> tuple[int, ...]:
    """``"0-4"`` -> (0, 1, 2, 3, 4); ``"0,2,7"`` and mixes such as ``"0-2,5"`` work too.

    Seeds are ints in [0, :data:`MAX_SEED`]; a range must not be empty (``3-1``), and the whole
    list holds at most :data:`MAX_SEEDS` seeds.
    """
    out: list[int] = []
    for part in _items(text, flag, "seed"):
        lo, dash, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi if dash else lo)
        except ValueError:
            raise ConfigError(
                f"{flag} {text!r}: {part!r} is not a seed; use a range '0-4' or a list '0,1,2'"
            ) from None
        if not (0 <= a <= MAX_SEED and 0 <= b <= MAX_SEED):
            raise ConfigError(f"{flag} {text!r}: seeds must lie in [0, {MAX_SEED}]")
        if b < a:
            raise ConfigError(f"{flag} {text!r}: the range {part!r} is empty")
        if len(out) + (b - a + 1) > MAX_SEEDS:
            raise ConfigError(f"{flag} {text!r}: more than {MAX_SEEDS} seeds")
        out.extend(range(a, b + 1))
    return tuple(dict.fromkeys(out))


def parse_list(text: str, flag: str = "--policies", what: str = "name") -> tuple[str, ...]:
    """``"a,b,a"`` -> ("a", "b"); an empty list or an empty item is an error naming ``flag``."""
    return tuple(dict.fromkeys(_items(text, flag, what)))


def budget_label(budget: int | None) -> str:
    """The budget as written in file names and CSV cells: ``0``, ``3``, ``none``."""
    return "none" if budget is None else str(budget)


def budget_sort_key(budget: int | None) -> float:
    return float("inf") if budget is None else float(budget)


@dataclass(frozen=True)
class CellKey:
    """One evaluation of the grid."""

    protocol: str
    split: str
    policy: str
    budget: int | None
    seed: int

    @property
    def file_name(self) -> str:
        pol = self.policy.replace("+", "_").replace(":", "-")
        return f"{self.protocol}__{self.split}__{pol}__B{budget_label(self.budget)}__s{self.seed}.npz"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CellKey:
        return cls(d["protocol"], d["split"], d["policy"], d["budget"], int(d["seed"]))


@dataclass(frozen=True)
class BenchmarkSpec:
    """A benchmark: grid axes plus the settings that decide what every cell computes.

    Attributes:
        world: the world flags (``world``, ``world_seed``, ``connectivity``, ``r2r``,
            ``features``, ``feature_dtype``) as given to :func:`coopvln_env.worlds.load_world`.
        train: the base ``TrainConfig`` as a dict (seed, budget, gate kind and gate loss are
            set per run); ``threads``, ``device`` and ``env_backend`` are not part of a cell's identity.
        policies, budgets, seeds, splits, protocols: the grid axes; they may grow between two
            runs of the same benchmark directory (only the new cells are computed).
        max_episodes: evaluate the first episodes of each split only (None = every episode).
        num_envs: episodes stepped together in evaluation.
        threads: torch threads per worker.
    """

    world: dict[str, Any]
    train: dict[str, Any]
    policies: tuple[str, ...] = DEFAULT_POLICIES
    budgets: tuple[int | None, ...] = (0, 1, 3, 5, None)
    seeds: tuple[int, ...] = (0, 1, 2)
    splits: tuple[str, ...] = ("val_seen", "val_unseen")
    protocols: tuple[str, ...] = ("closed-loop",)
    max_episodes: int | None = None
    num_envs: int = 64
    threads: int = 1

    def __post_init__(self) -> None:
        for p in self.policies:
            parse_policy(p)
        for p in self.protocols:
            if p not in PROTOCOLS:
                raise ConfigError(f"unknown protocol {p!r}; choose one of {PROTOCOLS}")
        if self.threads < 1 or self.num_envs < 1:
            raise ConfigError("threads and num_envs must be >= 1")

    @property
    def all_policies(self) -> tuple[str, ...]:
        """The asked policies plus the alignment baseline of every run kind they use."""
        kinds = dict.fromkeys(["learned", *(parse_policy(p).run_kind for p in self.policies)])
        return tuple(dict.fromkeys((*self.policies, *(baseline_name(k) for k in kinds))))

    def cells(self) -> list[CellKey]:
        """Every cell of the grid, in a fixed order (the order of results.csv)."""
        return [
            CellKey(pr, sp, po, b, s)
            for pr in self.protocols
            for sp in self.splits
            for po in self.all_policies
            for b in self.budgets
            for s in self.seeds
        ]

    def identity(self) -> dict[str, Any]:
        """The settings two runs of one benchmark directory must share (the axes may differ)."""
        train = {
            k: v
            for k, v in self.train.items()
            if k not in ("threads", "device", "env_backend", "seed", "budget")
        }
        return {
            "world": self.world,
            "train": train,
            "max_episodes": self.max_episodes,
            "num_envs": self.num_envs,
        }


SETTINGS_FILE = "benchmark.json"
SETTINGS_KEY = "settings"
"""Where a cell's meta records the settings it was computed with (:func:`settings_record`)."""


def settings_record(spec: BenchmarkSpec) -> dict[str, Any]:
    """The settings every cell and run of a benchmark directory is made with, as plain JSON
    (:meth:`BenchmarkSpec.identity`): saved in ``benchmark.json`` and in every cell file."""
    return json.loads(json.dumps(spec.identity()))


def _with_new_defaults(saved: dict[str, Any], requested: dict[str, Any]) -> dict[str, Any]:
    """A saved training identity with the TrainConfig fields added since it was written filled
    in at their defaults, which is what that directory's runs were trained with."""
    from agents.training import TrainConfig

    defaults = TrainConfig().to_dict()
    out = {k: (defaults[k] if k in defaults else None) for k in requested if k not in saved}
    out.update(saved)
    if isinstance(out.get("model"), dict) and isinstance(requested.get("model"), dict):
        model = {k: defaults["model"].get(k) for k in requested["model"] if k not in out["model"]}
        out["model"] = {**model, **out["model"]}
    return out


def settings_differences(saved: Any, requested: dict[str, Any]) -> str:
    """``""`` when a saved settings record equals ``requested``; else what differs, in words.

    A record that is not a JSON object, or misses a part, differs in every part it lacks.
    """
    if not isinstance(saved, dict):
        return f"the record is {type(saved).__name__}, not a JSON object"
    saved = dict(saved)
    if isinstance(saved.get("train"), dict) and isinstance(requested.get("train"), dict):
        saved["train"] = _with_new_defaults(saved["train"], requested["train"])
    diff = sorted(k for k in set(saved) | set(requested) if saved.get(k) != requested.get(k))
    parts = []
    for k in diff:
        a, b = saved.get(k), requested.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            sub = sorted(f for f in set(a) | set(b) if a.get(f) != b.get(f))
            parts.append("; ".join(f"{k}.{f}: saved {a.get(f)!r} != requested {b.get(f)!r}" for f in sub))
        else:
            parts.append(f"{k}: saved {a!r} != requested {b!r}")
    return "; ".join(parts)


def check_settings(out_dir: Path, spec: BenchmarkSpec) -> bool:
    """Check ``benchmark.json`` against the requested settings; reads only.

    Returns:
        Whether the file is missing (then :func:`write_settings` creates it, once the cells' and
        runs' own settings records have been checked too).

    Raises:
        RunDirectoryError: the directory holds a benchmark made with other settings, or its
            settings file is unreadable, malformed or not a settings record (saying how to proceed).
    """
    from coopvln_env.errors import DataError
    from coopvln_env.io import read_json

    path = out_dir / SETTINGS_FILE
    if not os.path.lexists(path):
        return True
    try:
        data = read_json(path, "benchmark settings file", expect=dict)
    except DataError as exc:
        raise RunDirectoryError(
            f"{exc}; delete it to rebuild it (every cell and run records its own settings, which are "
            "checked) or use another --out"
        ) from None
    saved = data.get("identity")
    if not isinstance(saved, dict):
        raise RunDirectoryError(
            f"benchmark settings file {path} holds no settings record ('identity' object); delete it "
            "to rebuild it from the cells' and runs' own records, or use another --out"
        )
    detail = settings_differences(saved, settings_record(spec))
    if detail:
        raise RunDirectoryError(
            f"benchmark directory {out_dir} was made with other settings ({detail}); "
            "use another --out or the same settings"
        )
    return False


def write_settings(out_dir: Path, spec: BenchmarkSpec) -> Path:
    """Write ``benchmark.json`` (the settings record and the last grid's axes); not at all when
    the file already holds exactly that (a finished benchmark on a read-only mount)."""
    from coopvln_env.io import atomic_write_text

    axes = {
        "policies": list(spec.policies),
        "budgets": [budget_label(b) for b in spec.budgets],
        "seeds": list(spec.seeds),
        "splits": list(spec.splits),
        "protocols": list(spec.protocols),
    }
    text = json.dumps({"identity": settings_record(spec), "last_axes": axes}, indent=2) + "\n"
    return atomic_write_text(
        out_dir / SETTINGS_FILE, text, skip_unchanged=True, what="benchmark settings file"
    )
