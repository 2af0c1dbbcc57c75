"""Run loading: a run directory as a :class:`LoadedRun`, and the gates built from it.

A run directory (:func:`agents.training.train`) holds ``config.json``, one checkpoint per
finished phase and ``gate_stats.json`` (the calibration pass: the trained gate's firing rate on
training episodes and the entropy threshold at that rate). :func:`load_run` reads the last
checkpoint into modules in eval mode; :func:`build_gate` builds any registered gate from it.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from agents.gating import Gate, GateMLP, TalkHead, gate_names, make_gate
from agents.models import BackboneConfig, NavBackbone
from agents.training.checkpoint import load_checkpoint
from agents.training.config import TrainConfig
from coopvln_env.closed_loop import MODEL_FREE_POLICIES
from coopvln_env.errors import ConfigError, RunDirectoryError

MODEL_FREE = tuple(MODEL_FREE_POLICIES)
"""Baselines that need no run (``coopvln_env.closed_loop.MODEL_FREE_POLICIES``): never move, or
uniformly random legal moves; neither sends."""


def policy_names() -> tuple[str, ...]:
    """Every policy :func:`~agents.evaluation.evaluate_run` knows: the registered gates, then the
    model-free baselines."""
    return gate_names() + MODEL_FREE


@dataclass
class LoadedRun:
    """A trained run, ready to act: its config, modules (eval mode) and calibration.

    Attributes:
        config: the run's TrainConfig (``config.json``).
        model_config: the backbone's config as the checkpoint saved it.
        backbone: the navigation backbone, in eval mode.
        gate_mlp: the hindsight gate's MLP (None unless phase 2 trained ``gate_kind="learned"``).
        talk_head: the REINFORCE gate's head (None unless ``gate_kind="reinforce"``).
        gate_stats: ``gate_stats.json`` (empty before the calibration pass): ``rate``, the trained
            gate's firing rate per eligible agent-step on training episodes, pooled over the team;
            ``entropy_threshold``, the entropy gate's threshold at that rate.
        checkpoint: the path of the checkpoint loaded.
        phase: the phase that checkpoint ends.
    """

    config: TrainConfig
    model_config: BackboneConfig
    backbone: NavBackbone
    gate_mlp: GateMLP | None
    talk_head: TalkHead | None
    gate_stats: dict[str, Any] = field(default_factory=dict)
    checkpoint: str = ""
    phase: int = 0


def latest_checkpoint(run_dir: str | Path) -> Path:
    """The checkpoint of the last finished phase of a run directory."""
    ckpt = Path(run_dir) / "checkpoints"
    for p in (3, 2, 1):
        path = ckpt / f"phase{p}.pt"
        if path.exists():
            return path
    raise RunDirectoryError(f"{run_dir} holds no finished phase (no checkpoints/phase{{1,2,3}}.pt)")


def load_run(run_dir: str | Path, world=None, device: str | torch.device = "cpu") -> LoadedRun:
    """Config, backbone (eval mode), gate modules and gate statistics of a run directory.

    With ``world``, the run must have been trained on it (its fingerprint), and the backbone
    gets the world's vocabulary for attention read-outs.
    """
    run_dir = Path(run_dir)
    config = TrainConfig.load(run_dir / "config.json")
    path = latest_checkpoint(run_dir)
    data = load_checkpoint(path, config, map_location=device)
    if world is not None:
        from agents.training.trainer import world_fingerprint

        if data.get("world") != world_fingerprint(world):
            raise RunDirectoryError(
                f"run {run_dir} was trained on world {data.get('world')}, not {world_fingerprint(world)}"
            )
    model_config = BackboneConfig.from_dict(data["model_config"])
    itos = list(world.vocab.tokens) if world is not None and world.vocab is not None else None
    backbone = NavBackbone(model_config, itos=itos, device=device)
    backbone.load_state_dict(data["backbone"])
    backbone.eval()
    mlp = head = None
    if data.get("gate_mlp") is not None:
        width = int(data.get("gate_width", config.gate_width))
        mlp = GateMLP.from_state_dict(data["gate_mlp"], model_config.hidden_dim, width).to(device)
        mlp.eval()
    if data.get("talk_head") is not None:
        head = TalkHead(model_config.hidden_dim).to(device)
        head.load_state_dict(data["talk_head"])
    stats_path = run_dir / "gate_stats.json"
    stats = json.loads(stats_path.read_text(encoding="utf-8")) if stats_path.exists() else {}
    return LoadedRun(
        config=config,
        model_config=model_config,
        backbone=backbone,
        gate_mlp=mlp,
        talk_head=head,
        gate_stats=stats,
        checkpoint=str(path),
        phase=int(data.get("phase", 0)),
    )


_NO_CALIBRATION = "gate_stats.json (run phase 2/3 first)"

# What a run must hold for each trained or calibrated gate, and the error if it does not.
_RUN_REQUIREMENTS: dict[str, tuple[Callable[[LoadedRun], bool], str]] = {
    "learned": (
        lambda run: run.gate_mlp is not None,
        "this run has no learned gate (phase 2 with gate_kind='learned' was not run)",
    ),
    "reinforce": (
        lambda run: run.talk_head is not None,
        "this run has no REINFORCE gate (train with gate_kind='reinforce')",
    ),
    "random@team": (
        lambda run: "rate" in run.gate_stats,
        f"the train-matched random gate needs its calibrated rate in {_NO_CALIBRATION}",
    ),
    "entropy": (
        lambda run: "entropy_threshold" in run.gate_stats,
        f"the entropy gate needs its calibrated threshold in {_NO_CALIBRATION}",
    ),
}


def build_gate(
    run: LoadedRun,
    policy: str,
    budget: int | None,
    seed: int = 0,
    *,
    rate: float | Sequence[float] | None = None,
    threshold: float | None = None,
) -> Gate:
    """The gate ``policy`` of a loaded run, through the gate registry.

    Every gate gets the same context: the env's budget and step cap, the run's variant (who is
    informed, for ``guide-only``), the seed, the run's calibration and its trained modules;
    each builder takes what it needs.

    Args:
        run: the loaded run.
        policy: a registered gate name.
        budget: B per agent and episode (None = unlimited).
        seed: the seed of gates that draw.
        rate: the ``random`` gate's firing probability, one for all agents or one per agent (it
            has no default: :func:`agents.evaluation.evaluate_run` matches it on the evaluated
            split, :mod:`agents.evaluation.matching`); for ``random@team`` it overrides the run's
            calibrated rate.
        threshold: the entropy gate's threshold (default: the run's calibration).
    """
    if policy not in gate_names():
        raise ConfigError(f"unknown policy {policy!r}; choose one of {policy_names()}")
    if policy in _RUN_REQUIREMENTS and not (policy == "random@team" and rate is not None):
        holds, why = _RUN_REQUIREMENTS[policy]
        if not holds(run):
            raise RunDirectoryError(why)
    if policy == "random" and rate is None:
        raise ConfigError(
            "the random gate needs its rate (evaluate_run matches it on the evaluated split; "
            "'random@team' is the run's train-split rate)"
        )
    cfg, stats, mc = run.config, run.gate_stats, run.model_config
    if rate is None and "rate" in stats:
        rate = float(stats["rate"])
    if threshold is None and "entropy_threshold" in stats:
        threshold = float(stats["entropy_threshold"])
    return make_gate(
        policy,
        budget=budget,
        max_steps=cfg.max_steps,
        stop_index=mc.max_candidates,
        num_agents=cfg.num_agents,
        instruction_access=cfg.instruction_access,
        seed=seed,
        rate=_rate(rate),
        threshold=threshold,
        tau=cfg.tau,
        mlp=run.gate_mlp,
        head=run.talk_head,
        greedy=True,
    )


def _rate(rate: float | Sequence[float] | None) -> float | tuple[float, ...] | None:
    """One rate as a float, per-agent rates as a tuple of floats."""
    if rate is None or isinstance(rate, (int, float)):
        return None if rate is None else float(rate)
    return tuple(float(r) for r in rate)
