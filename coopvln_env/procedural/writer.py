"""Builds a procedural world in memory and writes it in the real data formats, with a cache.

Layout of a world directory::

    world.json                              generator version, full config, splits, stats
    connectivity/{scan}_connectivity.json   Matterport connectivity format (VLN-CONVENTIONS 1)
    connectivity/scans.txt                  scan ids: train houses, then unseen, then test
    r2r/R2R_{train,val_seen,val_unseen,test}.json  R2R format (VLN-CONVENTIONS 5)
    features/procedural_features.npz        keys (R,) "{scan}_{viewpoint}", features (R, 36, D) float32

Every random draw comes from a stream seeded by (seed, house group, house index, purpose), and
every file is written in a fixed order with fixed zip timestamps, so one config always yields
byte-identical files.

The held-out `test` split (generator version 3) has its own house group, generated after all
the others and written last everywhere (its paths numbered after val_unseen's, its scans and
feature rows appended), so the train / val_seen / val_unseen files and every other house's
connectivity file are the bytes that version 2 wrote.
"""

from __future__ import annotations

import atexit
import json
import logging
import os
import shutil
import tempfile
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coopvln_env import stats
from coopvln_env.errors import DataError
from coopvln_env.procedural.catalog import OBJECT_TYPES, ROOM_TYPES, feature_layout
from coopvln_env.procedural.config import GENERATOR_VERSION, ProceduralConfig
from coopvln_env.procedural.features import add_noise, compute_house_features
from coopvln_env.procedural.houses import (
    STREAM_FEATURES,
    STREAM_INSTRUCTIONS,
    STREAM_NOISE,
    STREAM_PATHS,
    House,
    generate_house,
    house_stream,
)
from coopvln_env.procedural.instructions import describe_path
from coopvln_env.procedural.paths import house_graph, sample_paths, start_heading
from coopvln_env.procedural.route import HouseSight

logger = logging.getLogger(__name__)

#: The house group of each split: val_seen shares the train houses; val_unseen and test have their own.
SPLIT_GROUPS = {"train": "train", "val_seen": "train", "val_unseen": "unseen", "test": "test"}
#: The splits, in the order their paths are numbered and written (test last: added in version 3).
SPLITS = tuple(SPLIT_GROUPS)
FEATURES_FILE = "features/procedural_features.npz"
#: A temp dir older than this is an abandoned run (killed before cleanup) and may be removed.
STALE_TEMP_S = 24 * 3600


@dataclass
class ProceduralWorld:
    """A generated world in memory, before writing.

    Attributes:
        config: Its config.
        houses: Train houses, then unseen houses, then test houses, in scan order.
        groups: "train", "unseen" or "test" per house.
        clean_features: Per scan, (n, 36, D) noise-free features of every viewpoint (file order).
        features: Per scan, (n_included, 36, D) float32 features as written (with noise).
        splits: Per split, the R2R items as written.
        stats: Graph, path and instruction statistics (also in world.json).
    """

    config: ProceduralConfig
    houses: list[House]
    groups: list[str]
    clean_features: dict[str, np.ndarray]
    features: dict[str, np.ndarray]
    splits: dict[str, list[dict[str, Any]]]
    stats: dict[str, Any]


@dataclass(frozen=True)
class _PlannedPath:
    """A sampled reference path waiting for its instructions (written split by split)."""

    house: House
    sight: HouseSight
    path: list[int]
    heading: float
    distance: float
    text_rng: np.random.Generator


def build_world(config: ProceduralConfig | None = None) -> ProceduralWorld:
    """Generates every house, path, instruction and feature of a world, in memory.

    Args:
        config: World config (default `ProceduralConfig()`).

    Returns:
        The world; `write_world` turns it into files.
    """
    cfg = config or ProceduralConfig()
    world = ProceduralWorld(cfg, [], [], {}, {}, {s: [] for s in SPLITS}, {})
    pending: dict[str, list[_PlannedPath]] = {s: [] for s in SPLITS}
    # Test houses come last, from their own group's streams: they change no earlier draw.
    plan = (
        [("train", i) for i in range(cfg.train_houses)]
        + [("unseen", i) for i in range(cfg.unseen_houses)]
        + [("test", i) for i in range(cfg.test_house_count)]
    )
    for group, index in plan:
        house = generate_house(cfg, group, index)
        if house.scan in world.clean_features:
            raise DataError(f"scan id collision for {group} house {index}", item=house.scan)
        world.houses.append(house)
        world.groups.append(group)
        sight = _add_features(world, house, group, index)
        for name, planned in _plan_paths(cfg, house, sight, group, index):
            pending[name].append(planned)
    # Instructions are written split by split (all train paths first): part of the output format.
    path_id = 0
    for name in SPLITS:
        for planned in pending[name]:
            world.splits[name].append(_r2r_item(cfg, planned, path_id))
            path_id += 1
    world.stats = generator_stats(world)
    return world


