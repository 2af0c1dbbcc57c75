"""Per-view features of procedural viewpoints: what a camera would see in each of the 36 views.

Each view (Matterport order: ix = 12*l + k, heading k*30 deg clockwise from +y, elevation
(l-1)*30 deg) gets a D-dim vector built from the house geometry, in the spirit of what a CNN
would pick up from a real image:

* which room types fill the view (rays cast through the floor plan, through open doors),
* which objects are in view (weighted by proximity and by how much of the object the view's
  elevation band covers),
* how far the wall is and how much free space lies ahead,
* whether a navigable viewpoint, a door or stairs lie in that direction, and the height change,
* distractor dims (a random "wall colour" per room, seen like the room types) and Gaussian
  noise, so that the features are not a clean lookup table.

Instructions name only rooms and objects that these features show along the path, so a learned
agent can ground them. The layout is `catalog.feature_layout(D)`.
"""

from __future__ import annotations

import math

import numpy as np

from coopvln_env.graph.geometry import HALF_HFOV_RAD, NUM_ELEVATIONS, NUM_HEADINGS, NUM_VIEWS
from coopvln_env.procedural.catalog import (
    DIM,
    INFORMATIVE_DIMS,
    N_ROOM_TYPES,
    OBJECT_DIMS,
    OBJECT_SPECS,
    OBJECT_TYPES,
    ROOM_DIMS,
    ROOM_TYPES,
    VISIBLE_THRESHOLD,
)
from coopvln_env.procedural.houses import House
from coopvln_env.procedural.raster import STEP, FloorRaster
from coopvln_env.procedural.viewpoints import KIND_DOOR

N_ROWS = NUM_ELEVATIONS  # elevation rows of views: down, horizon, up
VIEW_STEP_DEG = 360.0 / NUM_HEADINGS  # exactly 30.0; math.degrees(VIEW_STEP_RAD) is 29.999999999999996
HALF_HFOV_DEG = math.degrees(HALF_HFOV_RAD)  # 40.0 exactly
#: A view shows a direction fully up to this many degrees inside its half field of view's edge.
FADE_DEG = 25.0
N_RAYS = 72  # every 5 deg
RAY_SAMPLES = 120  # 12 m at STEP = 0.1
#: Distances along a ray that each elevation row sees: the down view sees the floor close by,
#: the horizon view sees far, the up view sees the ceiling close by.
ROW_RANGES = ((0.2, 3.0), (1.0, 12.0), (0.2, 2.5))
ROW_ELEVATIONS = tuple((row - 1) * VIEW_STEP_DEG for row in range(N_ROWS))  # -30, 0, 30
MAX_OBJECT_M = 10.0
VIEW_HEADINGS_DEG = np.arange(NUM_HEADINGS) * VIEW_STEP_DEG


def wrap_deg(a: np.ndarray | float) -> np.ndarray | float:
    """Wraps degrees to [-180, 180), the unit and range the procedural houses are built in.

    Not `graph.geometry.wrap_angle`: that works in radians on (-pi, pi], and the round trip
    through radians moves near-U-turns across +-180 deg, which flips the side ("left"/"right")
    that some written instructions give, so the generated world would change.
    """
    return (a + 180.0) % 360.0 - 180.0


def heading_weight(delta_deg: np.ndarray, extra_deg: np.ndarray | float = 0.0) -> np.ndarray:
    """How much of a direction `delta` deg off a view's centre the view shows: 1 within 15 deg
    (plus the target's half-width), falling to 0 at 40 deg, the horizontal half field of view."""
    return np.clip((HALF_HFOV_DEG + extra_deg - np.abs(wrap_deg(delta_deg))) / FADE_DEG, 0.0, 1.0)


def row_weights(lo_deg: np.ndarray, hi_deg: np.ndarray) -> np.ndarray:
    """(..., 3) share of a target spanning elevations [lo, hi] that each row's 60 deg band shows.

    A row that shows 15 deg of the target (or all of a smaller one) shows it fully."""
    lo, hi = np.minimum(lo_deg, hi_deg)[..., None], np.maximum(lo_deg, hi_deg)[..., None]
    centre = np.array(ROW_ELEVATIONS)
    overlap = np.clip(np.minimum(hi, centre + 30.0) - np.maximum(lo, centre - 30.0), 0.0, None)
    return np.minimum(1.0, overlap / np.maximum(np.minimum(hi - lo, 15.0), 1e-3))


