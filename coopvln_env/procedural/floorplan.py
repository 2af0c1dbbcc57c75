"""Floor plans: the rooms and doors of every floor of a house.

A house is laid out like most Matterport homes: a hallway runs across every floor, rooms line
both sides of it, large rooms may close its ends, and a staircase at the same place on every
floor joins the floors. Everything is in the house's local frame (x along the hallway, y across
it, metres). Every draw comes from the house's layout stream in a fixed order, so the order of
the calls below is part of the output format.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from coopvln_env.procedural.raster import FloorRaster

Rect = tuple[float, float, float, float]  # x0, y0, x1, y1
#: A wall or door gap: (axis, coord, lo, hi); axis "x" is a wall at x = coord spanning y in
#: [lo, hi], axis "y" a wall at y = coord spanning x in [lo, hi].
Wall = tuple[str, float, float, float]

#: Room types between which a wide opening (rather than a door) is likely.
_OPEN_PLAN = {"living room", "dining room", "kitchen", "family room", "entryway"}


@dataclass(frozen=True)
class Room:
    """An axis-aligned room of one floor (local frame)."""

    index: int
    floor: int
    type: str
    rect: Rect

    @property
    def area(self) -> float:
        """Floor area in square metres."""
        return (self.rect[2] - self.rect[0]) * (self.rect[3] - self.rect[1])


@dataclass(frozen=True)
class Door:
    """A gap in the wall between two rooms: axis "x" is a wall at x = coord, "y" at y = coord."""

    index: int
    floor: int
    rooms: tuple[int, int]
    axis: str
    coord: float
    lo: float
    hi: float

    @property
    def center(self) -> tuple[float, float]:
        """Middle of the gap, where the doorway viewpoint stands."""
        mid = 0.5 * (self.lo + self.hi)
        return (self.coord, mid) if self.axis == "x" else (mid, self.coord)


@dataclass
class FloorPlan:
    """Rooms and doors of every floor, and where the staircase stands.

    Attributes:
        n_floors: Number of floors.
        rooms: Every room, floor by floor (`Room.index` is the position in this list).
        doors: Every door, floor by floor.
        stair_room: Room index of the staircase on each floor (absent for one floor).
        stairs_in_front: Whether the staircase lies in the front strip (the hallway at its y1).
    """

    n_floors: int
    rooms: list[Room] = field(default_factory=list)
    doors: list[Door] = field(default_factory=list)
    stair_room: dict[int, int] = field(default_factory=dict)
    stairs_in_front: bool = False

    def rasters(self) -> list[FloorRaster]:
        """One occupancy raster per floor, for line of sight."""
        out = []
        for floor in range(self.n_floors):
            rects = [(r.index, r.rect) for r in self.rooms if r.floor == floor]
            gaps = [(d.axis, d.coord, d.lo, d.hi) for d in self.doors if d.floor == floor]
            out.append(FloorRaster(rects, gaps))
        return out


def lay_out_floors(rng: np.random.Generator, n_floors: int) -> FloorPlan:
    """Draws the footprint, then each floor's rooms, room types and doors."""
    shape = _house_shape(rng, n_floors)
    plan = FloorPlan(n_floors, stairs_in_front=shape.get("stair_strip") == 0.0)
    for floor in range(n_floors):
        slots = _floor_slots(rng, shape, floor, n_floors)
        _assign_types(rng, slots, floor, n_floors)
        base = len(plan.rooms)
        for k, s in enumerate(slots):
            plan.rooms.append(Room(base + k, floor, s.type, s.rect))
            if s.role == "stairs":
                plan.stair_room[floor] = base + k
        for i, j, (axis, coord, lo, hi) in _floor_doors(rng, slots):
            plan.doors.append(Door(len(plan.doors), floor, (base + i, base + j), axis, coord, lo, hi))
    return plan


@dataclass
class _Slot:
    rect: Rect
    role: str  # "hall", "strip", "back", "end", "endpart", "stairs", "balcony"
    strip: str = ""  # "front" / "back" for strip rooms
    parent: int = -1  # slot this one opens into (back rooms, end parts, balconies)
    type: str = ""


