"""Objects of a house: the typical furniture of each room type plus a few distractors.

Objects stand against a wall, hang on one or stand in the middle of the room, clear of the
viewpoints (a camera cannot stand inside a sofa), of the doorways and of each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coopvln_env.procedural.catalog import DISTRACTOR_OBJECTS, OBJECT_SPECS, ROOM_OBJECTS, ObjectSpec
from coopvln_env.procedural.floorplan import Door, Rect, Room

#: Tries per object before it is left out of its room.
_ATTEMPTS = 12
#: Of those, how many try the middle of the room first for a "center" object.
_CENTER_ATTEMPTS = 6


@dataclass(frozen=True)
class PlacedObject:
    """One object instance; `distractor` objects are not tied to their room's type."""

    index: int
    type: str
    room: int
    floor: int
    x: float
    y: float
    distractor: bool


def place_objects(
    rng: np.random.Generator,
    rooms: list[Room],
    doors: list[Door],
    xy: np.ndarray,
    vp_room: np.ndarray,
    distractor_mean: float,
) -> list[PlacedObject]:
    """Objects of every room, drawn room by room.

    Args:
        rng: The house's layout stream.
        rooms: Every room of the house.
        doors: Every door (objects keep clear of them).
        xy: (n, 2) viewpoint positions (objects keep clear of them).
        vp_room: (n,) room of each viewpoint.
        distractor_mean: Poisson mean of the distractor objects per room.
    """
    objects: list[PlacedObject] = []
    door_centres: dict[int, list[tuple[float, float]]] = {}
    for d in doors:
        for room_index in d.rooms:
            door_centres.setdefault(room_index, []).append(d.center)
    for room in rooms:
        here = xy[vp_room == room.index]
        placed_here: list[tuple[float, float, float]] = []
        for name, distractor in _wanted(rng, room.type, distractor_mean):
            spec = OBJECT_SPECS[name]
            x0, y0, x1, y1 = room.rect
            if 2 * spec.radius + 0.3 > min(x1 - x0, y1 - y0) and spec.placement != "mounted":
                continue
            # Rugs lie under things and mounted objects hang above them: neither needs clearance.
            solid = spec.placement != "mounted" and name != "rug"
            for attempt in range(_ATTEMPTS):
                px, py = _candidate(rng, spec, room.rect, attempt)
                if _clear(spec, solid, px, py, here, door_centres.get(room.index, []), placed_here):
                    if solid:
                        placed_here.append((px, py, spec.radius))
                    objects.append(
                        PlacedObject(
                            len(objects), name, room.index, room.floor, float(px), float(py), distractor
                        )
                    )
                    break
    return objects


def _wanted(rng: np.random.Generator, room_type: str, distractor_mean: float) -> list[tuple[str, bool]]:
    """(object type, is distractor) a room asks for: its typical objects, then distractors."""
    wanted: list[tuple[str, bool]] = []
    for name, p in ROOM_OBJECTS[room_type]:
        if rng.random() < p:
            wanted.append((name, False))
    for _ in range(int(rng.poisson(distractor_mean))):
        name = DISTRACTOR_OBJECTS[int(rng.integers(len(DISTRACTOR_OBJECTS)))]
        if all(name != w for w, _ in wanted):
            wanted.append((name, True))
    return wanted


def _candidate(rng: np.random.Generator, spec: ObjectSpec, rect: Rect, attempt: int) -> tuple[float, float]:
    """One try at a position: the room's middle for a centre object's first tries, else a wall."""
    x0, y0, x1, y1 = rect
    if spec.placement == "center" and attempt < _CENTER_ATTEMPTS:
        px = rng.uniform(x0 + 0.4 * (x1 - x0), x1 - 0.4 * (x1 - x0))
        py = rng.uniform(y0 + 0.4 * (y1 - y0), y1 - 0.4 * (y1 - y0))
        return px, py
    off = 0.16 if spec.placement == "mounted" else spec.radius + 0.05
    along = min(spec.radius + 0.1, 0.45 * min(x1 - x0, y1 - y0))
    side = int(rng.integers(4))
    if side < 2:
        px = rng.uniform(x0 + along, x1 - along)
        py = y0 + off if side == 0 else y1 - off
    else:
        py = rng.uniform(y0 + along, y1 - along)
        px = x0 + off if side == 2 else x1 - off
    return px, py


def _clear(
    spec: ObjectSpec,
    solid: bool,
    px: float,
    py: float,
    here: np.ndarray,
    door_centres: list[tuple[float, float]],
    placed_here: list[tuple[float, float, float]],
) -> bool:
    """Whether an object at (px, py) keeps clear of the viewpoints, doors and solid objects."""
    r = spec.radius
    ok = True
    if solid and len(here):
        ok = bool(np.min(np.hypot(here[:, 0] - px, here[:, 1] - py)) > r + 0.35)
    for cx, cy in door_centres:
        ok = ok and math.hypot(cx - px, cy - py) > r + 0.7
    if solid:
        ok = ok and all(math.hypot(qx - px, qy - py) > r + qr for qx, qy, qr in placed_here)
    return ok
