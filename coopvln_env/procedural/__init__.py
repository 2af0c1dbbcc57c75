"""The embedded default world: procedural houses written in the real Matterport/R2R formats.

`ensure_procedural_world()` returns the directory of a generated world (generating it into the
cache on first use): connectivity graphs, R2R splits and per-view features that the ordinary
loaders read exactly like the real data, so the environment works without the Matterport
licence. The world is deterministic from `ProceduralConfig.seed`.

Example:
    >>> from coopvln_env.procedural import ProceduralConfig, ensure_procedural_world
    >>> path = ensure_procedural_world(ProceduralConfig(seed=0))  # doctest: +SKIP
"""

from __future__ import annotations

from coopvln_env.procedural.catalog import INFORMATIVE_DIMS, OBJECT_TYPES, ROOM_TYPES, feature_layout
from coopvln_env.procedural.config import GENERATOR_VERSION, ProceduralConfig
from coopvln_env.procedural.instructions import mentions
from coopvln_env.procedural.writer import (
    FEATURES_FILE,
    SPLITS,
    ProceduralWorld,
    build_world,
    default_cache_dir,
    ensure_procedural_world,
    generate_world,
    world_dir,
    write_world,
)

__all__ = [
    "FEATURES_FILE",
    "GENERATOR_VERSION",
    "INFORMATIVE_DIMS",
    "OBJECT_TYPES",
    "ROOM_TYPES",
    "SPLITS",
    "ProceduralConfig",
    "ProceduralWorld",
    "build_world",
    "default_cache_dir",
    "ensure_procedural_world",
    "feature_layout",
    "generate_world",
    "mentions",
    "world_dir",
    "write_world",
]