def _partition(
    rng: np.random.Generator, a: float, b: float, min_w: float = 2.4, max_w: float = 5.2
) -> list[tuple[float, float]]:
    """Splits [a, b] into room widths in [min_w, max_w] (one piece if it is too short)."""
    if b - a < 2 * min_w:
        return [(a, b)] if b - a > 1e-6 else []
    pieces: list[tuple[float, float]] = []
    x = a
    while b - x > max_w:
        w = rng.uniform(min_w, max_w)
        if b - (x + w) < min_w:
            w = (b - x) / 2.0
        pieces.append((x, x + w))
        x += w
    pieces.append((x, b))
    return pieces


def _house_shape(rng: np.random.Generator, n_floors: int) -> dict[str, float]:
    """Footprint, hallway band, end rooms and stair slot shared by every floor."""
    width_range, depth_range = {1: ((15.0, 27.0), (10.0, 16.0)), 2: ((12.0, 21.0), (9.0, 14.0))}.get(
        n_floors, ((10.0, 17.0), (9.0, 13.0))
    )
    width = rng.uniform(*width_range)
    depth = rng.uniform(*depth_range)
    hall = rng.uniform(1.3, 2.0)
    yc = rng.uniform(2.8, depth - hall - 2.8)
    left = rng.uniform(3.2, 5.5) if rng.random() < 0.5 else 0.0
    right = rng.uniform(3.2, 5.5) if rng.random() < 0.5 else 0.0
    if width - left - right < 5.5:
        right = 0.0
    if width - left - right < 5.5:
        left = 0.0
    shape = {"width": width, "depth": depth, "hall": hall, "yc": yc, "left": left, "right": right}
    if n_floors > 1:
        front_depth, back_depth = yc, depth - yc - hall
        shape["stair_strip"] = 0.0 if front_depth >= back_depth else 1.0
        shape["stair_x0"], shape["stair_x1"] = _stair_span(rng, left, width - right)
    return shape


def _stair_span(rng: np.random.Generator, a: float, b: float) -> tuple[float, float]:
    """x range of the staircase in [a, b], leaving no sliver too narrow for a room beside it."""
    ws = rng.uniform(2.4, 3.0)
    x0 = rng.uniform(a, b - ws)
    if 0 < x0 - a < 2.4:
        x0 = a
    if 0 < b - (x0 + ws) < 2.4:
        x0 = b - ws
        if 0 < x0 - a < 2.4:
            x0 = a
    return x0, x0 + ws


def _floor_slots(rng: np.random.Generator, shape: dict[str, float], floor: int, n_floors: int) -> list[_Slot]:
    """Room rectangles of one floor, before room types are chosen."""
    w, yc, hw = shape["width"], shape["yc"], shape["hall"]
    slots = [_Slot((shape["left"], yc, w - shape["right"], yc + hw), "hall", type="hallway")]
    _add_end_slots(rng, shape, slots)
    for name, (y0, y1) in {"front": (0.0, yc), "back": (yc + hw, shape["depth"])}.items():
        _add_strip_slots(rng, shape, slots, name, y0, y1, n_floors)
    if floor >= 1 and rng.random() < 0.4:
        _add_balcony(rng, shape["depth"], slots)
    return slots


def _add_end_slots(rng: np.random.Generator, shape: dict[str, float], slots: list[_Slot]) -> None:
    """Rooms closing the hallway's ends, some split in two across the hallway's line."""
    w, d, yc, hw = shape["width"], shape["depth"], shape["yc"], shape["hall"]
    for x0, x1 in ((0.0, shape["left"]), (w - shape["right"], w)):
        if x1 - x0 <= 0:
            continue
        if rng.random() < 0.35 and d >= 8.0:
            # The part that holds the hallway's end opens onto it; the other part opens into that.
            if rng.random() < 0.5:
                main, other = (x0, 0.0, x1, yc + hw), (x0, yc + hw, x1, d)
            else:
                main, other = (x0, yc, x1, d), (x0, 0.0, x1, yc)
            slots.append(_Slot(main, "end"))
            slots.append(_Slot(other, "endpart", parent=len(slots) - 1))
        else:
            slots.append(_Slot((x0, 0.0, x1, d), "end"))


