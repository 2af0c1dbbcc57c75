"""What the phases of one run directory share: the world, the config, the modules, the records.

:class:`Run` is the state a CleanRL script keeps in its locals: the phases
(:mod:`agents.training.imitation`, :mod:`agents.training.gate_phase`,
:mod:`agents.training.calibration`) are plain functions of it. Its methods only build things
every phase needs (a core, an agent, the trained gate) and move checkpoints in and out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.agent import CoopAgent
from agents.gating import Gate, GateMLP, LearnedGate, NoneGate, ReinforceGate, TalkHead
from agents.models import BackboneConfig, NavBackbone
from agents.training.checkpoint import (
    MetricsLog,
    atomic_write_json,
    check_run_dir,
    check_run_world,
    load_checkpoint,
    previous_path,
    save_checkpoint,
)
from agents.training.config import TrainConfig
from agents.training.errors import WorldMismatchError
from agents.training.progress import Progress
from coopvln_env.core import VectorCoopVLN
from coopvln_env.core.vector_env import flat_feature_table
from coopvln_env.errors import DataError
from coopvln_env.worlds import World

STREAM_PHASE1, STREAM_PHASE2, STREAM_PHASE3, STREAM_CALIBRATION, STREAM_REINFORCE = 1, 2, 3, 4, 5
"""Episode-order streams of :func:`agents.training.rollout.episode_batch`, one per purpose."""


def world_fingerprint(world: World) -> dict[str, Any]:
    """What identifies the data a run was trained on (checked on resume and on evaluation)."""
    feats = world.features
    return {
        "name": world.name,
        "feature_dim": int(feats.dim) if feats is not None else None,
        "vocab_size": len(world.vocab) if world.vocab is not None else None,
        "train_episodes": len(world.splits.get("train", [])),
    }


def world_record(world: World) -> dict[str, Any]:
    """:func:`world_fingerprint` and the feature dtype: what a resumed run must find again."""
    dtype = str(world.features.data.dtype) if world.features is not None else None
    return {**world_fingerprint(world), "feature_dtype": dtype}


def resolve_model_config(world: World, config: TrainConfig) -> BackboneConfig:
    """The backbone config with the world- and env-given sizes filled in.

    Raises:
        DataError: the world has no features or no vocabulary.
    """
    if world.features is None:
        raise DataError(f"world {world.name} has no features; the backbone needs them")
    if world.vocab is None:
        raise DataError(f"world {world.name} has no vocabulary (no train split)")
    return config.model.replace(
        feature_dim=int(world.features.dim),
        angle_dim=4,
        vocab_size=len(world.vocab),
        msg_dim=config.model.message_width,
        max_agents=max(config.model.max_agents, config.num_agents),
    )


def build_backbone(
    model_config: BackboneConfig, world: World | None = None, device: str | torch.device = "cpu"
) -> NavBackbone:
    """A fresh backbone (the vocabulary is passed for the MiniLM encoder)."""
    itos = list(world.vocab.tokens) if (world is not None and world.vocab is not None) else None
    return NavBackbone(model_config, itos=itos, device=device)


def make_core(world: World, config: TrainConfig, split: str, budget: int | None) -> VectorCoopVLN:
    """A core for training or validation: whole-episode batches (no autoreset)."""
    env_cfg = config.env_config(split, budget, autoreset=False)
    if env_backend(config) == "torch":
        from coopvln_env.core.torch_core import TorchVectorCoopVLN

        return TorchVectorCoopVLN(
            world, num_envs=config.num_envs, config=env_cfg, seed=config.seed, device=config.device
        )
    return VectorCoopVLN(world, num_envs=config.num_envs, config=env_cfg, seed=config.seed)


def env_backend(config: TrainConfig) -> str:
    """``config.env_backend`` resolved: ``"auto"`` is the device-resident core on CUDA, numpy elsewhere."""
    if config.env_backend != "auto":
        return config.env_backend
    return "torch" if torch.device(config.device).type == "cuda" else "numpy"


def feature_rows(world: World) -> np.ndarray:
    """The rows ``obs_mode="indices"`` observations point into: the world's own table, in its
    storage dtype (no float32 copy of float16 features; the agent casts the rows it gathers)."""
    if world.features is None:
        raise DataError(f"world {world.name} has no features; the backbone needs them")
    return flat_feature_table(world, world.features.dtype)


def agent_feature_rows(world: World) -> Any:
    """What the agent gathers its rows from: :func:`feature_rows`, or for a table mapped from a
    ``.npy`` file its row reader (``FeatureTable.row_file``): the same rows read from the file
    without mapping it, so that the trainer holds only the rows of its batches, not every page
    its gathers touched (the page cache maps files in large folios)."""
    rows = feature_rows(world)
    reader = world.features.row_file if world.features is not None else None
    return rows if reader is None or reader.dtype != rows.dtype else reader


@dataclass(eq=False)
class Run:
    """One run directory being trained: inputs, modules being trained, records.

    Attributes:
        world, config, run_dir: what was asked.
        model_config: the backbone config with the world's sizes (:func:`resolve_model_config`).
        fingerprint: :func:`world_fingerprint` of ``world`` (stored in every checkpoint).
        backbone: the navigation backbone being trained.
        log: the run's ``metrics.jsonl``.
        show_progress: write progress (a bar on a terminal, lines in a log).
        summary: what ``summary.json`` will hold (validation, gate report, timings).
        gate_mlp, talk_head: the trained gate of phase 2 (hindsight MLP or REINFORCE head).
        cores: cores built so far, by (split, budget); each is reused by later phases.
        rows: :func:`agent_feature_rows` of the world for ``obs_mode="indices"`` (None otherwise).
    """

    world: World
    config: TrainConfig
    run_dir: Path
    model_config: BackboneConfig
    fingerprint: dict[str, Any]
    backbone: NavBackbone
    log: MetricsLog
    show_progress: bool = True
    summary: dict[str, Any] = field(default_factory=dict)
    gate_mlp: GateMLP | None = None
    talk_head: TalkHead | None = None
    cores: dict[tuple[str, int | None], VectorCoopVLN] = field(default_factory=dict)
    rows: Any = None

    @classmethod
    def open(cls, world: World, config: TrainConfig, run_dir: str | Path, show_progress: bool = True) -> Run:
        """Create (or check) the run directory and build the backbone from ``config.seed``."""
        run_dir = Path(run_dir)
        check_run_dir(run_dir, config)
        fingerprint = world_fingerprint(world)
        check_run_world(run_dir, world_record(world))
        model_config = resolve_model_config(world, config)
        device = torch.device(config.device)
        log = MetricsLog(run_dir / "metrics.jsonl")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            backbone = build_backbone(model_config, world, device)
        rows = agent_feature_rows(world) if config.obs_mode == "indices" else None
        return cls(world, config, run_dir, model_config, fingerprint, backbone, log, show_progress, rows=rows)

    @property
    def ckpt_dir(self) -> Path:
        return self.run_dir / "checkpoints"

    @property
    def device(self) -> torch.device:
        return self.backbone.device

    def core(self, split: str, budget: int | None) -> VectorCoopVLN:
        """The core of ``split`` at ``budget``, built on first use."""
        key = (split, budget)
        if key not in self.cores:
            self.cores[key] = make_core(self.world, self.config, split, budget)
        return self.cores[key]

    def agent(self, gate: Gate | None = None, *, greedy: bool, seed_offset: int) -> CoopAgent:
        """A CoopAgent on the run's backbone, its sampling seeded per purpose."""
        return CoopAgent(
            self.backbone,
            gate or NoneGate(),
            greedy=greedy,
            seed=self.config.seed * 1000 + seed_offset,
            feature_table=self.rows,
        )

    def trained_gate(self) -> LearnedGate | ReinforceGate:
        """The gate phase 2 trained (learned MLP or REINFORCE head), frozen and greedy."""
        if self.config.gate_kind == "reinforce":
            if self.talk_head is None:
                raise RuntimeError("no REINFORCE gate trained yet (phase 2)")
            return ReinforceGate(self.talk_head, greedy=True, seed=self.config.seed)
        if self.gate_mlp is None:
            raise RuntimeError("no gate trained yet (phase 2)")
        return LearnedGate(self.gate_mlp, tau=self.config.tau)

    def progress(self, total: int, desc: str, **kw: Any) -> Progress:
        return Progress(total, desc, enabled=self.show_progress, **kw)

    # ------------------------------------------------------------ checkpoints
    def payload(self, phase: int, **extra: Any) -> dict[str, Any]:
        """The checkpoint of ``phase`` as it stands (``extra``: resume state of a partial one)."""
        return {
            "phase": phase,
            "world": self.fingerprint,
            "model_config": self.model_config.to_dict(),
            "backbone": self.backbone.state_dict(),
            "gate_mlp": None if self.gate_mlp is None else self.gate_mlp.state_dict(),
            "gate_width": self.config.gate_width,
            "talk_head": None if self.talk_head is None else self.talk_head.state_dict(),
            "summary": self.summary,
            **extra,
        }

    def load(self, path: Path) -> dict[str, Any]:
        """Load a checkpoint of this run into the modules; returns it (for the resume state)."""
        data = load_checkpoint(path, self.config, map_location=self.device)
        if data.get("world") != self.fingerprint:
            raise WorldMismatchError(
                f"checkpoint {path} was trained on world {data.get('world')}, not {self.fingerprint}"
            )
        self.backbone.load_state_dict(data["backbone"])
        if data.get("gate_mlp") is not None:
            width = self.config.gate_width
            self.gate_mlp = GateMLP.from_state_dict(data["gate_mlp"], self.model_config.hidden_dim, width)
            self.gate_mlp = self.gate_mlp.to(self.device)
        if data.get("talk_head") is not None:
            self.talk_head = TalkHead(self.model_config.hidden_dim).to(self.device)
            self.talk_head.load_state_dict(data["talk_head"])
        self.summary = dict(data.get("summary", {}))
        return data

    def save_phase(self, phase: int) -> None:
        """The end-of-phase checkpoint (its partial one goes) and the summary so far."""
        save_checkpoint(self.ckpt_dir / f"phase{phase}.pt", self.payload(phase), self.config)
        partial = self.ckpt_dir / f"phase{phase}.partial.pt"
        partial.unlink(missing_ok=True)
        previous_path(partial).unlink(missing_ok=True)
        atomic_write_json(self.run_dir / "summary.json", self.summary)
