"""Configuration of the procedural-houses world.

One frozen dataclass holds every knob, so that a world is a pure function of its config: the
cache key is a hash of these fields (plus the generator version) and `world.json` records them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any, NoReturn

from coopvln_env.config_fields import dataclass_from_mapping
from coopvln_env.errors import ConfigError
from coopvln_env.procedural.catalog import INFORMATIVE_DIMS

#: Bump on any change that alters the generated files for an unchanged config, so that stale
#: cached worlds are never reused (the cache key is this string plus the config hash).
#: Version 3 added the held-out `test` split; the files of version 2 are unchanged byte for byte
#: except `connectivity/scans.txt` and the feature file (the test houses appended) and
#: `world.json`.
GENERATOR_VERSION = "3"


_INT_FIELDS = (
    "seed",
    "train_houses",
    "unseen_houses",
    "paths_per_house",
    "val_seen_paths_per_house",
    "unseen_paths_per_house",
    "instructions_per_path",
    "min_floors",
    "max_floors",
    "max_degree",
    "min_path_viewpoints",
    "max_path_viewpoints",
    "feature_dim",
)
#: Int fields where None means "the same as the val_unseen field".
_OPTIONAL_INT_FIELDS = ("test_houses", "test_paths_per_house")


@dataclass(frozen=True)
class ProceduralConfig:
    """Size and difficulty of a procedural world.

    The defaults give a world shaped like R2R on Matterport (about 22 train houses with
    ~4k instructions, 6 unseen houses, 6 held-out test houses) that generates in a few seconds.

    Attributes:
        seed: Root of every random draw. Each house, its paths and its features draw from their
            own stream derived from (seed, split group, house index), so adding houses does not
            change the existing ones.
        train_houses: Houses of the `train` and `val_seen` splits.
        unseen_houses: Houses of `val_unseen` only (never seen in training).
        test_houses: Houses of the held-out `test` split only, disjoint from the train and
            unseen houses; None (the default) takes `unseen_houses`. They are generated after
            every other house from their own streams, so the other splits do not depend on them.
        paths_per_house: Reference paths per train house in `train`.
        val_seen_paths_per_house: Further paths per train house in `val_seen`, disjoint from
            the train paths (no shared start/goal pair).
        unseen_paths_per_house: Paths per unseen house in `val_unseen`.
        test_paths_per_house: Paths per test house in `test`; None (the default) takes
            `unseen_paths_per_house`.
        instructions_per_path: Instructions written for each path (R2R has 3).
        min_floors: Fewest floors of a house.
        max_floors: Most floors of a house (drawn uniformly between the two).
        floor_height: Metres between two floors (Matterport houses: about 3 m).
        camera_height: Mean camera height above the floor; each viewpoint jitters around it
            inside the real range 0.66-1.60 m.
        viewpoint_spacing: Target distance between neighbouring viewpoints in a room; it sets
            the edge-length distribution (real median 2.04 m) and the node count.
        edge_radius: Longest ordinary edge; pairs closer than this with line of sight are
            candidate edges.
        diagonal_edge_prob: Probability of keeping a candidate edge longer than 1.2 spacings
            (mostly grid diagonals); it tunes the mean degree (real 4.09).
        long_edge_prob: Probability per line-of-sight pair between `edge_radius` and 9 m of a
            long edge, giving the long tail of the real edge lengths (max 9.17 m).
        max_degree: Degree cap per viewpoint (real max 13).
        excluded_fraction: Fraction of viewpoints written with `included: false`, like the
            real scans (2.2%); they are chosen so that the loaded graph stays connected.
        min_path_viewpoints: Shortest reference path, in viewpoints (R2R: 4).
        max_path_viewpoints: Longest reference path, in viewpoints (R2R: 7).
        min_path_distance: Smallest start-goal geodesic distance in metres (R2R: 5).
        max_path_distance: Largest start-goal geodesic distance in metres.
        feature_dim: Width D of the per-view features; the first 52 dims are informative
            (see `coopvln_env.procedural.catalog.feature_layout`), the rest are distractors.
        feature_noise: Standard deviation of the Gaussian noise added to every feature, so that
            features are not a clean lookup table.
        distractor_objects: Mean number (Poisson) of extra objects per room that are not tied to
            the room type, so that objects alone do not give the room away.
    """

    seed: int = 0
    train_houses: int = 22
    unseen_houses: int = 6
    paths_per_house: int = 60
    val_seen_paths_per_house: int = 8
    unseen_paths_per_house: int = 50
    test_houses: int | None = None
    test_paths_per_house: int | None = None
    instructions_per_path: int = 3
    min_floors: int = 1
    max_floors: int = 3
    floor_height: float = 3.0
    camera_height: float = 1.5
    viewpoint_spacing: float = 2.1
    edge_radius: float = 3.2
    diagonal_edge_prob: float = 0.4
    long_edge_prob: float = 0.06
    max_degree: int = 12
    excluded_fraction: float = 0.02
    min_path_viewpoints: int = 4
    max_path_viewpoints: int = 7
    min_path_distance: float = 5.0
    max_path_distance: float = 20.0
    feature_dim: int = 64
    feature_noise: float = 0.05
    distractor_objects: float = 0.6

    def __post_init__(self) -> None:
        self._check_types()
        self._check_ranges()

    def _fail(self, field: str, why: str) -> NoReturn:
        raise ConfigError(f"ProceduralConfig.{field}={getattr(self, field)!r}: {why}")

    def _check_types(self) -> None:
        """Ints must be ints; every float field becomes a finite float (one cache key per value)."""
        for name in _INT_FIELDS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                self._fail(name, "must be an int")
        for name in _OPTIONAL_INT_FIELDS:
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
                self._fail(name, "must be an int or None (the same as val_unseen)")
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(f.default, float):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    self._fail(f.name, "must be a number")
                # Normalised so that floor_height=3 and floor_height=3.0 give the same cache key.
                object.__setattr__(self, f.name, float(value))
                if not math.isfinite(float(value)):
                    self._fail(f.name, "must be finite")

    def _check_ranges(self) -> None:
        """Each field within the range that yields an R2R-like world (or any world at all)."""
        fail = self._fail
        if self.seed < 0:
            fail("seed", "must be >= 0")
        if self.train_houses < 1:
            fail("train_houses", "must be >= 1")
        if self.unseen_houses < 0:
            fail("unseen_houses", "must be >= 0")
        for name in ("test_houses", "test_paths_per_house"):
            value = getattr(self, name)
            if value is not None and value < 0:
                fail(name, "must be >= 0 (or None: the same as val_unseen)")
        for name in ("paths_per_house", "val_seen_paths_per_house", "unseen_paths_per_house"):
            if getattr(self, name) < 0:
                fail(name, "must be >= 0")
        if self.instructions_per_path < 1:
            fail("instructions_per_path", "must be >= 1")
        if not 1 <= self.min_floors <= self.max_floors <= 4:
            fail("max_floors", f"need 1 <= min_floors ({self.min_floors}) <= max_floors <= 4")
        if not 2.0 <= self.floor_height <= 6.0:
            fail("floor_height", "must be in [2, 6] metres")
        if not 0.8 <= self.camera_height <= 1.55:
            fail("camera_height", "must be in [0.8, 1.55] metres (the real heights are 0.66-1.60)")
        if not 1.0 <= self.viewpoint_spacing <= 4.0:
            fail("viewpoint_spacing", "must be in [1, 4] metres")
        if not 1.3 * self.viewpoint_spacing <= self.edge_radius <= 9.0:
            fail(
                "edge_radius",
                f"must be in [1.3 * viewpoint_spacing, 9] = [{1.3 * self.viewpoint_spacing}, 9]",
            )
        for name in ("diagonal_edge_prob", "long_edge_prob", "excluded_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                fail(name, "must be a probability in [0, 1]")
        if self.excluded_fraction > 0.2:
            fail("excluded_fraction", "must be <= 0.2 (the real scans exclude about 2%)")
        if not 3 <= self.max_degree <= 13:
            fail("max_degree", "must be in [3, 13] (the real maximum is 13)")
        if not 2 <= self.min_path_viewpoints <= self.max_path_viewpoints <= 12:
            fail("max_path_viewpoints", "need 2 <= min_path_viewpoints <= max_path_viewpoints <= 12")
        if not 0.0 < self.min_path_distance < self.max_path_distance:
            fail("max_path_distance", "need 0 < min_path_distance < max_path_distance")
        if self.feature_dim < INFORMATIVE_DIMS:
            fail("feature_dim", f"must be >= {INFORMATIVE_DIMS}, the number of informative dims")
        if self.feature_noise < 0.0:
            fail("feature_noise", "must be >= 0")
        if not 0.0 <= self.distractor_objects <= 5.0:
            fail("distractor_objects", "must be in [0, 5] per room")

    @property
    def test_house_count(self) -> int:
        """Houses of the `test` split: `test_houses`, or `unseen_houses` when that is None."""
        return self.unseen_houses if self.test_houses is None else self.test_houses

    @property
    def test_path_count(self) -> int:
        """Paths per test house: `test_paths_per_house`, or `unseen_paths_per_house` when None."""
        return self.unseen_paths_per_house if self.test_paths_per_house is None else self.test_paths_per_house

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict of every field, as saved in `world.json`."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ProceduralConfig:
        """Builds a config from a dict, rejecting unknown keys (a typo must not be ignored).

        Raises:
            ConfigError: on an unknown key or an invalid value.
        """
        return dataclass_from_mapping(cls, data)

    def config_hash(self) -> str:
        """12 hex chars identifying the config: the second half of the cache key.

        Floats are written by `json` (shortest round-trip repr) after `__post_init__` made every
        float field a float, so equal configs always hash equally.
        """
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]
