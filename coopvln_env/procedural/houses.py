"""House layouts: floors, rooms, doors, stairs, objects, viewpoints and the navigation graph.

A house is laid out like most Matterport homes: a hallway runs across every floor, rooms line
both sides of it, large rooms may close its ends, and a staircase at the same place on every
floor joins the floors. Viewpoints stand on a jittered grid in each room, in every doorway and on
the stairs. Two viewpoints are joined when they are close and see each other (through a door if
they are in different rooms), which yields the real graph statistics (degree ~4, edges ~2 m).

Everything is built in a local frame (x along the hallway, y across it, metres); the house is then
rotated by a random heading and shifted, as real scans have arbitrary world frames.
"""

from __future__ import annotations

import hashlib
import itertools
import logging
import math
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from coopvln_env.procedural.catalog import DISTRACTOR_OBJECTS, OBJECT_SPECS, ROOM_OBJECTS
from coopvln_env.procedural.config import ProceduralConfig
from coopvln_env.procedural.raster import FloorRaster

logger = logging.getLogger(__name__)

# Viewpoint kinds.
KIND_ROOM = 0
KIND_DOOR = 1
KIND_FOOT = 2  # bottom of a flight of stairs
KIND_LANDING = 3  # top of a flight of stairs
KIND_FLIGHT = 4  # on the stairs between two floors

#: Clearance between a room-grid viewpoint and the walls.
ROOM_MARGIN = 0.6
#: Longest line of sight tested for edges.
MAX_EDGE_M = 9.0
#: Longest line of sight recorded in `visible`.
MAX_VISIBLE_M = 15.0
_BASE62 = "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"


@dataclass(frozen=True)
class Room:
    """An axis-aligned room of one floor (local frame)."""

    index: int
    floor: int
    type: str
    rect: tuple[float, float, float, float]  # x0, y0, x1, y1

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


@dataclass(frozen=True)
class Flight:
    """Stairs from `start` on floor `lower_floor` up to `end` on the floor above (local xy)."""

    index: int
    lower_floor: int
    start: tuple[float, float]
    end: tuple[float, float]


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


# --------------------------------------------------------------------------------------------
# Floor plan
# --------------------------------------------------------------------------------------------


@dataclass
class _Slot:
    rect: tuple[float, float, float, float]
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
        ws = rng.uniform(2.4, 3.0)
        a, b = left, width - right
        x0 = rng.uniform(a, b - ws)
        if 0 < x0 - a < 2.4:
            x0 = a
        if 0 < b - (x0 + ws) < 2.4:
            x0 = b - ws
            if 0 < x0 - a < 2.4:
                x0 = a
        shape["stair_x0"], shape["stair_x1"] = x0, x0 + ws
    return shape


def _floor_slots(rng: np.random.Generator, shape: dict[str, float], floor: int, n_floors: int) -> list[_Slot]:
    """Room rectangles of one floor, before room types are chosen."""
    w, d, hw, yc = shape["width"], shape["depth"], shape["hall"], shape["yc"]
    left, right = shape["left"], shape["right"]
    slots = [_Slot((left, yc, w - right, yc + hw), "hall", type="hallway")]
    for x0, x1 in ((0.0, left), (w - right, w)):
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
    strips = {"front": (0.0, yc), "back": (yc + hw, d)}
    for name, (y0, y1) in strips.items():
        a, b = left, w - right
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
    if floor >= 1 and rng.random() < 0.4:
        outer = [
            i
            for i, s in enumerate(slots)
            if s.role in ("strip", "back") and abs(s.rect[3] - d) < 1e-9 and s.rect[2] - s.rect[0] >= 2.4
        ]
        if outer:
            host = outer[int(rng.integers(len(outer)))]
            hx0, _, hx1, _ = slots[host].rect
            bw = rng.uniform(2.4, hx1 - hx0)
            bx0 = rng.uniform(hx0, hx1 - bw)
            slots.append(
                _Slot((bx0, d, bx0 + bw, d + rng.uniform(1.4, 2.0)), "balcony", parent=host, type="balcony")
            )
    return slots


