"""The three-phase hindsight-gating training (the paper's Algorithm 1), checkpoints and labels.

Modules, in the order a run uses them: :mod:`~agents.training.config` (TrainConfig),
:mod:`~agents.training.run` (the state the phases share), :mod:`~agents.training.rollout`
(the one batched rollout), :mod:`~agents.training.imitation` (phases 1 and 3),
:mod:`~agents.training.gate_phase` (phase 2: hindsight BCE or REINFORCE, over
:mod:`~agents.training.labels` and :mod:`~agents.training.gate_training`),
:mod:`~agents.training.calibration` (validation SR, gate calibration),
:mod:`~agents.training.trainer` (``train``, ``fork_run``), :mod:`~agents.training.checkpoint`
and :mod:`~agents.training.progress`.
"""

from __future__ import annotations

from agents.training.calibration import closed_loop_sr
from agents.training.checkpoint import (
    MetricsLog,
    atomic_write_json,
    atomic_write_text,
    load_checkpoint,
    package_versions,
    read_metrics,
    save_checkpoint,
)
from agents.training.config import GATE_KINDS, GATE_LOSSES, TrainConfig
from agents.training.errors import (
    ConfigMismatchError,
    MissingCheckpointError,
    NotACheckpointError,
    WorldMismatchError,
)
from agents.training.gate_training import GateReport, classification_metrics, train_gate
from agents.training.labels import hindsight_labels, simulated_budget_left
from agents.training.progress import Progress
from agents.training.rollout import MOVE_CHOICES, BatchRollout, PhaseTimer, Step, episode_batch, gate_sends
from agents.training.run import (
    Run,
    build_backbone,
    feature_rows,
    make_core,
    resolve_model_config,
    world_fingerprint,
)
from agents.training.trainer import PHASE1_FIELDS, fork_run, train

__all__ = [
    "GATE_KINDS",
    "GATE_LOSSES",
    "MOVE_CHOICES",
    "PHASE1_FIELDS",
    "BatchRollout",
    "ConfigMismatchError",
    "GateReport",
    "MetricsLog",
    "MissingCheckpointError",
    "NotACheckpointError",
    "PhaseTimer",
    "Progress",
    "Run",
    "Step",
    "TrainConfig",
    "WorldMismatchError",
    "atomic_write_json",
    "atomic_write_text",
    "build_backbone",
    "classification_metrics",
    "closed_loop_sr",
    "episode_batch",
    "feature_rows",
    "fork_run",
    "gate_sends",
    "hindsight_labels",
    "load_checkpoint",
    "make_core",
    "package_versions",
    "read_metrics",
    "resolve_model_config",
    "save_checkpoint",
    "simulated_budget_left",
    "train",
    "train_gate",
    "world_fingerprint",
]