def _add_strip_slots(
    rng: np.random.Generator,
    shape: dict[str, float],
    slots: list[_Slot],
    name: str,
    y0: float,
    y1: float,
    n_floors: int,
) -> None:
    """Rooms along one side of the hallway (`name` "front" or "back"), with the staircase."""
    a, b = shape["left"], shape["width"] - shape["right"]
    intervals = [(a, b)]
    if n_floors > 1 and (shape["stair_strip"] == 0.0) == (name == "front"):
        s0, s1 = shape["stair_x0"], shape["stair_x1"]
        slots.append(_Slot((s0, y0, s1, y1), "stairs", strip=name, type="staircase"))
        intervals = [(a, s0), (s1, b)]
    for ia, ib in intervals:
        for x0, x1 in _partition(rng, ia, ib):
            depth = y1 - y0
            if depth >= 4.6 and rng.random() < 0.3:
                # A back room (closet, bathroom) reached only through the front room.
                cut = rng.uniform(2.6, depth - 1.8)
                if name == "front":
                    front, back = (x0, y1 - cut, x1, y1), (x0, y0, x1, y1 - cut)
                else:
                    front, back = (x0, y0, x1, y0 + cut), (x0, y0 + cut, x1, y1)
                slots.append(_Slot(front, "strip", strip=name))
                slots.append(_Slot(back, "back", strip=name, parent=len(slots) - 1))
            else:
                slots.append(_Slot((x0, y0, x1, y1), "strip", strip=name))


def _add_balcony(rng: np.random.Generator, depth: float, slots: list[_Slot]) -> None:
    """A balcony outside the back wall of an outer room, opening into that room."""
    outer = [
        i
        for i, s in enumerate(slots)
        if s.role in ("strip", "back") and abs(s.rect[3] - depth) < 1e-9 and s.rect[2] - s.rect[0] >= 2.4
    ]
    if not outer:
        return
    host = outer[int(rng.integers(len(outer)))]
    hx0, _, hx1, _ = slots[host].rect
    bw = rng.uniform(2.4, hx1 - hx0)
    bx0 = rng.uniform(hx0, hx1 - bw)
    rect = (bx0, depth, bx0 + bw, depth + rng.uniform(1.4, 2.0))
    slots.append(_Slot(rect, "balcony", parent=host, type="balcony"))


def _choose(rng: np.random.Generator, weights: dict[str, float]) -> str:
    names = list(weights)
    p = np.array([weights[k] for k in names], dtype=np.float64)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


#: Weights of the room types given to the rooms left after the required ones (dict order is
#: draw order). The ground floor's bedroom weight depends on the floor count (see `_programme`).
_UPPER_BIG_POOL = {"bedroom": 3.0, "office": 1.0, "family room": 0.6, "gym": 0.3, "laundry room": 0.3}
_UPPER_SMALL_POOL = {"bathroom": 1.0, "closet": 1.5, "laundry room": 0.4}
_GROUND_SMALL_POOL = {"bathroom": 1.0, "closet": 1.3, "laundry room": 1.0, "entryway": 0.3}


def _programme(
    rng: np.random.Generator, slots: list[_Slot], free: list[int], floor: int, n_floors: int
) -> tuple[list[str], list[str], dict[str, float], dict[str, float]]:
    """What a floor must hold and what it may hold: (required big, required small, pools).

    On the ground floor it may also make one end room the garage.
    """
    if floor > 0:
        required = ["bedroom"] + (["bedroom"] if rng.random() < 0.7 else [])
        return required, ["bathroom"], _UPPER_BIG_POOL, _UPPER_SMALL_POOL
    ends = [i for i in free if slots[i].role == "end"]
    if ends and rng.random() < 0.4:
        slots[ends[int(rng.integers(len(ends)))]].type = "garage"
    required = ["living room", "kitchen"]
    if rng.random() < 0.7:
        required.append("dining room")
    if n_floors == 1:
        required += ["bedroom", "bedroom"]
    big_pool = {
        "family room": 1.0,
        "office": 1.0,
        "bedroom": 1.0 if n_floors == 1 else 0.4,
        "dining room": 0.4,
        "gym": 0.3,
        "entryway": 0.6,
    }
    small_required = ["bathroom"] if rng.random() < 0.85 else []
    return required, small_required, big_pool, _GROUND_SMALL_POOL


