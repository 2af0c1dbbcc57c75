"""Small hand-built worlds in the real file formats, for tests that must not depend on real data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def pose_at(x: float, y: float, z: float) -> list[float]:
    """A row-major 4x4 camera-to-world pose with identity rotation at (x, y, z)."""
    return [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z, 0, 0, 0, 1]


def write_connectivity(directory: Path, scan: str, positions, edges, included=None) -> Path:
    """Write ``{scan}_connectivity.json`` with viewpoints ``vp{i}`` at ``positions``."""
    n = len(positions)
    included = included if included is not None else [True] * n
    unob = [[False] * n for _ in range(n)]
    for a, b in edges:
        unob[a][b] = unob[b][a] = True
    entries = [
        {
            "image_id": f"vp{i}",
            "pose": pose_at(*positions[i]),
            "included": included[i],
            "unobstructed": unob[i],
            "visible": unob[i],
            "height": 1.5,
        }
        for i in range(n)
    ]
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{scan}_connectivity.json"
    path.write_text(json.dumps(entries))
    return path


def line_world(root: Path, n: int = 8, spacing: float = 2.0) -> tuple[Path, Path]:
    """A corridor scan ``line`` of ``n`` viewpoints along +y and R2R splits walking it."""
    conn, r2r = root / "connectivity", root / "r2r"
    write_connectivity(
        conn, "line", [(0.0, spacing * i, 1.5) for i in range(n)], [(i, i + 1) for i in range(n - 1)]
    )
    r2r.mkdir(parents=True, exist_ok=True)
    words = "walk straight down the hall and stop at the end . go forward past the door then wait"
    for split, paths in {
        "train": [list(range(0, 5)), list(range(1, 7)), list(range(2, 8))],
        "val_unseen": [list(range(0, 6)), list(range(3, 8))],
    }.items():
        items = [
            {
                "distance": spacing * (len(p) - 1),
                "scan": "line",
                "path_id": 100 * (split == "val_unseen") + k,
                "path": [f"vp{i}" for i in p],
                "heading": 0.0,
                "instructions": [words, words.upper(), " ".join(words.split()[:8])],
            }
            for k, p in enumerate(paths)
        ]
        (r2r / f"R2R_{split}.json").write_text(json.dumps(items))
    return conn, r2r


def write_npz_features(path: Path, keys: list[tuple[str, str]], dim: int = 8, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        path,
        keys=np.array([f"{s}_{v}" for s, v in keys]),
        features=rng.standard_normal((len(keys), 36, dim)).astype(np.float32),
    )
    return path


def tiny_procedural_config():
    """The tiny procedural world of the agents' tests: 3 houses on one floor (fixture ``tiny_world``)."""
    from coopvln_env.procedural import ProceduralConfig

    return ProceduralConfig(
        seed=3,
        train_houses=2,
        unseen_houses=1,
        paths_per_house=12,
        val_seen_paths_per_house=2,
        unseen_paths_per_house=6,
        instructions_per_path=1,
        max_floors=1,
    )


# ----------------------------------------------------------------------------- tiny model configs
# The one home of the tiny sizes every agents test uses. A test that needs other sizes passes
# them as overrides, with a comment saying why.

TINY_BACKBONE = dict(
    hidden_dim=16,
    context_dim=8,
    msg_dim=8,  # = context_dim: the broadcast message is the context (BackboneConfig checks it)
    text_dim=8,
    msg_hidden_dim=4,
    word_dim=8,
    action_dim=4,
    dropout=0.1,
)


def tiny_backbone_config(**overrides):
    """A :class:`BackboneConfig` small enough to train in a second.

    ``feature_dim`` and ``vocab_size`` keep their defaults: ``train`` fills them in from the world;
    a test that builds a ``NavBackbone`` itself passes the world's (or its synthetic inputs') sizes.
    """
    from agents.models import BackboneConfig

    return BackboneConfig(**(TINY_BACKBONE | overrides))


TINY_MSG_DIM = TINY_BACKBONE["msg_dim"]
"""Message width of the tiny backbone; an env that talks to it is built with ``msg_dim=TINY_MSG_DIM``."""


def tiny_backbone(world, seed: int = 0, **overrides):
    """An untrained tiny ``NavBackbone`` for ``world``, in eval mode (no dropout), seeded."""
    import torch

    from agents.models import NavBackbone

    torch.manual_seed(seed)
    cfg = tiny_backbone_config(feature_dim=world.features.dim, vocab_size=len(world.vocab), **overrides)
    model = NavBackbone(cfg)
    model.eval()
    return model


def tiny_train_config(**overrides):
    """A :class:`TrainConfig` whose three phases run in about a second on the tiny world.

    ``overrides`` are TrainConfig fields; ``model=`` takes a BackboneConfig (default: the tiny one).
    """
    from agents.training import TrainConfig

    base = dict(
        model=tiny_backbone_config(),
        num_envs=4,
        max_steps=6,
        phase1_updates=4,
        phase1_mode="mixed",
        phase2_episodes=8,
        gate_epochs=2,
        gate_batch=16,
        gate_width=8,
        phase3_updates=2,
        checkpoint_every=2,
        eval_episodes=6,
        calibration_episodes=8,
        log_every=1,
    )
    return TrainConfig(**(base | overrides))
