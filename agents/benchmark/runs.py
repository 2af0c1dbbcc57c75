"""Training what a benchmark needs: one phase 1 per seed, phases 2-3 per seed x budget x kind.

Layout under the benchmark directory::

    runs/seed{S}/phase1/                 phase 1 only (shared by every budget and kind)
    runs/seed{S}/{kind}-B{budget}/       forked from it; phases 2-3 (kind: learned,
                                         reinforce, learned-plain)

Directories of one queue whose phase 1 is the same (:func:`phase1_signature`: a suite's
trainings that differ in a phase-2 choice only, such as the label rule) train it once; the
others get a copy (:func:`copy_phase1`), as bit-identical as training it again.

A run whose ``checkpoints/phase3.pt`` and ``gate_stats.json`` exist is reused once its own
settings record agrees (:func:`check_run`: ``config.json``, the whole TrainConfig, against the
one the benchmark asks for, and ``world.json`` against the world); an interrupted one resumes
through :func:`agents.training.train` (which skips finished phases and checks the same files).
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.benchmark.spec import BenchmarkSpec, budget_label, parse_policy
from coopvln_env.errors import ConfigError, DataError, RunDirectoryError

logger = logging.getLogger(__name__)

RUN_KINDS = ("learned", "reinforce", "learned-plain")


@dataclass(frozen=True)
class RunKey:
    """One training run: ``kind`` ``phase1`` is the shared imitation phase of a seed."""

    seed: int
    kind: str
    budget: int | None = None

    def path(self, root: Path) -> Path:
        base = root / "runs" / f"seed{self.seed}"
        return (
            base / "phase1" if self.kind == "phase1" else base / f"{self.kind}-B{budget_label(self.budget)}"
        )


def train_config(spec: BenchmarkSpec, key: RunKey):
    """The TrainConfig of a run (the spec's base config with seed, budget, gate kind, loss)."""
    from agents.training import TrainConfig

    base = TrainConfig.from_dict(spec.train).replace(seed=key.seed, threads=spec.threads)
    if key.kind == "phase1":
        return base.replace(budget=None)
    changes: dict[str, Any] = {"budget": key.budget}
    if key.kind == "reinforce":
        changes["gate_kind"] = "reinforce"
    if key.kind == "learned-plain":
        if "gate_loss" not in {f.name for f in dataclasses.fields(TrainConfig)}:
            raise ConfigError("'learned+plain' needs TrainConfig.gate_loss, which this version lacks")
        changes["gate_loss"] = "plain"
    return base.replace(**changes)


def needed_runs(spec: BenchmarkSpec) -> tuple[list[RunKey], list[RunKey]]:
    """(phase-1 runs, forked runs) the grid's cells read, in a fixed order."""
    kinds = list(dict.fromkeys(parse_policy(p).run_kind for p in spec.all_policies))
    phase1 = [RunKey(s, "phase1") for s in spec.seeds]
    forks = [RunKey(s, k, b) for s in spec.seeds for b in spec.budgets for k in kinds]
    return phase1, forks


def phase1_signature(spec: BenchmarkSpec, key: RunKey) -> str:
    """What a seed's phase 1 depends on (the world, the phase-1 fields and the model): two runs of
    any directories with one signature train the same phase 1 bit for bit, so one can copy it."""
    import json

    from agents.training import PHASE1_FIELDS

    cfg = train_config(spec, RunKey(key.seed, "phase1")).to_dict()
    fields = {k: v for k, v in cfg.items() if k in PHASE1_FIELDS or k == "model"}
    return json.dumps({"world": spec.world, "phase1": fields}, sort_keys=True, default=str)


PHASE1_RECORDS = ("world.json", "metrics.jsonl", "summary.json")
"""The files of a phase-1 run besides its checkpoint and config (copied with it)."""


def copy_phase1(spec: BenchmarkSpec, source: Path, root: Path, key: RunKey) -> Path:
    """Give ``root`` the phase 1 of seed ``key.seed`` that directory ``source`` trained.

    The copy is the source's checkpoint re-stamped with this directory's config
    (:func:`agents.training.fork_run`, which refuses a config that differs in a phase-1 field)
    and its records; the checkpoint, which marks the run finished, is written last, so a copy
    interrupted half way is simply made again.
    """
    import shutil

    from agents.training import fork_run

    src, dst = key.path(source), key.path(root)
    dst.mkdir(parents=True, exist_ok=True)
    for name in PHASE1_RECORDS:
        if (src / name).exists():
            shutil.copyfile(src / name, dst / name)
    return fork_run(src, dst, train_config(spec, key))


def run_finished(root: Path, key: RunKey) -> bool:
    d = key.path(root)
    if key.kind == "phase1":
        return (d / "checkpoints" / "phase1.pt").exists()
    return (d / "checkpoints" / "phase3.pt").exists() and (d / "gate_stats.json").exists()


def check_run(
    root: Path, key: RunKey, spec: BenchmarkSpec, world_record: dict[str, Any] | None = None
) -> None:
    """Check a run directory's settings record before it is reused or resumed (reads only).

    ``config.json`` must hold the TrainConfig :func:`train_config` asks for (the fields that do
    not change what is computed, such as threads and device, excepted); with ``world_record``
    (:func:`agents.training.run.world_record` of the benchmark's world) ``world.json`` must agree
    with it. A directory without ``config.json`` that holds no finished run is simply trained.

    Raises:
        RunDirectoryError: the record is missing (of a finished run), unreadable, not a
            TrainConfig, or different; the message names the run and says how to proceed.
    """
    from agents.training.checkpoint import WORLD_RECORD, config_differences
    from coopvln_env.io import read_json

    d = key.path(root)
    retrain = f"delete {d} to train it again with these settings, or use another --out"
    path = d / "config.json"
    if not os.path.lexists(path):
        if run_finished(root, key):
            raise RunDirectoryError(f"finished run {d} records no settings (no config.json); {retrain}")
        return
    try:
        saved = read_json(path, "run config file", expect=dict)
        diff = config_differences(saved, train_config(spec, key))
    except DataError as exc:
        raise RunDirectoryError(f"{exc}; {retrain}") from None
    except (ConfigError, TypeError, ValueError) as exc:
        raise RunDirectoryError(
            f"run config file {path} does not hold a TrainConfig ({exc}); {retrain}"
        ) from None
    if diff:
        detail = ", ".join(f"{k}: saved {a!r} != requested {b!r}" for k, (a, b) in sorted(diff.items()))
        raise RunDirectoryError(f"run {d} was trained with other settings ({detail}); {retrain}")
    world_path = d / WORLD_RECORD
    if world_record is None or not os.path.lexists(world_path):
        return
    try:
        saved_world = read_json(world_path, "run world file", expect=dict)
    except DataError as exc:
        raise RunDirectoryError(f"{exc}; {retrain}") from None
    wdiff = {
        k: (saved_world[k], v) for k, v in world_record.items() if k in saved_world and saved_world[k] != v
    }
    if wdiff:
        detail = ", ".join(f"{k}: saved {a!r} != requested {b!r}" for k, (a, b) in sorted(wdiff.items()))
        raise RunDirectoryError(f"run {d} was trained on another world ({detail}); {retrain}")


def train_one(world, spec: BenchmarkSpec, root: Path, key: RunKey) -> Path:
    """Train (or resume) one run; a forked run starts from its seed's phase 1."""
    from agents.training import fork_run, train

    cfg = train_config(spec, key)
    out = key.path(root)
    if key.kind == "phase1":
        return train(world, cfg, out, phases=(1,))
    if not (out / "checkpoints" / "phase1.pt").exists():
        fork_run(RunKey(key.seed, "phase1").path(root), out, cfg)
    return train(world, cfg, out, phases=(2, 3))


def run_for_cell(root: Path, seed: int, policy: str, budget: int | None) -> Path:
    return RunKey(seed, parse_policy(policy).run_kind, budget).path(root)
