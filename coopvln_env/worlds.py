"""A world = navigation graphs + episode splits + per-view features + vocabulary.

The procedural default and real R2R data go through the same loading path: the procedural
generator writes Matterport connectivity JSON, R2R JSON and a feature file, and
:func:`load_world` reads either from disk.
"""

from __future__ import annotations

import functools
import logging
import weakref
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

from coopvln_env.config_fields import exact_int
from coopvln_env.data.episodes import (
    Episode,
    episodes_from_items,
    read_r2r_items,
    validate_item_on_graphs,
)
from coopvln_env.data.tokenizer import Vocab, tokenize
from coopvln_env.errors import ConfigError
from coopvln_env.features import GEOMETRIC_SPEC, FeatureTable, load_features
from coopvln_env.graph.connectivity import connectivity_path, list_scans, read_connectivity_file
from coopvln_env.graph.navgraph import NavGraph, graph_from_connectivity
from coopvln_env.io import read_json
from coopvln_env.options import WORLD_KINDS  # noqa: F401  (re-exported: its home is coopvln_env.options)
from coopvln_env.stats import UNRELEASED_SPLIT, held_out_split, reference_splits

logger = logging.getLogger(__name__)

WORLD_KEYS = ("world", "world_seed", "connectivity_dir", "r2r_dir", "features")
"""The world flags an env constructor accepts besides its EnvConfig fields."""

T = TypeVar("T")