def _choose(rng: np.random.Generator, weights: dict[str, float]) -> str:
    names = list(weights)
    p = np.array([weights[k] for k in names], dtype=np.float64)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _assign_types(rng: np.random.Generator, slots: list[_Slot], floor: int, n_floors: int) -> None:
    """Gives each untyped slot a room type: required ones first (largest rooms), then by size."""
    free = [i for i, s in enumerate(slots) if not s.type]

    def area(i: int) -> float:
        r = slots[i].rect
        return (r[2] - r[0]) * (r[3] - r[1])

    def small(i: int) -> bool:
        r = slots[i].rect
        return area(i) < 6.5 or min(r[2] - r[0], r[3] - r[1]) < 2.2

    required: list[str] = []
    if floor == 0:
        ends = [i for i in free if slots[i].role == "end"]
        if ends and rng.random() < 0.4:
            slots[ends[int(rng.integers(len(ends)))]].type = "garage"
        required += ["living room", "kitchen"]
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
        small_pool = {"bathroom": 1.0, "closet": 1.3, "laundry room": 1.0, "entryway": 0.3}
        small_required = ["bathroom"] if rng.random() < 0.85 else []
    else:
        required += ["bedroom"] + (["bedroom"] if rng.random() < 0.7 else [])
        big_pool = {"bedroom": 3.0, "office": 1.0, "family room": 0.6, "gym": 0.3, "laundry room": 0.3}
        small_pool = {"bathroom": 1.0, "closet": 1.5, "laundry room": 0.4}
        small_required = ["bathroom"]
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


def _shared_wall(a: tuple[float, float, float, float], b: tuple[float, float, float, float]):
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


def _door_on(rng: np.random.Generator, wall, width: float) -> tuple[str, float, float, float] | None:
    """A door gap of about `width` on a shared wall, clear of the corners."""
    axis, coord, lo, hi = wall
    usable = hi - lo
    if usable < 0.9:
        return None
    width = min(width, usable - 0.3)
    margin = min(0.5, (usable - width) / 2)
    c = lo + margin + width / 2 + rng.random() * max(usable - 2 * margin - width, 0.0)
    return axis, coord, c - width / 2, c + width / 2


_OPEN_PLAN = {"living room", "dining room", "kitchen", "family room", "entryway"}


def _floor_doors(
    rng: np.random.Generator, slots: list[_Slot]
) -> list[tuple[int, int, tuple[str, float, float, float]]]:
    """Doors of one floor: every room reachable, plus some shortcuts and open-plan openings."""
    doors: list[tuple[int, int, tuple[str, float, float, float]]] = []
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
            if (
                "hall" in (si.role, sj.role)
                or "stairs" in (si.role, sj.role)
                or "balcony" in (si.role, sj.role)
            ):
                continue
            if _shared_wall(si.rect, sj.rect) is None:
                continue
            if si.type in _OPEN_PLAN and sj.type in _OPEN_PLAN and rng.random() < 0.6:
                add(i, j, rng.uniform(1.8, 3.0))
            elif rng.random() < 0.15:
                add(i, j, rng.uniform(0.8, 1.0))
    return doors


# --------------------------------------------------------------------------------------------
# Viewpoints, objects, edges
# --------------------------------------------------------------------------------------------


def _room_grid(
    rng: np.random.Generator, rect: tuple[float, float, float, float], spacing: float
) -> np.ndarray:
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