def _add_features(world: ProceduralWorld, house: House, group: str, index: int) -> HouseSight:
    """Stores a house's clean and written (noisy) features; returns what they show."""
    cfg = world.config
    feats, object_weight = compute_house_features(
        house, cfg.feature_dim, house_stream(cfg, group, index, STREAM_FEATURES)
    )
    world.clean_features[house.scan] = feats
    world.features[house.scan] = add_noise(
        feats[house.included], cfg.feature_noise, house_stream(cfg, group, index, STREAM_NOISE)
    )
    return HouseSight.from_features(feats, object_weight)


def _plan_paths(
    cfg: ProceduralConfig, house: House, sight: HouseSight, group: str, index: int
) -> list[tuple[str, _PlannedPath]]:
    """(split, path) of every reference path of a house, with its start heading and distance."""
    graph = house_graph(house.positions, house.edges, house.included)
    if group == "train":
        names, counts = ["train", "val_seen"], [cfg.paths_per_house, cfg.val_seen_paths_per_house]
    elif group == "unseen":
        names, counts = ["val_unseen"], [cfg.unseen_paths_per_house]
    else:
        names, counts = ["test"], [cfg.test_path_count]
    path_rng = house_stream(cfg, group, index, STREAM_PATHS)
    text_rng = house_stream(cfg, group, index, STREAM_INSTRUCTIONS)
    sampled = sample_paths(
        path_rng,
        graph,
        house.room[graph.nodes],
        counts,
        cfg.min_path_viewpoints,
        cfg.max_path_viewpoints,
        cfg.min_path_distance,
        cfg.max_path_distance,
    )
    local = {int(v): k for k, v in enumerate(graph.nodes)}
    positions = house.positions
    out = []
    for name, paths in zip(names, sampled):
        for path in paths:
            d = positions[path[1]] - positions[path[0]]
            heading = start_heading(path_rng, float(np.arctan2(d[0], d[1])))
            distance = float(graph.distances[local[path[0]], local[path[-1]]])
            out.append((name, _PlannedPath(house, sight, path, heading, distance, text_rng)))
    return out


def _r2r_item(cfg: ProceduralConfig, planned: _PlannedPath, path_id: int) -> dict[str, Any]:
    """The R2R item of a path, with its instructions written now."""
    house = planned.house
    texts = describe_path(
        house, planned.sight, planned.path, planned.heading, cfg.instructions_per_path, planned.text_rng
    )
    return {
        "distance": round(planned.distance, 2),
        "scan": house.scan,
        "path_id": path_id,
        "path": [house.viewpoint_ids[v] for v in planned.path],
        "heading": planned.heading,
        "instructions": texts,
    }


#: Key order of a split's statistics in world.json (its bytes depend on it).
_SPLIT_STATS_ORDER = (
    "scans",
    "paths",
    "instructions",
    "path_viewpoints",
    "path_viewpoints_hist",
    "distance_m",
    "instruction_tokens",
)


