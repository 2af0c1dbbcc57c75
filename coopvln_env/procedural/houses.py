"""A procedural house: its layout, viewpoints and navigation graph, generated in steps.

`generate_house` runs the steps in order, all drawing from the house's own layout stream: the
floor plan (`floorplan`), the viewpoints (`viewpoints`), the objects (`placement`), the graph
(`edges`), then the camera heights and the world frame. Everything is built in a local frame
(x along the hallway, y across it, metres); the house is then rotated by a random heading and
shifted, as real scans have arbitrary world frames.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from coopvln_env.procedural.config import ProceduralConfig
from coopvln_env.procedural.edges import exclude_viewpoints, house_edges
from coopvln_env.procedural.floorplan import Door, Room, lay_out_floors
from coopvln_env.procedural.placement import PlacedObject, place_objects
from coopvln_env.procedural.raster import FloorRaster
from coopvln_env.procedural.viewpoints import KIND_DOOR, Flight, place_viewpoints

_BASE62 = "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"
#: Stream of each house group (the second SeedSequence word). A new group takes a new code, so
#: its houses never share a stream with (or consume a draw of) an existing group's houses.
GROUP_CODES = {"train": 0, "unseen": 1, "test": 2}
#: Purposes of a house's random streams (the fourth SeedSequence word).
STREAM_LAYOUT, STREAM_FEATURES, STREAM_PATHS, STREAM_INSTRUCTIONS, STREAM_NOISE = 0, 1, 2, 3, 4


@dataclass
class House:
    """One generated scan: layout, viewpoints and navigation graph.

    Viewpoint arrays are indexed like the connectivity file. `level` is the floor plus the
    fraction climbed for viewpoints on the stairs; `raster_floor` is the floor plan a viewpoint's
    line of sight is tested on.
    """

    scan: str
    n_floors: int
    floor_height: float
    rotation: float
    offset: np.ndarray
    rooms: list[Room]
    doors: list[Door]
    objects: list[PlacedObject]
    flights: list[Flight]
    rasters: list[FloorRaster]
    local_xy: np.ndarray
    level: np.ndarray
    height: np.ndarray
    kind: np.ndarray
    room: np.ndarray
    door: np.ndarray
    flight: np.ndarray
    edges: np.ndarray
    included: np.ndarray
    visible: np.ndarray
    viewpoint_ids: list[str]
    stair_room: dict[int, int] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of viewpoints in the file (included or not)."""
        return len(self.local_xy)

    @property
    def raster_floor(self) -> np.ndarray:
        """Floor plan used for each viewpoint's sight lines."""
        return np.clip(np.rint(self.level), 0, self.n_floors - 1).astype(np.int64)

    def to_world_xy(self, local: np.ndarray) -> np.ndarray:
        """Rotates local (..., 2) points so that a local heading h becomes h + rotation."""
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        x, y = local[..., 0], local[..., 1]
        return np.stack([x * c + y * s, -x * s + y * c], axis=-1) + self.offset

    @property
    def positions(self) -> np.ndarray:
        """(n, 3) camera centres in world coordinates (metres, z up)."""
        xy = self.to_world_xy(self.local_xy)
        z = self.level * self.floor_height + self.height
        return np.column_stack([xy, z])

    def unobstructed(self) -> np.ndarray:
        """(n, n) symmetric bool adjacency over all viewpoints (false on the diagonal)."""
        adj = np.zeros((self.n, self.n), dtype=bool)
        if len(self.edges):
            adj[self.edges[:, 0], self.edges[:, 1]] = True
            adj[self.edges[:, 1], self.edges[:, 0]] = True
        return adj

    def node_room_ids(self, i: int) -> tuple[int, ...]:
        """Rooms a viewpoint belongs to: two for a doorway, one otherwise."""
        if self.kind[i] == KIND_DOOR:
            return self.doors[int(self.door[i])].rooms
        return (int(self.room[i]),)


def scan_id(seed: int, group: str, index: int) -> str:
    """11-char alphanumeric scan id (like Matterport's `17DRP5sb8fy`), stable per house."""
    digest = hashlib.sha256(f"coopvln-procedural/{seed}/{group}/{index}".encode()).digest()
    value = int.from_bytes(digest[:16], "big")
    chars = []
    for _ in range(11):
        value, r = divmod(value, 62)
        chars.append(_BASE62[r])
    return "".join(chars)


def viewpoint_id(scan: str, index: int) -> str:
    """32 lowercase hex chars (like Matterport's image ids), stable per (scan, index)."""
    return hashlib.sha256(f"{scan}/viewpoint/{index}".encode()).hexdigest()[:32]


def house_stream(cfg: ProceduralConfig, group: str, index: int, purpose: int) -> np.random.Generator:
    """The random stream of one purpose (`STREAM_*`) of one house: (seed, group, index, purpose).

    Every house and every purpose draws from its own stream, so adding houses does not change the
    existing ones.
    """
    return np.random.default_rng(np.random.SeedSequence([cfg.seed, GROUP_CODES[group], index, purpose]))


def generate_house(cfg: ProceduralConfig, group: str, index: int) -> House:
    """Generates one house from its own random stream (seed, group, index).

    Args:
        cfg: World config.
        group: "train", "unseen" or "test" (`GROUP_CODES`): houses of the groups come from
            different streams, so unseen and test houses never repeat a train house.
        index: House number within its group.

    Returns:
        The house with its connected navigation graph.
    """
    rng = house_stream(cfg, group, index, STREAM_LAYOUT)
    scan = scan_id(cfg.seed, group, index)
    n_floors = int(rng.integers(cfg.min_floors, cfg.max_floors + 1))
    plan = lay_out_floors(rng, n_floors)
    rasters = plan.rasters()
    vps = place_viewpoints(rng, plan, cfg.viewpoint_spacing)
    arrays = vps.arrays()
    objects = place_objects(
        rng, plan.rooms, plan.doors, arrays["local_xy"], arrays["room"], cfg.distractor_objects
    )
    edges, visible = house_edges(
        rng, cfg, rasters, arrays["local_xy"], arrays["level"], arrays["kind"], vps.chains
    )
    included = exclude_viewpoints(rng, edges, arrays["kind"], cfg.excluded_fraction)
    n = len(vps.xy)
    # Drawn in this order (heights, heading, shift) after the graph: part of the output format.
    height = np.clip(rng.normal(cfg.camera_height, 0.04, n), 0.66, 1.60)
    rotation = float(rng.uniform(0.0, 2.0 * math.pi))
    offset = rng.uniform(-8.0, 8.0, 2)
    return House(
        scan=scan,
        n_floors=n_floors,
        floor_height=cfg.floor_height,
        rotation=rotation,
        offset=offset,
        rooms=plan.rooms,
        doors=plan.doors,
        objects=objects,
        flights=vps.flights,
        rasters=rasters,
        height=height,
        edges=edges,
        included=included,
        visible=visible,
        viewpoint_ids=[viewpoint_id(scan, i) for i in range(n)],
        stair_room=plan.stair_room,
        **arrays,
    )
