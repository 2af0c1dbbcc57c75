"""The three-phase hindsight-gating training (the paper's Algorithm 1), checkpoints and labels."""

from __future__ import annotations

from agents.training.checkpoint import (
    MetricsLog,
    atomic_write_json,
    atomic_write_text,
    load_checkpoint,
    package_versions,
    read_metrics,
    save_checkpoint,
)
from agents.training.config import ConfigMismatchError, TrainConfig
from agents.training.gate_training import GateReport, classification_metrics, train_gate
from agents.training.labels import hindsight_labels, simulated_budget_left
from agents.training.rollout import PhaseTimer, episode_batch, run_batch
from agents.training.trainer import (
    PHASE1_FIELDS,
    Trainer,
    build_backbone,
    closed_loop_sr,
    fork_run,
    resolve_model_config,
    train,
    world_fingerprint,
)

__all__ = [
    "PHASE1_FIELDS",
    "ConfigMismatchError",
    "GateReport",
    "MetricsLog",
    "PhaseTimer",
    "TrainConfig",
    "Trainer",
    "atomic_write_json",
    "atomic_write_text",
    "build_backbone",
    "classification_metrics",
    "closed_loop_sr",
    "episode_batch",
    "fork_run",
    "hindsight_labels",
    "load_checkpoint",
    "package_versions",
    "read_metrics",
    "resolve_model_config",
    "run_batch",
    "save_checkpoint",
    "simulated_budget_left",
    "train",
    "train_gate",
    "world_fingerprint",
]
