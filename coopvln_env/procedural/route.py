"""What a reference path passes through: rooms, doorways, stairs, turns and landmarks.

The path is cut into segments by the rooms it crosses (doorways are the cuts, stairs are their
own segments). `Route` answers the questions the instruction writer asks about a segment
(which room, is it named by the features, which turn leads into it, which landmarks are near);
it draws nothing, so it is computed once per path and shared by its instructions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from coopvln_env.procedural.catalog import DIM, ROOM_TYPES, VISIBLE_THRESHOLD
from coopvln_env.procedural.features import visible_room_types, wrap_deg
from coopvln_env.procedural.houses import House
from coopvln_env.procedural.viewpoints import KIND_DOOR, KIND_FLIGHT

#: An object is a usable landmark from a viewpoint when its best view weight reaches this.
LANDMARK_WEIGHT = 0.25
#: Half-width (deg) of "ahead" when telling on which side a landmark stands.
AHEAD_DEG = 35.0


def turn_side(rel_deg: float) -> str:
    """ "right" for a direction clockwise of the walking direction (seen from above), else "left"
    (so an exact U-turn, which `wrap_deg` makes -180, is said as "left")."""
    return "right" if rel_deg > 0 else "left"


def side_of(rel_deg: float, ahead: float = AHEAD_DEG) -> str:
    """ "ahead", "right" or "left" of a direction `rel_deg` off the walking direction."""
    if abs(rel_deg) <= ahead:
        return "ahead"
    return turn_side(rel_deg)


@dataclass
class Segment:
    """A run of path positions in one room or on one flight of stairs."""

    region: tuple[str, int]  # ("room", room index) or ("flight", flight index)
    nodes: list[int] = field(default_factory=list)  # positions in the path
    door_before: int | None = None  # path position of the doorway just before it


@dataclass
class HouseSight:
    """What the clean features show from each viewpoint of a house (computed once per house)."""

    rooms: np.ndarray  # (n, n_room_types) bool
    door: np.ndarray  # (n,) bool
    stairs: np.ndarray  # (n,) bool
    object_weight: np.ndarray  # (n, n_objects)

    @classmethod
    def from_features(cls, features: np.ndarray, object_weight: np.ndarray) -> HouseSight:
        """Summarises (n, 36, D) clean features."""
        return cls(
            rooms=visible_room_types(features),
            door=features[:, :, DIM["door"]].max(axis=1) >= VISIBLE_THRESHOLD,
            stairs=features[:, :, DIM["stairs"]].max(axis=1) >= VISIBLE_THRESHOLD,
            object_weight=object_weight,
        )


class Route:
    """One reference path of a house, cut into segments, with its turns and landmarks.

    Attributes:
        path: House viewpoint indices of the path.
        heading: Start heading (radians, R2R convention).
        turns: Turn at each path position (deg, right positive; 0 at both ends).
        segments: The rooms and flights the path crosses, in order.
        end_door: Path position of a doorway the path ends in (None if it ends in a room).
        start_door: Whether the path starts in a doorway.
    """

    def __init__(self, house: House, sight: HouseSight, path: list[int], heading: float) -> None:
        self.house = house
        self.sight = sight
        self.path = path
        self.heading = heading
        self.last = len(path) - 1
        pos = house.positions[path]
        d = pos[1:] - pos[:-1]
        self.edge_heading = np.degrees(np.arctan2(d[:, 0], d[:, 1]))  # per edge, world
        self.turns = (
            [0.0]
            + [wrap_deg(self.edge_heading[i] - self.edge_heading[i - 1]) for i in range(1, len(path) - 1)]
            + [0.0]
        )
        self.segments, self.end_door = self._segments()
        self.start_door = bool(house.kind[path[0]] == KIND_DOOR)
        self._sight_cache: dict[int, list[tuple[int, float, str]]] = {}

    def _region(self, i: int) -> tuple[str, int] | None:
        v = self.path[i]
        k = self.house.kind[v]
        if k == KIND_DOOR:
            return None
        if k == KIND_FLIGHT:
            return ("flight", int(self.house.flight[v]))
        return ("room", int(self.house.room[v]))

    def _segments(self) -> tuple[list[Segment], int | None]:
        segs: list[Segment] = []
        pending: int | None = None
        for i in range(len(self.path)):
            r = self._region(i)
            if r is None:
                pending = i
                continue
            if segs and segs[-1].region == r:
                segs[-1].nodes.append(i)
            else:
                segs.append(Segment(r, [i], pending))
            pending = None
        return segs, pending

    def room_type(self, seg: Segment) -> str:
        """Room type of a segment ("staircase" on a flight)."""
        return self.house.rooms[seg.region[1]].type if seg.region[0] == "room" else "staircase"

    def room_visible(self, seg: Segment) -> bool:
        """Whether the segment's room type shows in a view of one of its viewpoints (or doors)."""
        t = ROOM_TYPES.index(self.room_type(seg))
        idx = list(seg.nodes) + ([seg.door_before] if seg.door_before is not None else [])
        return bool(self.sight.rooms[[self.path[i] for i in idx], t].any())

    def door_seen(self, seg: Segment) -> bool:
        """Whether a door shows from the viewpoints just before or at the start of a segment."""
        first = seg.nodes[0] if seg.door_before is None else seg.door_before
        idx = [i for i in (first - 1, first) if i >= 0]
        return bool(self.sight.door[[self.path[i] for i in idx]].any())

    def stairs_seen(self, positions: list[int]) -> bool:
        """Whether the stairs show from one of these path positions."""
        return bool(self.sight.stairs[[self.path[i] for i in positions]].any())

    def climbs(self, seg: Segment) -> bool:
        """Whether a flight segment goes up (compares the viewpoints around it)."""
        before = self.path[max(seg.nodes[0] - 1, 0)]
        after = self.path[min(seg.nodes[-1] + 1, self.last)]
        return bool(self.house.level[after] >= self.house.level[before])

    def walk_heading(self, i: int) -> float:
        """World heading (deg) of the edge leaving path position i (the last edge at the goal)."""
        return float(self.edge_heading[min(i, len(self.path) - 2)])

    def entry_turn(self, seg: Segment) -> float:
        """Largest turn made just before entering the segment (deg, right positive)."""
        b = seg.nodes[0] if seg.door_before is None else seg.door_before
        cands = [i for i in (b - 2, b - 1, b) if 1 <= i <= len(self.path) - 2]
        if not cands:
            return 0.0
        return max((self.turns[i] for i in cands), key=abs)

    def _sightings(self, i: int) -> list[tuple[int, float, str]]:
        """(object index, distance, side) of the usable landmarks seen from path position i."""
        if i not in self._sight_cache:
            v = self.path[i]
            objs = np.nonzero(self.sight.object_weight[v] >= LANDMARK_WEIGHT)[0]
            out = []
            if len(objs):
                xy = np.array([(self.house.objects[int(o)].x, self.house.objects[int(o)].y) for o in objs])
                local = xy - self.house.local_xy[v]
                dist = np.hypot(local[:, 0], local[:, 1])
                # A local heading h is the world heading h + rotation.
                heading = np.degrees(np.arctan2(local[:, 0], local[:, 1]) + self.house.rotation)
                for o, d, h in zip(objs, dist, heading):
                    out.append((int(o), float(d), side_of(wrap_deg(float(h) - self.walk_heading(i)))))
            self._sight_cache[i] = out
        return self._sight_cache[i]

    def landmarks(self, positions: list[int], max_dist: float = 4.0) -> list[tuple[int, int, str]]:
        """(object index, path position, side) of usable landmarks seen from these positions,
        nearest first."""
        found: dict[int, tuple[float, int, str]] = {}
        for i in positions:
            for o, dist, side in self._sightings(i):
                if dist > max_dist:
                    continue
                if o not in found or dist < found[o][0]:
                    found[o] = (dist, i, side)
        order = sorted(found, key=lambda o: (found[o][0], o))
        # Two instances of one type near the path would make "the plant" ambiguous: keep the nearest.
        seen_types: set[str] = set()
        out = []
        for o in order:
            t = self.house.objects[o].type
            if t in seen_types:
                continue
            seen_types.add(t)
            out.append((o, found[o][1], found[o][2]))
        return out
