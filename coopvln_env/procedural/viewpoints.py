"""Viewpoints of a house: a jittered grid in each room, one in every doorway, and the stairs.

The arrays are indexed like the connectivity file, so the order in which viewpoints are added
(stair ends, room grids, doorways, steps of the flights) is part of the output format.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from coopvln_env.procedural.floorplan import FloorPlan, Rect

# Viewpoint kinds.
KIND_ROOM = 0
KIND_DOOR = 1
KIND_FOOT = 2  # bottom of a flight of stairs
KIND_LANDING = 3  # top of a flight of stairs
KIND_FLIGHT = 4  # on the stairs between two floors

#: Clearance between a room-grid viewpoint and the walls.
ROOM_MARGIN = 0.6
#: Fractions of a flight's climb where its two intermediate viewpoints stand.
_STEP_FRACTIONS = (1.0 / 3.0, 2.0 / 3.0)


@dataclass(frozen=True)
class Flight:
    """Stairs from `start` on floor `lower_floor` up to `end` on the floor above (local xy)."""

    index: int
    lower_floor: int
    start: tuple[float, float]
    end: tuple[float, float]


@dataclass
class Viewpoints:
    """Viewpoints as they are added, then as the arrays `House` holds (`arrays()`).

    `chains` lists, per flight, the viewpoints from its foot to its landing, which the stairs
    join in a line.
    """

    xy: list[tuple[float, float]] = field(default_factory=list)
    level: list[float] = field(default_factory=list)
    kind: list[int] = field(default_factory=list)
    room: list[int] = field(default_factory=list)
    door: list[int] = field(default_factory=list)
    flight: list[int] = field(default_factory=list)
    flights: list[Flight] = field(default_factory=list)
    chains: list[list[int]] = field(default_factory=list)

    def add(
        self,
        p: Sequence[float] | np.ndarray,
        level: float,
        kind: int,
        room: int,
        door: int = -1,
        flight: int = -1,
    ) -> int:
        """Appends one viewpoint and returns its index."""
        self.xy.append((float(p[0]), float(p[1])))
        self.level.append(level)
        self.kind.append(kind)
        self.room.append(room)
        self.door.append(door)
        self.flight.append(flight)
        return len(self.xy) - 1

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-viewpoint arrays under the names of `House`'s fields."""
        return {
            "local_xy": np.array(self.xy, dtype=np.float64),
            "level": np.array(self.level, dtype=np.float64),
            "kind": np.array(self.kind, dtype=np.int8),
            "room": np.array(self.room, dtype=np.int32),
            "door": np.array(self.door, dtype=np.int32),
            "flight": np.array(self.flight, dtype=np.int32),
        }


def place_viewpoints(rng: np.random.Generator, plan: FloorPlan, spacing: float) -> Viewpoints:
    """Every viewpoint of a house, with its flights of stairs (`spacing`: grid step, metres)."""
    vps = Viewpoints()
    foot, landing = _stair_ends(vps, plan)
    for floor in range(plan.n_floors - 1):
        a, b = vps.xy[foot[floor]], vps.xy[landing[floor + 1]]
        vps.flights.append(Flight(floor, floor, a, b))
    for room in plan.rooms:
        if room.type == "staircase":
            continue
        for p in _room_grid(rng, room.rect, spacing):
            vps.add(p, room.floor, KIND_ROOM, room.index)
    for d in plan.doors:
        vps.add(d.center, d.floor, KIND_DOOR, d.rooms[0], door=d.index)
    for fl in vps.flights:
        a, b = np.array(fl.start), np.array(fl.end)
        room = plan.stair_room[fl.lower_floor]
        chain = [foot[fl.lower_floor]]
        for frac in _STEP_FRACTIONS:
            chain.append(
                vps.add(a + frac * (b - a), fl.lower_floor + frac, KIND_FLIGHT, room, flight=fl.index)
            )
        chain.append(landing[fl.lower_floor + 1])
        vps.chains.append(chain)
    return vps


def _stair_ends(vps: Viewpoints, plan: FloorPlan) -> tuple[dict[int, int], dict[int, int]]:
    """Foot and landing viewpoints per floor: from the hallway side of the stair room up to its
    far side, one floor higher."""
    foot: dict[int, int] = {}
    landing: dict[int, int] = {}
    for floor, r in plan.stair_room.items():
        x0, y0, x1, y1 = plan.rooms[r].rect
        xc = 0.5 * (x0 + x1)
        # In the front strip the hallway is at y1.
        y_near, y_far = (y1 - 0.6, y0 + 0.6) if plan.stairs_in_front else (y0 + 0.6, y1 - 0.6)
        if floor < plan.n_floors - 1:
            foot[floor] = vps.add((xc - 0.3, y_near), floor, KIND_FOOT, r)
        if floor > 0:
            landing[floor] = vps.add((xc + 0.3, y_far), floor, KIND_LANDING, r)
    return foot, landing


def _room_grid(rng: np.random.Generator, rect: Rect, spacing: float) -> np.ndarray:
    """Jittered grid of viewpoints inside a room, about `spacing` apart."""
    x0, y0, x1, y1 = rect
    s = spacing * rng.uniform(0.9, 1.15)
    axes = []
    for lo, hi in ((x0, x1), (y0, y1)):
        inner_lo, inner_hi = lo + ROOM_MARGIN, hi - ROOM_MARGIN
        if inner_hi - inner_lo <= 0:
            axes.append(np.array([(lo + hi) / 2]))
            continue
        n = 1 + int((inner_hi - inner_lo) / s + 0.3)
        axes.append(np.array([(lo + hi) / 2]) if n == 1 else np.linspace(inner_lo, inner_hi, n))
    gx, gy = np.meshgrid(axes[0], axes[1], indexing="xy")
    points = np.column_stack([gx.ravel(), gy.ravel()])
    points = points + rng.normal(0.0, 0.15, points.shape)
    points[:, 0] = np.clip(points[:, 0], x0 + 0.4, x1 - 0.4) if x1 - x0 > 0.8 else (x0 + x1) / 2
    points[:, 1] = np.clip(points[:, 1], y0 + 0.4, y1 - 0.4) if y1 - y0 > 0.8 else (y0 + y1) / 2
    if rng.random() < 0.03:
        # A near-duplicate pano, like the real scans' 0.0002 m edges.
        k = int(rng.integers(len(points)))
        points = np.vstack([points, points[k] + rng.uniform(-0.3, 0.3, 2)])
    return points