def generator_stats(world: ProceduralWorld) -> dict[str, Any]:
    """Statistics to compare with the real data (VLN-CONVENTIONS section 6), kept in world.json.

    Summaries and split statistics are `coopvln_env.stats`'s (with a 95th percentile); what only
    the generator knows (floors, excluded viewpoints) is added here.
    """
    nodes, degrees, lengths = [], [], []
    for house in world.houses:
        g = house_graph(house.positions, house.edges, house.included)
        nodes.append(len(g.nodes))
        keep = house.included[house.edges[:, 0]] & house.included[house.edges[:, 1]]
        e = house.edges[keep]
        pos = house.positions
        lengths.extend(np.linalg.norm(pos[e[:, 0]] - pos[e[:, 1]], axis=1).tolist())
        degrees.extend(np.bincount(e.ravel(), minlength=house.n)[g.nodes].tolist())
    lengths_a, degrees_a = np.array(lengths), np.array(degrees)

    def summary(values) -> dict[str, float]:
        return stats.summary(values, percentiles=(95,))

    splits = {}
    for name, items in world.splits.items():
        path_len = [len(it["path"]) for it in items]
        merged = stats.split_stats(items, percentiles=(95,)) | {
            "path_viewpoints_hist": {str(k): int(v) for k, v in enumerate(np.bincount(path_len)) if v}
            if path_len
            else {},
            "distance_m": summary([it["distance"] for it in items]),
        }
        splits[name] = {key: merged[key] for key in _SPLIT_STATS_ORDER}
    return {
        "scans": len(world.houses),
        "floors_hist": {
            str(k): int(v) for k, v in enumerate(np.bincount([h.n_floors for h in world.houses])) if v
        },
        "nodes_per_scan": summary(nodes),
        "nodes": int(sum(nodes)),
        "excluded_viewpoints": int(sum(int((~h.included).sum()) for h in world.houses)),
        "edges": len(lengths_a),
        "degree": summary(degrees_a),
        "degree_hist": {str(k): int(v) for k, v in enumerate(np.bincount(degrees_a)) if v},
        "edge_length_m": summary(lengths_a),
        "splits": splits,
    }


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------


def _connectivity(house: House) -> list[dict[str, Any]]:
    pos = house.positions
    unobstructed = house.unobstructed()
    out = []
    for i in range(house.n):
        x, y, z = (round(float(c), 6) for c in pos[i])
        out.append(
            {
                "image_id": house.viewpoint_ids[i],
                "pose": [1.0, 0.0, 0.0, x, 0.0, 1.0, 0.0, y, 0.0, 0.0, 1.0, z, 0.0, 0.0, 0.0, 1.0],
                "included": bool(house.included[i]),
                "visible": house.visible[i].tolist(),
                "unobstructed": unobstructed[i].tolist(),
                "height": round(float(house.height[i]), 6),
            }
        )
    return out


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Like `np.savez`, but with fixed zip timestamps so that the bytes depend only on the data."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, array in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.ascontiguousarray(array), allow_pickle=False)


def _dump_json(path: Path, obj: Any, indent: int | None = None) -> None:
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        json.dump(obj, f, indent=indent, ensure_ascii=True)
        f.write("\n")