def proximity(d: np.ndarray) -> np.ndarray:
    """1 within a metre, then decaying: near things dominate a view, as in images."""
    return np.exp(-np.maximum(d - 1.0, 0.0) / 4.0)


def _to_views(per_row_heading: np.ndarray) -> np.ndarray:
    """(..., 3, 12) row-major rows x headings -> (..., 36) in viewIndex order (12*l + k)."""
    return per_row_heading.reshape(*per_row_heading.shape[:-2], NUM_VIEWS)


def _target_views(
    house: House,
    raster: FloorRaster,
    vps: np.ndarray,
    t_xy: np.ndarray,
    t_zlo: np.ndarray,
    t_zhi: np.ndarray,
    radius: np.ndarray,
    stop_short: np.ndarray,
) -> np.ndarray:
    """(V, T, 36) weight of each target in each view of each viewpoint (0 where unseen)."""
    V, T = len(vps), len(t_xy)
    if V == 0 or T == 0:
        return np.zeros((V, T, NUM_VIEWS))
    origin = house.local_xy[vps]
    delta = t_xy[None, :, :] - origin[:, None, :]
    d = np.hypot(delta[..., 0], delta[..., 1])
    heading = np.degrees(np.arctan2(delta[..., 0], delta[..., 1]) + house.rotation)
    extra = np.degrees(np.arctan2(radius[None, :], np.maximum(d, 0.3)))
    w_h = heading_weight(heading[..., None] - VIEW_HEADINGS_DEG, extra[..., None])  # (V, T, 12)
    cam_z = (house.level[vps] * house.floor_height + house.height[vps])[:, None]
    dd = np.maximum(d, 0.3)
    lo = np.degrees(np.arctan2(t_zlo[None, :] - cam_z, dd))
    hi = np.degrees(np.arctan2(t_zhi[None, :] - cam_z, dd))
    w_e = row_weights(lo, hi)  # (V, T, 3)
    seen = (d <= MAX_OBJECT_M) & (d >= 0.25)
    if seen.any():
        vi, ti = np.nonzero(seen)
        clear = raster.line_of_sight(origin[vi], t_xy[ti], stop_short[ti])
        seen[vi[~clear], ti[~clear]] = False
    w = w_e[..., :, None] * w_h[..., None, :] * (proximity(d) * seen)[..., None, None]
    return _to_views(w)


