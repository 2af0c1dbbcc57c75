"""Small hand-built worlds in the real file formats, for tests that must not depend on real data."""

from __future__ import annotations

import functools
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


@functools.lru_cache(maxsize=1)
def tiny_world():
    """A small procedural world (3 houses, one floor) for the agents' tests; built once per process."""
    from coopvln_env import load_world
    from coopvln_env.procedural import ProceduralConfig

    cfg = ProceduralConfig(
        seed=3,
        train_houses=2,
        unseen_houses=1,
        paths_per_house=12,
        val_seen_paths_per_house=2,
        unseen_paths_per_house=6,
        instructions_per_path=1,
        max_floors=1,
    )
    return load_world(procedural_config=cfg)