def _place_objects(
    rng: np.random.Generator,
    cfg: ProceduralConfig,
    rooms: list[Room],
    doors: list[Door],
    xy: np.ndarray,
    vp_room: np.ndarray,
) -> list[PlacedObject]:
    """Typical objects of each room type plus Poisson distractors, clear of viewpoints and doors."""
    objects: list[PlacedObject] = []
    door_centres: dict[int, list[tuple[float, float]]] = {}
    for d in doors:
        for room_index in d.rooms:
            door_centres.setdefault(room_index, []).append(d.center)
    for room in rooms:
        wanted: list[tuple[str, bool]] = []
        for name, p in ROOM_OBJECTS[room.type]:
            if rng.random() < p:
                wanted.append((name, False))
        for _ in range(int(rng.poisson(cfg.distractor_objects))):
            name = DISTRACTOR_OBJECTS[int(rng.integers(len(DISTRACTOR_OBJECTS)))]
            if all(name != w for w, _ in wanted):
                wanted.append((name, True))
        x0, y0, x1, y1 = room.rect
        here = xy[vp_room == room.index]
        placed_here: list[tuple[float, float, float]] = []
        for name, distractor in wanted:
            spec = OBJECT_SPECS[name]
            r = spec.radius
            if 2 * r + 0.3 > min(x1 - x0, y1 - y0) and spec.placement != "mounted":
                continue
            for attempt in range(12):
                if spec.placement == "center" and attempt < 6:
                    px = rng.uniform(x0 + 0.4 * (x1 - x0), x1 - 0.4 * (x1 - x0))
                    py = rng.uniform(y0 + 0.4 * (y1 - y0), y1 - 0.4 * (y1 - y0))
                else:
                    off = 0.16 if spec.placement == "mounted" else r + 0.05
                    along = min(r + 0.1, 0.45 * min(x1 - x0, y1 - y0))
                    side = int(rng.integers(4))
                    if side < 2:
                        px = rng.uniform(x0 + along, x1 - along)
                        py = y0 + off if side == 0 else y1 - off
                    else:
                        py = rng.uniform(y0 + along, y1 - along)
                        px = x0 + off if side == 2 else x1 - off
                ok = True
                if spec.placement != "mounted" and name != "rug" and len(here):
                    ok = bool(np.min(np.hypot(here[:, 0] - px, here[:, 1] - py)) > r + 0.35)
                for cx, cy in door_centres.get(room.index, []):
                    ok = ok and math.hypot(cx - px, cy - py) > r + 0.7
                if spec.placement != "mounted" and name != "rug":
                    ok = ok and all(math.hypot(qx - px, qy - py) > r + qr for qx, qy, qr in placed_here)
                if ok:
                    if spec.placement != "mounted" and name != "rug":
                        placed_here.append((px, py, r))
                    objects.append(
                        PlacedObject(
                            len(objects), name, room.index, room.floor, float(px), float(py), distractor
                        )
                    )
                    break
    return objects


def _floor_edges(
    rng: np.random.Generator,
    cfg: ProceduralConfig,
    raster: FloorRaster,
    xy: np.ndarray,
) -> tuple[list[tuple[int, int]], np.ndarray]:
    """Edges among the viewpoints of one floor (local indices) and their line-of-sight matrix.

    Every pair within `edge_radius` that sees each other is a candidate; the minimum spanning
    tree of the candidates is always kept (so each floor is connected), short candidates almost
    always, diagonals and long sight lines sometimes.
    """
    m = len(xy)
    dist = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    iu, ju = np.triu_indices(m, 1)
    near = dist[iu, ju] <= MAX_VISIBLE_M
    iu, ju = iu[near], ju[near]
    los = np.zeros((m, m), dtype=bool)
    if len(iu):
        clear = raster.line_of_sight(xy[iu], xy[ju])
        los[iu[clear], ju[clear]] = True
        los |= los.T
    cand = los & (dist <= cfg.edge_radius)
    # Zero-length edges would vanish from a sparse matrix; the tiny floor keeps them.
    weights = np.where(cand, np.maximum(dist, 1e-6), 0.0)
    forced = set()
    n_comp, labels = connected_components(coo_matrix(weights), directed=False)
    if n_comp > 1:
        # Join the pieces by their shortest sight lines (then by nearest pairs, as a last resort).
        for attempt, usable in enumerate((los & (dist <= MAX_EDGE_M), np.ones_like(los))):
            if attempt == 1:
                logger.debug("a floor needed an edge without line of sight to stay connected")
            pairs = np.argwhere(np.triu(usable, 1) & (labels[:, None] != labels[None, :]))
            order = np.argsort(dist[pairs[:, 0], pairs[:, 1]], kind="stable")
            for i, j in pairs[order]:
                if labels[i] != labels[j]:
                    forced.add((int(i), int(j)))
                    weights[i, j] = weights[j, i] = max(dist[i, j], 1e-6)
                    labels[labels == labels[j]] = labels[i]
            if len(np.unique(labels)) == 1:
                break
    mst = minimum_spanning_tree(coo_matrix(np.triu(weights))).tocoo()
    edges = {(min(int(i), int(j)), max(int(i), int(j))) for i, j in zip(mst.row, mst.col)} | forced
    protected = set(edges)
    ci, cj = np.nonzero(np.triu(cand, 1))
    keep_short = rng.random(len(ci)) < 0.92
    keep_diag = rng.random(len(ci)) < cfg.diagonal_edge_prob
    short = dist[ci, cj] <= 1.2 * cfg.viewpoint_spacing
    for k in np.nonzero(np.where(short, keep_short, keep_diag))[0]:
        edges.add((int(ci[k]), int(cj[k])))
    li, lj = np.nonzero(np.triu(los & (dist > cfg.edge_radius) & (dist <= MAX_EDGE_M), 1))
    for k in np.nonzero(rng.random(len(li)) < cfg.long_edge_prob)[0]:
        edges.add((int(li[k]), int(lj[k])))
    # Degree cap: drop the longest unprotected edges of the busiest viewpoints.
    ordered = sorted(edges, key=lambda e: (dist[e], e))
    degree = np.zeros(m, dtype=np.int64)
    for i, j in ordered:
        degree[i] += 1
        degree[j] += 1
    for e in reversed(ordered):
        i, j = e
        if (degree[i] > cfg.max_degree or degree[j] > cfg.max_degree) and e not in protected:
            edges.discard(e)
            degree[i] -= 1
            degree[j] -= 1
    return sorted(edges), los