def compute_house_features(
    house: House, feature_dim: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free features of every viewpoint of a house.

    Args:
        house: The generated house (`houses.House`).
        feature_dim: D; dims past `INFORMATIVE_DIMS` are distractors.
        rng: Stream for the distractor room colours.

    Returns:
        features: (n, 36, D) float32, noise-free (the writer adds the noise).
        object_weight: (n, n_objects) float32, the largest weight of each object instance over
            the 36 views of each viewpoint (0: not visible), for choosing landmarks.
    """
    out = np.zeros((house.n, NUM_VIEWS, feature_dim), dtype=np.float64)
    object_weight = np.zeros((house.n, len(house.objects)), dtype=np.float64)
    rays = _RoomRays(house, feature_dim, rng)
    raster_floor = house.raster_floor
    for floor in range(house.n_floors):
        vps = np.nonzero(raster_floor == floor)[0]
        if len(vps) == 0:
            continue
        raster = house.rasters[floor]
        rays.write(out, vps, raster)
        _write_objects(out, object_weight, house, raster, floor, vps)
        _write_doors(out, house, raster, floor, vps)
        _write_stairs(out, house, raster, floor, vps)
    _write_navigable(out, house)
    return out.astype(np.float32), object_weight.astype(np.float32)


class _RoomRays:
    """Rays cast around each viewpoint: the room-type, distractor, wall and free-space dims."""

    def __init__(self, house: House, feature_dim: int, rng: np.random.Generator) -> None:
        n_rooms = len(house.rooms)
        self.house = house
        self.room_onehot = np.zeros((n_rooms, N_ROOM_TYPES))
        self.room_onehot[np.arange(n_rooms), [ROOM_TYPES.index(r.type) for r in house.rooms]] = 1.0
        self.colours = rng.normal(0.0, 0.5, (n_rooms, feature_dim - INFORMATIVE_DIMS))
        ray_heading = np.arange(N_RAYS) * (360.0 / N_RAYS)
        self.kernel = heading_weight(VIEW_HEADINGS_DEG[:, None] - ray_heading[None, :])  # (12, J)
        local = np.radians(ray_heading) - house.rotation
        self.directions = np.column_stack([np.sin(local), np.cos(local)])
        self.t = (np.arange(RAY_SAMPLES) + 1) * STEP

    def write(self, out: np.ndarray, vps: np.ndarray, raster: FloorRaster) -> None:
        """Fills the ray-cast dims of the viewpoints `vps` of one floor."""
        V, n_rooms = len(vps), len(self.house.rooms)
        seen, first = raster.cast(self.house.local_xy[vps], self.directions, RAY_SAMPLES)
        hist = np.zeros((V, N_ROWS, NUM_HEADINGS, n_rooms))
        base = (np.arange(V)[:, None, None] * N_RAYS + np.arange(N_RAYS)[None, :, None]) * n_rooms + seen
        for row, (rmin, rmax) in enumerate(ROW_RANGES):
            mask = (self.t >= rmin) & (self.t <= rmax)
            counts = np.bincount(base[:, :, mask].ravel(), minlength=V * N_RAYS * n_rooms).reshape(
                V, N_RAYS, n_rooms
            )
            hist[:, row] = np.einsum("kj,vjr->vkr", self.kernel, counts)
        hist /= np.maximum(hist.sum(axis=-1, keepdims=True), 1e-9)
        share = hist.reshape(V, NUM_VIEWS, n_rooms)
        out[vps, :, ROOM_DIMS] = share @ self.room_onehot
        out[vps, :, INFORMATIVE_DIMS:] = share @ self.colours

        wall = np.minimum(np.where(first >= RAY_SAMPLES, RAY_SAMPLES, first + 1) * STEP, 12.0)  # (V, J)
        centre = wall[:, :: N_RAYS // NUM_HEADINGS]  # rays at the 12 view headings
        free = (self.kernel @ (wall > 3.0).T.astype(np.float64)).T / self.kernel.sum(axis=1)  # (V, 12)
        out[vps, :, DIM["wall_distance"]] = np.tile(np.minimum(centre, 10.0) / 10.0, N_ROWS)
        out[vps, :, DIM["free_space"]] = np.tile(free, N_ROWS)


def _write_objects(
    out: np.ndarray, object_weight: np.ndarray, house: House, raster: FloorRaster, floor: int, vps: np.ndarray
) -> None:
    """Object dims (the nearest-looking instance of each type wins) and per-instance weights."""
    objs = [o for o in house.objects if o.floor == floor]
    if not objs:
        return
    specs = [OBJECT_SPECS[o.type] for o in objs]
    floor_z = floor * house.floor_height
    w = _target_views(
        house,
        raster,
        vps,
        np.array([(o.x, o.y) for o in objs]),
        np.array([floor_z + s.z0 for s in specs]),
        np.array([floor_z + s.z1 for s in specs]),
        np.array([s.radius for s in specs]),
        np.array([0.3 if s.placement == "mounted" else s.radius for s in specs]),
    )
    for k, o in enumerate(objs):
        dim = OBJECT_DIMS.start + OBJECT_TYPES.index(o.type)
        out[vps, :, dim] = np.maximum(out[vps, :, dim], w[:, k])
        object_weight[vps, o.index] = w[:, k].max(axis=1)


def _write_doors(out: np.ndarray, house: House, raster: FloorRaster, floor: int, vps: np.ndarray) -> None:
    """Door dim: doorways in view, and the frame around a viewpoint standing in one."""
    doors = [d for d in house.doors if d.floor == floor]
    if not doors:
        return
    floor_z = floor * house.floor_height
    w = _target_views(
        house,
        raster,
        vps,
        np.array([d.center for d in doors]),
        np.full(len(doors), floor_z),
        np.full(len(doors), floor_z + 2.0),
        np.array([0.5 * (d.hi - d.lo) for d in doors]),
        np.zeros(len(doors)),
    )
    out[vps, :, DIM["door"]] = w.max(axis=1)
    own = vps[np.nonzero(house.kind[vps] == KIND_DOOR)[0]]
    # Standing in a doorway: its frame fills the horizon and up views around you.
    out[own, NUM_HEADINGS:, DIM["door"]] = np.maximum(out[own, NUM_HEADINGS:, DIM["door"]], 0.5)


def _write_stairs(out: np.ndarray, house: House, raster: FloorRaster, floor: int, vps: np.ndarray) -> None:
    """Stairs dim: eight points along every flight that starts or ends on this floor."""
    points, zs = [], []
    for fl in house.flights:
        if floor not in (fl.lower_floor, fl.lower_floor + 1):
            continue
        a, b = np.array(fl.start), np.array(fl.end)
        for frac in np.linspace(0.0, 1.0, 8):
            points.append(a + frac * (b - a))
            zs.append((fl.lower_floor + frac) * house.floor_height)
    if not points:
        return
    zs_arr = np.array(zs)
    w = _target_views(
        house,
        raster,
        vps,
        np.array(points),
        zs_arr,
        zs_arr + 0.4,
        np.full(len(points), 0.5),
        np.full(len(points), 0.3),
    )
    out[vps, :, DIM["stairs"]] = w.max(axis=1)


def _write_navigable(out: np.ndarray, house: House) -> None:
    """Navigable, proximity and height-change dims from the edges the loader keeps (included)."""
    n = house.n
    adj = house.unobstructed() & house.included[None, :] & house.included[:, None]
    src, dst = np.nonzero(adj)
    if not len(src):
        return
    positions = house.positions
    disp = positions[dst] - positions[src]
    horiz = np.hypot(disp[:, 0], disp[:, 1])
    dist = np.linalg.norm(disp, axis=1)
    phi = np.degrees(np.arctan2(disp[:, 0], disp[:, 1]))
    eps = np.degrees(np.arctan2(disp[:, 2], horiz))
    w_h = heading_weight(phi[:, None] - VIEW_HEADINGS_DEG[None, :])  # (E, 12)
    row = np.argmin(np.abs(eps[:, None] - np.array(ROW_ELEVATIONS)[None, :]), axis=1)
    row_factor = np.where(np.arange(N_ROWS)[None, :] == row[:, None], 1.0, 0.35)  # (E, 3)
    nav = (row_factor[:, :, None] * w_h[:, None, :]).reshape(-1, NUM_VIEWS)
    nav_near = nav * np.exp(-dist / 4.0)[:, None]
    nav_out = np.zeros((n, NUM_VIEWS))
    near_out = np.zeros((n, NUM_VIEWS))
    np.maximum.at(nav_out, src, nav)
    np.maximum.at(near_out, src, nav_near)
    out[:, :, DIM["navigable"]] = nav_out
    out[:, :, DIM["navigable_proximity"]] = near_out
    rise = np.zeros((n, NUM_HEADINGS))
    total = np.zeros((n, NUM_HEADINGS))
    np.add.at(rise, src, w_h * np.clip(disp[:, 2] / 1.5, -1.0, 1.0)[:, None])
    np.add.at(total, src, w_h)
    out[:, :, DIM["height_change"]] = np.tile(rise / np.maximum(total, 1.0), N_ROWS)


def visible_room_types(features: np.ndarray) -> np.ndarray:
    """(n, n_room_types) bool: room types that some view of each viewpoint shows (clean features)."""
    return features[:, :, ROOM_DIMS].max(axis=1) >= VISIBLE_THRESHOLD


def add_noise(features: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Adds N(0, sigma) to every dim, in float32 (the written features)."""
    if sigma <= 0:
        return features.astype(np.float32, copy=True)
    noise = rng.standard_normal(features.shape, dtype=np.float32) * np.float32(sigma)
    return (features + noise).astype(np.float32)


__all__ = [
    "add_noise",
    "compute_house_features",
    "visible_room_types",
    "wrap_deg",
]
