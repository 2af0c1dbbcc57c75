"""The paper's Algorithm 1 in three phases, on the vectorized core, resumable.

Phase 1 (:func:`agents.training.imitation.phase1`): imitation learning of the backbone
without messages (budget 0), teacher forcing, student forcing or a mix. Phase 2
(:func:`agents.training.gate_phase.phase2`): roll the phase-1 policy out on training episodes
without messages, label every step with the hindsight rule and train the gate (or train a
REINFORCE gate instead). Phase 3 (:func:`agents.training.imitation.phase3`): fine-tune the
backbone (shared by all agents) with the gate frozen, messages delivered through the
environment's budget at the steps the gate picks, imitation loss for every agent. Then
:func:`agents.training.calibration.calibrate` measures the gate's firing rate in closed loop
(for the matched-rate random gate) and calibrates the entropy gate to it.

Run directory::

    config.json          the TrainConfig (checked on resume)
    metrics.jsonl        one JSON object per line (phase, update, loss, SR, timings)
    checkpoints/phase{1,2,3}.pt          end of each phase
    checkpoints/phase{1,3}.partial.pt    every ``checkpoint_every`` updates (resume point)
    gate_stats.json      firing rate, entropy threshold, gate report (for evaluation)
    summary.json         validation numbers and timings of each phase
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from pathlib import Path

import torch

from agents.training.calibration import calibrate
from agents.training.checkpoint import (
    RunLock,
    atomic_write_json,
    check_run_dir,
    load_checkpoint,
    save_checkpoint,
)
from agents.training.config import RUN_ENV_FIELDS, TrainConfig
from agents.training.errors import ConfigMismatchError, CorruptCheckpointError, MissingCheckpointError
from agents.training.gate_phase import phase2
from agents.training.imitation import phase1, phase3
from agents.training.run import Run
from agents.training.run import (
    world_fingerprint as world_fingerprint,
)  # agents.evaluation imports it from here
from agents.training.signals import interrupted, stop_on_signals, stop_requested
from coopvln_env.errors import ConfigError
from coopvln_env.io import remove_stale_temps
from coopvln_env.worlds import World

logger = logging.getLogger(__name__)

PHASES = {1: phase1, 2: phase2, 3: phase3}


def train(
    world: World,
    config: TrainConfig,
    out_dir: str | Path,
    phases: Iterable[int] = (1, 2, 3),
    *,
    progress: bool = True,
) -> Path:
    """Train (or resume) a run: the phases asked for, in order; returns the run directory.

    Args:
        world: a loaded ``coopvln_env`` World (with features and a vocabulary).
        config: the TrainConfig; saved as ``out_dir/config.json`` (an existing one must match).
        out_dir: the run directory (created if needed). A run interrupted there resumes from its
            last checkpoint when ``train`` is called again with the same config.
        phases: which of 1, 2, 3 to run; a later phase loads the earlier phase's checkpoint.
        progress: show progress on stderr (a bar on a terminal, else one line per
            ``log_every`` updates and per phase end); False for callers that report their own.

    Raises:
        ConfigError: a phase outside 1, 2, 3.
        ConfigMismatchError: ``out_dir`` holds a run made with another config.
        MissingCheckpointError: a phase needs an earlier phase that has not been run (also a
            FileNotFoundError).
    """
    wanted = sorted({int(p) for p in phases})
    bad = [p for p in wanted if p not in PHASES]
    if bad or not wanted:
        raise ConfigError(f"phases must be among 1, 2, 3; got {list(phases)}")
    with RunLock(out_dir), stop_on_signals():
        # Locked: no other process writes here, so temp files are a killed writer's leftovers.
        for d in (Path(out_dir), Path(out_dir) / "checkpoints"):
            for stale in remove_stale_temps(d):
                logger.info("removed %s, left by an interrupted write", stale)
        run = Run.open(world, config, out_dir, show_progress=progress)
        old_threads = torch.get_num_threads()
        torch.set_num_threads(config.threads)
        try:
            cuda = [run.device.index or 0] if run.device.type == "cuda" else []
            with torch.random.fork_rng(devices=cuda):
                torch.manual_seed(config.seed)
                run_phases(run, wanted)
        finally:
            torch.set_num_threads(old_threads)
            run.log.close()
    return run.run_dir


def run_phases(run: Run, phases: list[int]) -> None:
    """Load the checkpoint below the first phase, run (or load) each phase, then calibrate."""
    load_previous_phase(run, phases[0])
    ran = False
    for p in phases:
        if stop_requested():
            raise interrupted(f"before phase {p} (phases before it are saved)")
        done = run.ckpt_dir / f"phase{p}.pt"
        if done.exists():
            logger.info("phase %d already done (%s); loading it", p, done)
            try:
                run.load(done)
                continue
            except CorruptCheckpointError as exc:
                # Phases are deterministic from their start: running it again gives the same file.
                logger.warning("%s; running phase %d again", exc, p)
        ran = True
        # Each phase draws from its own stream, so a phase restarted from scratch after an
        # interruption draws what it would have drawn in an uninterrupted run.
        torch.manual_seed(run.config.seed * 1000 + p)
        t0 = time.perf_counter()
        PHASES[p](run)
        run.summary.setdefault("seconds", {})[f"phase{p}"] = time.perf_counter() - t0
        run.save_phase(p)
    if 2 in phases or 3 in phases:
        if ran or not (run.run_dir / "gate_stats.json").exists():
            calibrate(run)
            atomic_write_json(run.run_dir / "summary.json", run.summary)


def load_previous_phase(run: Run, first: int) -> None:
    """Start from the latest finished phase below ``first`` (the one just below must exist)."""
    for p in range(first - 1, 0, -1):
        path = run.ckpt_dir / f"phase{p}.pt"
        if path.exists():
            run.load(path)
            return
        if p == first - 1:
            raise MissingCheckpointError(
                f"phase {first} needs the checkpoint of phase {p}: {path} does not exist"
            )


PHASE1_FIELDS = frozenset(
    {
        *RUN_ENV_FIELDS,
        "seed",
        "num_envs",
        "obs_mode",
        "phase1_mode",
        "student_action",
        "phase1_updates",
        "phase1_lr",
        "grad_clip",
        "phase1_messages",
        "message_grad",
    }
)
"""TrainConfig fields that phase 1 depends on (``model.*`` too): runs that agree on them can share it."""


def fork_run(src_dir: str | Path, out_dir: str | Path, config: TrainConfig) -> Path:
    """Start a new run from another run's phase 1 (e.g. one phase 1 for budgets 1, 3, 5, None).

    The new run directory gets ``config.json`` and a copy of the source's phase-1 checkpoint
    re-stamped with ``config``; ``train(world, config, out_dir, phases=(2, 3))`` then continues.

    Raises:
        ConfigMismatchError: the configs differ in a field phase 1 depends on.
        MissingCheckpointError: the source has no finished phase 1 (also a FileNotFoundError).
    """
    src_dir, out_dir = Path(src_dir), Path(out_dir)
    data = load_checkpoint(src_dir / "checkpoints" / "phase1.pt")
    diff = TrainConfig.from_dict(data["config"]).differences(config)
    relevant = {k: v for k, v in diff.items() if k.split(".")[0] in PHASE1_FIELDS or k.startswith("model.")}
    if relevant:
        raise ConfigMismatchError(f"phase 1 of {src_dir}", relevant)
    check_run_dir(out_dir, config)
    payload = {k: v for k, v in data.items() if k not in ("format", "config", "seed", "versions")}
    save_checkpoint(out_dir / "checkpoints" / "phase1.pt", payload, config)
    return out_dir