@dataclass(eq=False)
class World:
    """Everything an environment needs, loaded once and shared by every env built on it.

    Attributes:
        name: a short description (``procedural(seed=0)`` or ``r2r``).
        graphs: scan -> NavGraph, in sorted scan order (the procedural world's test houses after the
            others); global node id = ``node_offset[scan] + node``.
        splits: split name -> episodes.
        features: per-view features of every graph node of the scans the splits use (every loaded
            scan when no split names one; a ``.npy`` table keeps all its file's rows); None: graphs only.
        vocab: instruction vocabulary built from the train split.
        source: where the files came from (directories), for provenance in run records.
    """

    name: str
    graphs: dict[str, NavGraph]
    splits: dict[str, list[Episode]]
    features: FeatureTable | None
    vocab: Vocab | None
    source: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.scans = list(self.graphs)
        sizes = np.array([self.graphs[s].num_nodes for s in self.scans], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        self.node_offset = {s: int(o) for s, o in zip(self.scans, offsets)}
        self.num_nodes = int(offsets[-1])
        self.viewpoint_names = [vp for s in self.scans for vp in self.graphs[s].viewpoints]
        self.scan_of_node = np.repeat(np.arange(len(self.scans)), sizes)

    def episodes(self, split: str) -> list[Episode]:
        try:
            return self.splits[split]
        except KeyError:
            raise ConfigError(f"unknown split {split!r}; this world has {sorted(self.splits)}") from None

    def global_node(self, scan: str, viewpoint: str) -> int:
        return self.node_offset[scan] + self.graphs[scan].node(viewpoint)

    def viewpoint_of(self, global_node: int) -> tuple[str, str]:
        """(scan, viewpoint) of a global node id."""
        return self.scans[int(self.scan_of_node[global_node])], self.viewpoint_names[global_node]

    @property
    def held_out_split(self) -> str | None:
        """The loaded split a benchmark reports: ``test``, else ``val_unseen`` (None when neither is loaded)."""
        return held_out_split(self.splits)


def procedural_world_name(seed: int) -> str:
    """``World.name`` of the procedural world of ``seed`` (known before it is generated)."""
    return f"procedural(seed={seed})"


def world_kind(
    world: str | None,
    connectivity_dir: str | Path | None,
    r2r_dir: str | Path | None,
    *,
    need_both: bool = True,
) -> str:
    """The world flags checked in one place: ``"procedural"`` or ``"r2r"``, inferred when None.

    Args:
        world: the ``--world`` flag.
        connectivity_dir: the ``--connectivity`` flag.
        r2r_dir: the ``--r2r`` flag.
        need_both: real data needs both directories (loading a world) or either (statistics).
    """
    real_dirs = [d for d in (connectivity_dir, r2r_dir) if d is not None]
    if world is None:
        world = "r2r" if real_dirs else "procedural"
    if world not in WORLD_KINDS:
        raise ConfigError(f"unknown world {world!r}; choose one of {WORLD_KINDS}")
    if world == "procedural" and real_dirs:
        raise ConfigError("--world procedural cannot be combined with --connectivity/--r2r (real data)")
    if world == "r2r" and (len(real_dirs) < 2 if need_both else not real_dirs):
        need = "both" if need_both else "at least one of"
        raise ConfigError(f"--world r2r needs {need} --connectivity DIR and --r2r DIR")
    return world


def _feature_keys(graphs: dict[str, NavGraph], scans: list[str]) -> list[tuple[str, str]]:
    return [(s, vp) for s in scans for vp in graphs[s].viewpoints]


def load_world(
    world: str | None = None,
    *,
    world_seed: int = 0,
    procedural_config=None,
    connectivity_dir: str | Path | None = None,
    r2r_dir: str | Path | None = None,
    features: str | Path | None = None,
    feature_dtype: str = "float32",
    splits: list[str] | None = None,
) -> World:
    """Load a world from the world flags shared by every CLI command and env constructor.

    Args:
        world: ``"procedural"`` (the embedded default) or ``"r2r"`` (real data). Inferred as
            ``"r2r"`` when a connectivity or R2R directory is given.
        world_seed: seed of the procedural world.
        procedural_config: a full ``ProceduralConfig`` (overrides ``world_seed``).
        connectivity_dir: directory of ``{scan}_connectivity.json`` (real data).
        r2r_dir: directory of ``R2R_{split}.json`` (real data).
        features: ``"geometric"``, a feature file (.tsv, .h5/.hdf5, .npz, or a converted .npy), or None for the
            world's default (the procedural world's own features; geometric for real data).
        feature_dtype: storage dtype of the feature table, ``"float32"`` or ``"float16"``.
        splits: split names to load (default: every split with reference paths, in
            :data:`coopvln_env.stats.SPLIT_ORDER`; the procedural world has ``train``, ``val_seen``,
            ``val_unseen`` and the held-out ``test``). A real ``R2R_test.json`` without
            reference paths is skipped with a warning, and asking for it is a ConfigError.
    """
    world = world_kind(world, connectivity_dir, r2r_dir)
    scans_last: frozenset[str] = frozenset()
    if world == "procedural":
        from coopvln_env.procedural import ProceduralConfig, ensure_procedural_world

        cfg = procedural_config if procedural_config is not None else ProceduralConfig(seed=world_seed)
        root = ensure_procedural_world(cfg)
        connectivity_dir, r2r_dir = root / "connectivity", root / "r2r"
        default_features: str | Path = root / "features" / "procedural_features.npz"
        name = procedural_world_name(cfg.seed)
        scans_last = _procedural_test_scans(root)
    else:
        default_features = "geometric"
        name = "r2r"

    spec = default_features if features is None else features
    # Each file is parsed once: for the graphs and, when they are asked for, the geometric features.
    keep_parsed = isinstance(spec, str) and spec.strip().lower() == GEOMETRIC_SPEC
    # Stable sort: sorted scans, the test houses (generator version 3) after the others, so that
    # every other node keeps its global id (and feature row) of the worlds without them.
    scans = sorted(list_scans(connectivity_dir), key=lambda s: s in scans_last)
    parsed = {s: read_connectivity_file(connectivity_path(connectivity_dir, s)) for s in scans}
    graphs = {s: graph_from_connectivity(conn) for s, conn in parsed.items()}
    if not keep_parsed:
        parsed = {}
    split_files, unreleased = reference_splits(r2r_dir)
    if unreleased and splits is None:
        logger.warning(
            "%s has no reference paths (the unreleased R2R test split): not loaded; "
            "val_unseen is the held-out split of this world",
            unreleased[UNRELEASED_SPLIT],
        )
    wanted = list(split_files) if splits is None else list(splits)
    for s in wanted:
        if s in unreleased:
            raise ConfigError(
                f"split {s!r} ({unreleased[s]}) has no reference paths (the unreleased R2R test split): "
                "it can be neither navigated nor scored; val_unseen is the held-out split of real data"
            )
        if s not in split_files:
            raise ConfigError(f"unknown split {s!r}; {r2r_dir} holds {sorted(split_files)}")
    episodes: dict[str, list[Episode]] = {}
    for s in wanted:
        items = read_r2r_items(split_files[s])
        for item in items:
            validate_item_on_graphs(item, graphs, split_files[s])
        episodes[s] = episodes_from_items(items, s)

    vocab = None
    tokens: dict[str, list[str]] = {}  # instruction -> tokens, shared with the episode tables
    if "train" in split_files:
        train = (
            episodes["train"]
            if "train" in episodes
            else episodes_from_items(read_r2r_items(split_files["train"]), "train")
        )
        vocab = Vocab.build_from_tokens(_tokenized(tokens, [e.instruction for e in train]))
    else:
        logger.warning("%s has no R2R_train.json: no vocabulary can be built", r2r_dir)

    loaded_scans = {e.scan for eps in episodes.values() for e in eps}
    used = [s for s in graphs if s in loaded_scans] or list(graphs)
    table = load_features(
        spec,
        _feature_keys(graphs, used),
        connectivity_dir=connectivity_dir,
        dtype=feature_dtype,
        connectivity=parsed,
    )
    del parsed
    loaded = World(
        name=name,
        graphs=graphs,
        splits=episodes,
        features=table,
        vocab=vocab,
        source={
            "connectivity_dir": str(connectivity_dir),
            "r2r_dir": str(r2r_dir),
            "features": str(features or default_features),
        },
    )
    derived_table(loaded, "instruction_tokens", lambda: tokens)
    return loaded


def _procedural_test_scans(root: Path) -> frozenset[str]:
    """The test houses of a generated procedural world, from its ``world.json``."""
    record = read_json(root / "world.json", "procedural world record", expect=dict)
    return frozenset(record.get("splits", {}).get("test", {}).get("scans", []))


def _tokenized(cache: dict[str, list[str]], texts: list[str]) -> list[list[str]]:
    """:func:`tokenize` of each text, each distinct text split once and kept in ``cache``."""
    out = []
    for text in texts:
        toks = cache.get(text)
        if toks is None:
            toks = cache[text] = tokenize(text)
        out.append(toks)
    return out


def instruction_tokens(world: World, texts: list[str]) -> list[list[str]]:
    """The tokens of ``texts``, split once per world: the vocabulary build's tokenization, reused
    by every core's episode tables (R2R start-up spent half its time tokenizing twice)."""
    return _tokenized(derived_table(world, "instruction_tokens", dict), texts)


@functools.lru_cache(maxsize=4)
def _cached_world(world, world_seed, connectivity_dir, r2r_dir, features, feature_dtype) -> World:
    return load_world(
        world,
        world_seed=world_seed,
        connectivity_dir=connectivity_dir,
        r2r_dir=r2r_dir,
        features=features,
        feature_dtype=feature_dtype,
    )


def world_from_flags(feature_dtype: str = "float32", **flags) -> World:
    """The world named by the world flags (:data:`WORLD_KEYS`), loaded once per process and flag set.

    Environments built from flags share it; paths are resolved first so that equal paths hit the cache.
    """
    unknown = set(flags) - set(WORLD_KEYS)
    if unknown:
        raise ConfigError(f"unknown world option(s) {sorted(unknown)}; known: {list(WORLD_KEYS)}")
    paths = dict(flags)
    for key in ("connectivity_dir", "r2r_dir"):
        if paths.get(key) is not None:
            paths[key] = str(Path(paths[key]).resolve())
    if paths.get("features") not in (None, "geometric"):
        paths["features"] = str(Path(paths["features"]).resolve())
    return _cached_world(
        paths.get("world"),
        exact_int(paths.get("world_seed", 0), "world_seed", low=0),
        paths.get("connectivity_dir"),
        paths.get("r2r_dir"),
        paths.get("features"),
        feature_dtype,
    )


_DERIVED: weakref.WeakKeyDictionary[World, dict[Hashable, object]] = weakref.WeakKeyDictionary()


def derived_table(world: World, key: Hashable, build: Callable[[], T]) -> T:
    """``build()`` computed once per ``(world, key)`` and kept while the world lives.

    Kept beside the world rather than in its ``__dict__``, so a World stays a plain record;
    the core keeps its flat graph tables here (one set per K).
    """
    per_world = _DERIVED.setdefault(world, {})
    if key not in per_world:
        per_world[key] = build()
    return per_world[key]  # type: ignore[return-value]