def _assign_types(rng: np.random.Generator, slots: list[_Slot], floor: int, n_floors: int) -> None:
    """Gives each untyped slot a room type: required ones first (largest rooms), then by size."""

    def area(i: int) -> float:
        r = slots[i].rect
        return (r[2] - r[0]) * (r[3] - r[1])

    def small(i: int) -> bool:
        r = slots[i].rect
        return area(i) < 6.5 or min(r[2] - r[0], r[3] - r[1]) < 2.2

    free = [i for i, s in enumerate(slots) if not s.type]
    required, small_required, big_pool, small_pool = _programme(rng, slots, free, floor, n_floors)
    free = [i for i in free if not slots[i].type]
    big = sorted((i for i in free if not small(i)), key=lambda i: -area(i))
    smalls = sorted((i for i in free if small(i)), key=area)
    for room_type in required:
        pool = big if big else smalls
        if pool:
            slots[pool.pop(0)].type = room_type
    for room_type in small_required:
        pool = smalls if smalls else big
        if pool:
            slots[pool.pop(-1 if pool is big else 0)].type = room_type
    for i in big:
        slots[i].type = _choose(rng, big_pool)
    for i in smalls:
        slots[i].type = _choose(rng, small_pool)


def _shared_wall(a: Rect, b: Rect) -> Wall | None:
    """(axis, coord, lo, hi) of the wall two touching rectangles share, or None."""
    eps = 1e-6
    for ca, cb in ((a[2], b[0]), (a[0], b[2])):
        lo, hi = max(a[1], b[1]), min(a[3], b[3])
        if abs(ca - cb) < eps and hi - lo > eps:
            return "x", ca, lo, hi
    for ca, cb in ((a[3], b[1]), (a[1], b[3])):
        lo, hi = max(a[0], b[0]), min(a[2], b[2])
        if abs(ca - cb) < eps and hi - lo > eps:
            return "y", ca, lo, hi
    return None


def _door_on(rng: np.random.Generator, wall: Wall, width: float) -> Wall | None:
    """A door gap of about `width` on a shared wall, clear of the corners."""
    axis, coord, lo, hi = wall
    usable = hi - lo
    if usable < 0.9:
        return None
    width = min(width, usable - 0.3)
    margin = min(0.5, (usable - width) / 2)
    c = lo + margin + width / 2 + rng.random() * max(usable - 2 * margin - width, 0.0)
    return axis, coord, c - width / 2, c + width / 2


def _floor_doors(rng: np.random.Generator, slots: list[_Slot]) -> list[tuple[int, int, Wall]]:
    """Doors of one floor: every room reachable, plus some shortcuts and open-plan openings."""
    doors: list[tuple[int, int, Wall]] = []
    linked: set[tuple[int, int]] = set()

    def add(i: int, j: int, width: float) -> None:
        key = (min(i, j), max(i, j))
        if key in linked:
            return
        wall = _shared_wall(slots[i].rect, slots[j].rect)
        if wall is None:
            return
        gap = _door_on(rng, wall, width)
        if gap is not None:
            doors.append((i, j, gap))
            linked.add(key)

    hall = 0
    for i, s in enumerate(slots):
        if s.role in ("strip", "end", "stairs"):
            add(hall, i, rng.uniform(0.85, 1.1) if s.role != "stairs" else rng.uniform(1.0, 1.4))
        elif s.role in ("back", "endpart", "balcony"):
            add(s.parent, i, rng.uniform(0.8, 1.0))
    for i in range(len(slots)):
        for j in range(i + 1, len(slots)):
            si, sj = slots[i], slots[j]
            if {"hall", "stairs", "balcony"} & {si.role, sj.role}:
                continue
            if _shared_wall(si.rect, sj.rect) is None:
                continue
            if si.type in _OPEN_PLAN and sj.type in _OPEN_PLAN and rng.random() < 0.6:
                add(i, j, rng.uniform(1.8, 3.0))
            elif rng.random() < 0.15:
                add(i, j, rng.uniform(0.8, 1.0))
    return doors
