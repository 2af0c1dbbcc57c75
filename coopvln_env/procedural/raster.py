"""Floor plans as occupancy rasters: line of sight and ray casting, vectorised.

Walls are thick lines of blocked cells with gaps at the doors. Sampling a segment every
`STEP` metres against cells of `CELL` metres with walls `WALL_CELLS` cells thick cannot skip a
wall, and it is fast in numpy, which a geometric ray/rectangle test with door gaps is not.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

CELL = 0.1
STEP = 0.1
#: Half-thickness of a wall in metres: cells whose centre is this close to a wall line block.
WALL_HALF = 0.1
#: Half-depth of a door gap across its wall, a little more than a wall, so the gap is clean.
DOOR_HALF = 0.15


class FloorRaster:
    """Blocked cells and room ids of one floor, in the house's local (unrotated) frame.

    Attributes:
        origin: (x, y) of the corner of cell (0, 0).
        blocked: (H, W) bool, walls and outside.
        room: (H, W) int32, room index of each cell or -1 outside any room.
    """

    def __init__(
        self,
        rects: Sequence[tuple[int, tuple[float, float, float, float]]],
        doors: Sequence[tuple[str, float, float, float]],
    ) -> None:
        """Rasterises rooms and doors.

        Args:
            rects: (room index, (x0, y0, x1, y1)) of every room on the floor.
            doors: (axis, coord, lo, hi) of every door: axis "x" is a wall at x = coord spanning
                y in [lo, hi]; axis "y" is a wall at y = coord spanning x in [lo, hi].
        """
        xs = [c for _, r in rects for c in (r[0], r[2])]
        ys = [c for _, r in rects for c in (r[1], r[3])]
        self.origin = np.array([min(xs) - 0.5, min(ys) - 0.5])
        width = int(np.ceil((max(xs) - min(xs) + 1.0) / CELL)) + 1
        height = int(np.ceil((max(ys) - min(ys) + 1.0) / CELL)) + 1
        cx = self.origin[0] + (np.arange(width) + 0.5) * CELL
        cy = self.origin[1] + (np.arange(height) + 0.5) * CELL
        room = np.full((height, width), -1, dtype=np.int32)
        for index, (x0, y0, x1, y1) in rects:
            sx = (cx >= x0) & (cx < x1)
            sy = (cy >= y0) & (cy < y1)
            room[np.ix_(sy, sx)] = index
        blocked = room < 0
        for _, (x0, y0, x1, y1) in rects:
            for wall_x in (x0, x1):
                sx = np.abs(cx - wall_x) <= WALL_HALF
                sy = (cy >= y0 - WALL_HALF) & (cy <= y1 + WALL_HALF)
                blocked[np.ix_(sy, sx)] = True
            for wall_y in (y0, y1):
                sy = np.abs(cy - wall_y) <= WALL_HALF
                sx = (cx >= x0 - WALL_HALF) & (cx <= x1 + WALL_HALF)
                blocked[np.ix_(sy, sx)] = True
        for axis, coord, lo, hi in doors:
            if axis == "x":
                sx = np.abs(cx - coord) <= DOOR_HALF
                sy = (cy >= lo) & (cy <= hi)
            else:
                sy = np.abs(cy - coord) <= DOOR_HALF
                sx = (cx >= lo) & (cx <= hi)
            blocked[np.ix_(sy, sx)] = False
        self.room = room
        self.blocked = blocked

    def _cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices of points (..., 2) and whether each lies on the raster."""
        ij = np.floor((points - self.origin) / CELL).astype(np.int64)
        ix, iy = ij[..., 0], ij[..., 1]
        inside = (ix >= 0) & (ix < self.blocked.shape[1]) & (iy >= 0) & (iy < self.blocked.shape[0])
        return np.clip(ix, 0, self.blocked.shape[1] - 1), np.clip(iy, 0, self.blocked.shape[0] - 1), inside

    def room_at(self, points: np.ndarray) -> np.ndarray:
        """Room index under each point (..., 2), -1 outside."""
        ix, iy, inside = self._cells(points)
        return np.where(inside, self.room[iy, ix], -1)

    def line_of_sight(self, a: np.ndarray, b: np.ndarray, stop_short: np.ndarray | float = 0.0) -> np.ndarray:
        """Whether each segment a[p] -> b[p] crosses no wall.

        Args:
            a: (P, 2) start points.
            b: (P, 2) end points.
            stop_short: metres before b where the test stops (so that a target standing against
                or hanging on a wall is not hidden by that wall), scalar or (P,).

        Returns:
            (P,) bool.
        """
        a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        delta = b - a
        length = np.hypot(delta[:, 0], delta[:, 1])
        reach = np.maximum(length - np.broadcast_to(stop_short, length.shape), 0.0)
        n = int(np.ceil(reach.max() / STEP)) + 1
        t = np.minimum(np.arange(n)[None, :] * STEP, reach[:, None])  # (P, n) metres along
        unit = delta / np.maximum(length, 1e-9)[:, None]
        points = a[:, None, :] + t[..., None] * unit[:, None, :]
        ix, iy, inside = self._cells(points)
        hit = self.blocked[iy, ix] | ~inside
        # The first sample is the viewer's own cell: a viewpoint in a doorway stands in the gap,
        # but a jittered one may touch a wall cell, which must not hide everything.
        hit[:, 0] = False
        return ~hit.any(axis=1)

    def cast(
        self, origins: np.ndarray, directions: np.ndarray, samples: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Marches rays from each origin in each direction.

        Args:
            origins: (V, 2) ray origins.
            directions: (J, 2) unit directions.
            samples: S, samples per ray at STEP, 2 STEP, ..., S STEP metres.

        Returns:
            rooms: (V, J, S) int32 room index seen at each sample, where a sample past the
                first wall repeats the last free sample's room (what one sees is that room's
                wall).
            first_block: (V, J) int64 index of the first blocked sample (S if none).
        """
        t = (np.arange(samples) + 1) * STEP
        points = origins[:, None, None, :] + t[None, None, :, None] * directions[None, :, None, :]
        ix, iy, inside = self._cells(points)
        hit = self.blocked[iy, ix] | ~inside
        room = np.where(inside, self.room[iy, ix], -1)
        first = np.where(hit.any(axis=2), hit.argmax(axis=2), samples)
        origin_room = self.room_at(origins)  # (V,)
        last_free = np.minimum(np.arange(samples)[None, None, :], first[..., None] - 1)  # (V, J, S)
        seen = np.take_along_axis(room, np.maximum(last_free, 0), axis=2)
        seen = np.where(last_free < 0, origin_room[:, None, None], seen)
        seen = np.where(seen < 0, origin_room[:, None, None], seen)
        return seen.astype(np.int32), first