def write_world(world: ProceduralWorld, out_dir: str | os.PathLike[str]) -> Path:
    """Writes a built world into `out_dir` (created; must be empty or absent).

    Raises:
        FileExistsError: if `out_dir` holds files (a world is never merged into another).
    """
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} is not empty; a procedural world is written into an empty directory")
    for sub in ("connectivity", "r2r", "features"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for house in world.houses:
        _dump_json(out / "connectivity" / f"{house.scan}_connectivity.json", _connectivity(house))
    (out / "connectivity" / "scans.txt").write_text(
        "".join(f"{h.scan}\n" for h in world.houses), encoding="utf-8"
    )
    for name in SPLITS:
        _dump_json(out / "r2r" / f"R2R_{name}.json", world.splits[name])
    keys = [f"{h.scan}_{h.viewpoint_ids[i]}" for h in world.houses for i in np.nonzero(h.included)[0]]
    feats = np.concatenate([world.features[h.scan] for h in world.houses], axis=0)
    _write_npz(
        out / FEATURES_FILE,
        {"keys": np.array(keys, dtype=f"<U{max(len(k) for k in keys)}"), "features": feats},
    )
    cfg = world.config
    meta = {
        "generator": "coopvln_env.procedural",
        "generator_version": GENERATOR_VERSION,
        "config_hash": cfg.config_hash(),
        "config": cfg.to_dict(),
        "splits": {
            name: {"scans": [h.scan for h, g in zip(world.houses, world.groups) if g == group]}
            for name, group in SPLIT_GROUPS.items()
        },
        "features": {
            "file": FEATURES_FILE,
            "dim": cfg.feature_dim,
            "layout": feature_layout(cfg.feature_dim),
            "room_types": list(ROOM_TYPES),
            "object_types": list(OBJECT_TYPES),
        },
        "stats": world.stats,
    }
    # world.json goes last: its presence marks a complete world.
    _dump_json(out / "world.json", meta, indent=2)
    return out


def generate_world(config: ProceduralConfig | None, out_dir: str | os.PathLike[str]) -> Path:
    """Generates a world and writes it into `out_dir` (no cache; see `ensure_procedural_world`).

    Args:
        config: World config (default `ProceduralConfig()`).
        out_dir: Empty or absent directory.

    Returns:
        `out_dir` as a Path.
    """
    cfg = config or ProceduralConfig()
    start = time.perf_counter()
    world = build_world(cfg)
    out = write_world(world, out_dir)
    logger.info(
        "generated procedural world %s-%s (%d scans, %d train paths) in %.1f s into %s",
        GENERATOR_VERSION,
        cfg.config_hash(),
        len(world.houses),
        len(world.splits["train"]),
        time.perf_counter() - start,
        out,
    )
    return out


def default_cache_dir() -> Path:
    """`$COOPVLN_CACHE` if set, else `~/.cache/coopvln`."""
    env = os.environ.get("COOPVLN_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "coopvln"


def world_dir(
    config: ProceduralConfig | None = None, cache_dir: str | os.PathLike[str] | None = None
) -> Path:
    """Where the cached world of a config lives: `{cache}/procedural/{version}-{confighash}`."""
    cfg = config or ProceduralConfig()
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return root / "procedural" / f"{GENERATOR_VERSION}-{cfg.config_hash()}"


def _remove_stale_temps(target: Path) -> None:
    now = time.time()
    for p in target.parent.glob(f".{target.name}.tmp-*"):
        try:
            if now - p.stat().st_mtime > STALE_TEMP_S:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


def ensure_procedural_world(
    config: ProceduralConfig | None = None, cache_dir: str | os.PathLike[str] | None = None
) -> Path:
    """Directory of the world of `config`, generating it into the cache if absent.

    The world is generated into a temp dir beside the target and renamed into place, so an
    interrupted run leaves no half world, and of two concurrent generators the second simply
    finds the first one's world (its own copy is discarded).

    Args:
        config: World config (default `ProceduralConfig()`).
        cache_dir: Cache root (default `default_cache_dir()`).

    Returns:
        The world directory (with `world.json`).

    Raises:
        DataError: if the target directory exists without `world.json` (not made by us).
    """
    cfg = config or ProceduralConfig()
    target = world_dir(cfg, cache_dir)
    try:
        if (target / "world.json").is_file():
            logger.debug("procedural world cache hit: %s", target)
            return target
        if target.exists():
            raise DataError(
                "cached procedural world is incomplete (no world.json); delete the directory", path=target
            )
        target.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temps(target)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    except OSError as exc:  # a cache that is a file, read-only, or another user's: no cache
        return _uncached_world(cfg, target, exc)
    try:
        generate_world(cfg, tmp)
        # mkdtemp makes the dir private; a cache (possibly shared via $COOPVLN_CACHE) is readable.
        os.chmod(tmp, 0o755)
        try:
            os.rename(tmp, target)
        except OSError:
            # Another process renamed its world into place first; it is identical to ours.
            if not (target / "world.json").is_file():
                raise
            logger.debug("procedural world %s was generated concurrently; keeping the existing one", target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return target


_UNCACHED: dict[str, Path] = {}
"""Worlds generated without a cache in this process, by config hash (each generated once)."""


def _uncached_world(cfg: ProceduralConfig, target: Path, exc: OSError) -> Path:
    """Generate the world into a private temp dir (removed at exit) when the cache cannot be used;
    one warning per process and config."""
    key = cfg.config_hash()
    if key not in _UNCACHED:
        logger.warning(
            "cannot use the procedural world cache %s (%s); generating the world without a cache "
            "(set $COOPVLN_CACHE to a writable directory to keep it)",
            target.parent,
            exc.strerror or exc,
        )
        tmp = Path(tempfile.mkdtemp(prefix="coopvln-world-"))
        atexit.register(shutil.rmtree, tmp, ignore_errors=True)
        _UNCACHED[key] = generate_world(cfg, tmp / target.name)
    return _UNCACHED[key]