def generate_house(cfg: ProceduralConfig, group: str, index: int) -> House:
    """Generates one house from its own random stream (seed, group, index).

    Args:
        cfg: World config.
        group: "train" or "unseen": houses of the two groups come from different streams, so
            unseen houses never repeat a train house.
        index: House number within its group.

    Returns:
        The house with its connected navigation graph.
    """
    group_code = {"train": 0, "unseen": 1}[group]
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, group_code, index, 0]))
    scan = scan_id(cfg.seed, group, index)
    n_floors = int(rng.integers(cfg.min_floors, cfg.max_floors + 1))
    shape = _house_shape(rng, n_floors)

    rooms: list[Room] = []
    doors: list[Door] = []
    stair_room: dict[int, int] = {}
    for floor in range(n_floors):
        slots = _floor_slots(rng, shape, floor, n_floors)
        _assign_types(rng, slots, floor, n_floors)
        base = len(rooms)
        for k, s in enumerate(slots):
            rooms.append(Room(base + k, floor, s.type, s.rect))
            if s.role == "stairs":
                stair_room[floor] = base + k
        for i, j, (axis, coord, lo, hi) in _floor_doors(rng, slots):
            doors.append(Door(len(doors), floor, (base + i, base + j), axis, coord, lo, hi))
    rasters = []
    for floor in range(n_floors):
        rects = [(r.index, r.rect) for r in rooms if r.floor == floor]
        gaps = [(d.axis, d.coord, d.lo, d.hi) for d in doors if d.floor == floor]
        rasters.append(FloorRaster(rects, gaps))

    xy: list[tuple[float, float]] = []
    level: list[float] = []
    kind: list[int] = []
    vp_room: list[int] = []
    vp_door: list[int] = []
    vp_flight: list[int] = []

    def add_vp(p, lev: float, k: int, room: int, door: int = -1, flight: int = -1) -> int:
        xy.append((float(p[0]), float(p[1])))
        level.append(lev)
        kind.append(k)
        vp_room.append(room)
        vp_door.append(door)
        vp_flight.append(flight)
        return len(xy) - 1

    # Stairs: from the hallway side of the stair room up to its far side, one floor higher.
    flights: list[Flight] = []
    foot_vp: dict[int, int] = {}
    landing_vp: dict[int, int] = {}
    for floor, r in stair_room.items():
        x0, y0, x1, y1 = rooms[r].rect
        xc = 0.5 * (x0 + x1)
        near_hall = shape["stair_strip"] == 0.0  # front strip: the hallway is at y1
        y_near, y_far = (y1 - 0.6, y0 + 0.6) if near_hall else (y0 + 0.6, y1 - 0.6)
        if floor < n_floors - 1:
            foot_vp[floor] = add_vp((xc - 0.3, y_near), floor, KIND_FOOT, r)
        if floor > 0:
            landing_vp[floor] = add_vp((xc + 0.3, y_far), floor, KIND_LANDING, r)
    for floor in range(n_floors - 1):
        a, b = np.array(xy[foot_vp[floor]]), np.array(xy[landing_vp[floor + 1]])
        flights.append(Flight(floor, floor, (float(a[0]), float(a[1])), (float(b[0]), float(b[1]))))
    for room in rooms:
        if room.type == "staircase":
            continue
        for p in _room_grid(rng, room.rect, cfg.viewpoint_spacing):
            add_vp(p, room.floor, KIND_ROOM, room.index)
    for d in doors:
        add_vp(d.center, d.floor, KIND_DOOR, d.rooms[0], door=d.index)
    chains = []
    for fl in flights:
        a, b = np.array(fl.start), np.array(fl.end)
        chain = [foot_vp[fl.lower_floor]]
        for frac in (1.0 / 3.0, 2.0 / 3.0):
            chain.append(
                add_vp(
                    a + frac * (b - a),
                    fl.lower_floor + frac,
                    KIND_FLIGHT,
                    stair_room[fl.lower_floor],
                    flight=fl.index,
                )
            )
        chain.append(landing_vp[fl.lower_floor + 1])
        chains.append(chain)

    xy_arr = np.array(xy, dtype=np.float64)
    level_arr = np.array(level, dtype=np.float64)
    kind_arr = np.array(kind, dtype=np.int8)
    room_arr = np.array(vp_room, dtype=np.int32)
    n = len(xy_arr)
    objects = _place_objects(rng, cfg, rooms, doors, xy_arr, room_arr)

    edges: set[tuple[int, int]] = set()
    visible = np.zeros((n, n), dtype=bool)
    for floor in range(n_floors):
        members = np.nonzero((kind_arr != KIND_FLIGHT) & (np.rint(level_arr) == floor))[0]
        floor_edges, los = _floor_edges(rng, cfg, rasters[floor], xy_arr[members])
        edges |= {(int(members[i]), int(members[j])) for i, j in floor_edges}
        visible[np.ix_(members, members)] = los
    for chain in chains:
        edges |= {(min(a, b), max(a, b)) for a, b in itertools.pairwise(chain)}
    edge_arr = np.array(sorted(edges), dtype=np.int64).reshape(-1, 2)
    visible[edge_arr[:, 0], edge_arr[:, 1]] = True
    visible[edge_arr[:, 1], edge_arr[:, 0]] = True
    np.fill_diagonal(visible, False)

    # Exclude a few room viewpoints, as the real scans do, never cutting the graph apart.
    graph = nx.Graph()
    graph.add_nodes_from(range(n))
    graph.add_edges_from(edge_arr.tolist())
    included = np.ones(n, dtype=bool)
    for _ in range(int(rng.binomial(n, cfg.excluded_fraction))):
        cut = nx.articulation_points(graph)
        blocked = set(cut)
        options = [
            v
            for v in sorted(graph.nodes)
            if kind_arr[v] == KIND_ROOM and v not in blocked and graph.degree(v) > 0
        ]
        if len(options) <= 2:
            break
        v = options[int(rng.integers(len(options)))]
        graph.remove_node(v)
        included[v] = False

    height = np.clip(rng.normal(cfg.camera_height, 0.04, n), 0.66, 1.60)
    house = House(
        scan=scan,
        n_floors=n_floors,
        floor_height=cfg.floor_height,
        rotation=float(rng.uniform(0.0, 2.0 * math.pi)),
        offset=rng.uniform(-8.0, 8.0, 2),
        rooms=rooms,
        doors=doors,
        objects=objects,
        flights=flights,
        rasters=rasters,
        local_xy=xy_arr,
        level=level_arr,
        height=height,
        kind=kind_arr,
        room=room_arr,
        door=np.array(vp_door, dtype=np.int32),
        flight=np.array(vp_flight, dtype=np.int32),
        edges=edge_arr,
        included=included,
        visible=visible,
        viewpoint_ids=[viewpoint_id(scan, i) for i in range(n)],
        stair_room=stair_room,
    )
    return house
