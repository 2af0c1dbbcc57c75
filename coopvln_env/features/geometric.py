"""Geometric per-view features computed from the Matterport connectivity files alone.

The Matterport3D images need a licence, so a checkout may have the real graphs and the real R2R
instructions but no visual features. These features stand in for them: for every viewpoint and
each of its 36 views they describe what lies in that direction, using only the camera positions
and the ``unobstructed`` / ``visible`` matrices of the connectivity JSON. That is enough to ground
much of R2R's language ("go up the stairs", "walk down the long hallway", "turn into the open
room on your left") without a single pixel.

Geometry (VLN-CONVENTIONS section 2): view ``ix`` has heading ``(ix % 12) * 30`` deg, clockwise
from +y (direction ``(sin h, cos h)``), and elevation ``(ix // 12 - 1) * 30`` deg. A viewpoint at
displacement ``(dx, dy, dz)`` has heading ``atan2(dx, dy)`` and elevation
``atan2(dz, hypot(dx, dy))``. It is *in* view ``ix`` when its horizontal angle to the view centre
is at most 40 deg (the simulator's navigable-location rule, ``vfov * W / H / 2``) and its
elevation snaps to the view's row (-30 deg if below -15 deg, +30 deg if above +15 deg, else 0), as
the candidate rule assigns elevation. With a 40 deg half-width and 30 deg spacing each viewpoint
falls in two or three adjacent headings of its row, so the features vary smoothly with heading.

Three sets of other viewpoints are described (never the viewpoint itself):

* *navigable*: ``unobstructed`` and both ends included (the graph's neighbours);
* *visible*: ``visible`` but not navigable, any viewpoint of the file, included or not (line of
  sight to a camera position means free floor in that direction: an open area, a corridor);
* *seen*: navigable or visible (line of sight, used for the free-space extent).

Feature layout (``GEOMETRIC_DIM`` = 24). Values are scaled to roughly [0, 1] ([-1, 1] for signed
ones). Counts of the (sometimes many) visible viewpoints use ``lg(c, s) = log1p(c) / log1p(s)``,
and long distances use the saturating ``sat(d, s) = d / (d + s)`` (in [0, 1), 0.5 at d = s),
because a few halls and atria see viewpoints 50-80 m away and would otherwise dominate. "0 if
none" means the set is empty in that view.

====  ====================  =====================================================================
dim   name                  meaning
====  ====================  =====================================================================
0     nav_count             navigable neighbours in the view / 2
1     nav_aligned           sum over them of the triangular weight 1 - |rel heading| / 40 deg
2     nav_near              exp(-d / 2.5 m) for the nearest one (3-D distance d); 0 if none
3     nav_offset            signed rel heading of the best-aligned one / 40 deg (+ = right); 0 if none
4     nav_dist              sat(mean 3-D distance to them, 3 m); 0 if none
5     nav_up                largest rise dz > 0 towards one of them / 1 m (stairs up), <= 3
6     nav_down              largest drop -dz > 0 / 1 m (stairs down), <= 3
7     vis_count             lg(visible-not-navigable viewpoints in the view, 8)
8     vis_aligned           lg(sum of their triangular weights, 4)
9     vis_near              exp(-d / 2.5 m) for the nearest one; 0 if none
10    vis_dist              sat(mean 3-D distance to them, 5 m); 0 if none
11    vis_dz                mean height change towards them / 1 m, clipped to [-3, 3]; 0 if none
12    free_space            sat(largest distance to a seen viewpoint in the view, 5 m): open extent
13    seen_fraction         seen / all other viewpoints in the view (1 = open, 0 = walled); 0 if none
14    extent                sat(largest distance to any viewpoint in the view, seen or not, 5 m)
15    col_nav_count         navigable neighbours within 40 deg of the heading, any elevation / 2
16    col_vis_count         lg(visible-not-navigable viewpoints within 40 deg, any elevation, 8)
17    col_free_space        sat(largest distance to a seen viewpoint within 40 deg, any elevation, 5 m)
18    row_down              1 for views 0-11 (elevation -30 deg)
19    row_horizon           1 for views 12-23
20    row_up                1 for views 24-35
21    degree                node degree / 5 (same in all 36 views)
22    seen_total            lg(seen viewpoints of the node, 32) (same in all views)
23    mean_edge             mean navigable edge length / 3 m (same in all views); 0 if isolated
====  ====================  =====================================================================

The features depend only on the connectivity files, so they are identical on every machine.
Computing them for the 72 local scans takes 2-3 s, the largest share of a real world's start-up,
so each scan's block is cached under ``$COOPVLN_CACHE/geometric`` (default
``~/.cache/coopvln/geometric``), keyed by `GEOMETRIC_VERSION`, a hash of the connectivity file's
bytes, the rows asked for and the dtype: a changed file is a new key, never a stale hit. A cache
that cannot be read or written is skipped (the features are computed); ``COOPVLN_GEOMETRIC_CACHE=0``
turns it off.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coopvln_env.errors import ConfigError, DataError
from coopvln_env.features._checks import FeatureRequest, log_skipped, raise_if_missing
from coopvln_env.features.table import ExpectedKeys, FeatureTable, Key
from coopvln_env.graph.connectivity import (
    ScanConnectivity,
    load_scan_connectivity,
)
from coopvln_env.graph.geometry import (
    HALF_HFOV_RAD,
    HEADING_CENTRES,
    NUM_ELEVATIONS,
    NUM_HEADINGS,
    NUM_VIEWS,
    VIEW_STEP_RAD,
    heading_elevation,
    wrap_angle,
)

logger = logging.getLogger(__name__)

GEOMETRIC_VERSION = 1
"""Bump when the layout or any constant below changes (so stored results can say which)."""

GEOMETRIC_FEATURE_NAMES: tuple[str, ...] = (
    "nav_count",
    "nav_aligned",
    "nav_near",
    "nav_offset",
    "nav_dist",
    "nav_up",
    "nav_down",
    "vis_count",
    "vis_aligned",
    "vis_near",
    "vis_dist",
    "vis_dz",
    "free_space",
    "seen_fraction",
    "extent",
    "col_nav_count",
    "col_vis_count",
    "col_free_space",
    "row_down",
    "row_horizon",
    "row_up",
    "degree",
    "seen_total",
    "mean_edge",
)
GEOMETRIC_DIM = len(GEOMETRIC_FEATURE_NAMES)
"""Width D of the geometric features (24)."""

GEOMETRIC_SPEC = "geometric"
"""The `load_features` spec that selects these features."""

ELEVATION_SNAP_RAD = VIEW_STEP_RAD / 2
"""Elevations beyond +-15 deg snap to the up / down row (candidate rule)."""

NAV_COUNT_SCALE = 2.0
VIS_COUNT_SCALE = 8.0
VIS_ALIGNED_SCALE = 4.0
NEAR_DECAY_M = 2.5
NAV_DIST_SCALE_M = 3.0
FAR_DIST_SCALE_M = 5.0
DZ_SCALE_M = 1.0
DZ_CLIP = 3.0
DEGREE_SCALE = 5.0
SEEN_TOTAL_SCALE = 32.0
EDGE_SCALE_M = 3.0

_ANGLE_EPS = 1e-9  # so a viewpoint exactly 40 deg off-centre counts, as in the simulator (<=)


def _lg(count: np.ndarray, scale: float) -> np.ndarray:
    """Log-compressed count: 1 at ``scale``, slowly growing beyond it."""
    compressed: np.ndarray = np.log1p(count) / math.log1p(scale)
    return compressed


def _sat(distance: np.ndarray, scale: float) -> np.ndarray:
    """Saturating distance in [0, 1): 0.5 at ``scale``."""
    saturated: np.ndarray = distance / (distance + scale)
    return saturated


def _masked_max(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Max of ``values`` over the last axis where ``mask``; 0 where the mask is empty."""
    maxima: np.ndarray = np.where(mask, values, 0.0).max(axis=-1, initial=0.0)
    return maxima


@dataclass(frozen=True)
class _Sight:
    """Where every other viewpoint of the file lies, seen from each described viewpoint.

    Shapes: E described viewpoints, N viewpoints in the file.
    """

    dist: np.ndarray  # (E, N) float32 3-D distance
    dz: np.ndarray  # (E, N) float32 height change
    others: np.ndarray  # (E, N) bool, not the viewpoint itself
    nav: np.ndarray  # (E, N) bool, navigable
    seen: np.ndarray  # (E, N) bool, navigable or visible
    vis: np.ndarray  # (E, N) bool, visible but not navigable
    in_window: np.ndarray  # (E, 12, N) bool, within the half field of view of a heading
    in_view: np.ndarray  # (E, 36, N) bool, in the window and in the view's elevation row
    weight_view: np.ndarray  # (E, 36, N) float32 triangular alignment weight
    rel_view: np.ndarray  # (E, 36, N) relative heading to the view centre


def _sight(conn: ScanConnectivity, visible: np.ndarray, rows: np.ndarray) -> _Sight:
    e, n = rows.size, len(conn.viewpoints)
    delta = conn.positions[None, :, :] - conn.positions[rows][:, None, :]  # (E, N, 3)
    dz = delta[..., 2]
    dist = np.sqrt(np.hypot(delta[..., 0], delta[..., 1]) ** 2 + dz**2).astype(np.float32)
    heading, elevation = heading_elevation(delta)

    others = np.arange(n)[None, :] != rows[:, None]  # (E, N)
    nav = conn.navigable[rows]
    seen = (visible[rows] | nav) & others

    # Heading windows: (E, 12, N) relative heading of every viewpoint to each view centre.
    rel = wrap_angle(heading[:, None, :] - HEADING_CENTRES[None, :, None])
    abs_rel = np.abs(rel)
    in_window = abs_rel <= HALF_HFOV_RAD + _ANGLE_EPS  # (E, 12, N)
    weight = np.where(in_window, 1.0 - abs_rel / HALF_HFOV_RAD, 0.0).astype(np.float32)
    weight = np.clip(weight, 0.0, 1.0)

    row_bin = np.where(elevation < -ELEVATION_SNAP_RAD, 0, np.where(elevation > ELEVATION_SNAP_RAD, 2, 1))
    in_row = row_bin[:, None, :] == np.arange(NUM_ELEVATIONS)[None, :, None]  # (E, 3, N)
    # View ix = 12 * l + k: broadcast (E, 3, 1, N) x (E, 1, 12, N) -> (E, 3, 12, N) -> (E, 36, N).
    grid = (e, NUM_ELEVATIONS, NUM_HEADINGS, n)
    return _Sight(
        dist=dist,
        dz=dz.astype(np.float32),
        others=others,
        nav=nav,
        seen=seen,
        vis=seen & ~nav,
        in_window=in_window,
        in_view=(in_row[:, :, None, :] & in_window[:, None, :, :]).reshape(e, NUM_VIEWS, n),
        weight_view=np.broadcast_to(weight[:, None, :, :], grid).reshape(e, NUM_VIEWS, n),
        rel_view=np.broadcast_to(rel[:, None, :, :], grid).reshape(e, NUM_VIEWS, n),
    )


def _navigable_dims(out: np.ndarray, s: _Sight) -> None:
    """Dims 0-6: navigable neighbours in each view."""
    dist_v, dz_v = s.dist[:, None, :], s.dz[:, None, :]
    m = s.in_view & s.nav[:, None, :]
    count = m.sum(axis=-1)
    has = count > 0
    out[..., 0] = count / NAV_COUNT_SCALE
    out[..., 1] = np.where(m, s.weight_view, 0.0).sum(axis=-1)
    nearest = np.where(m, dist_v, np.inf).min(axis=-1, initial=np.inf)
    out[..., 2] = np.exp(-nearest / NEAR_DECAY_M)  # exp(-inf) = 0 where none
    best = np.where(m, s.weight_view, -1.0).argmax(axis=-1)
    offset = np.take_along_axis(s.rel_view, best[..., None], axis=-1)[..., 0] / HALF_HFOV_RAD
    out[..., 3] = np.where(has, offset, 0.0)
    out[..., 4] = _sat(np.where(m, dist_v, 0.0).sum(axis=-1) / np.maximum(count, 1), NAV_DIST_SCALE_M)
    out[..., 5] = np.minimum(_masked_max(dz_v, m) / DZ_SCALE_M, DZ_CLIP)
    out[..., 6] = np.minimum(_masked_max(-dz_v, m) / DZ_SCALE_M, DZ_CLIP)


def _visible_dims(out: np.ndarray, s: _Sight) -> None:
    """Dims 7-11: visible-but-not-navigable viewpoints in each view."""
    dist_v, dz_v = s.dist[:, None, :], s.dz[:, None, :]
    m = s.in_view & s.vis[:, None, :]
    count = m.sum(axis=-1)
    out[..., 7] = _lg(count, VIS_COUNT_SCALE)
    out[..., 8] = _lg(np.where(m, s.weight_view, 0.0).sum(axis=-1), VIS_ALIGNED_SCALE)
    nearest = np.where(m, dist_v, np.inf).min(axis=-1, initial=np.inf)
    out[..., 9] = np.exp(-nearest / NEAR_DECAY_M)
    out[..., 10] = _sat(np.where(m, dist_v, 0.0).sum(axis=-1) / np.maximum(count, 1), FAR_DIST_SCALE_M)
    mean_dz = np.where(m, dz_v, 0.0).sum(axis=-1) / np.maximum(count, 1)
    out[..., 11] = np.clip(mean_dz / DZ_SCALE_M, -DZ_CLIP, DZ_CLIP)


def _space_dims(out: np.ndarray, s: _Sight) -> None:
    """Dims 12-20: free space and occlusion per view, per heading column, and the row indicator."""
    dist_v = s.dist[:, None, :]
    m_seen = s.in_view & s.seen[:, None, :]
    m_all = s.in_view & s.others[:, None, :]
    out[..., 12] = _sat(_masked_max(dist_v, m_seen), FAR_DIST_SCALE_M)
    n_all = m_all.sum(axis=-1)
    out[..., 13] = m_seen.sum(axis=-1) / np.maximum(n_all, 1)
    out[..., 14] = _sat(_masked_max(dist_v, m_all), FAR_DIST_SCALE_M)

    # Heading columns (any elevation), repeated over the three rows.
    col_nav = (s.in_window & s.nav[:, None, :]).sum(axis=-1) / NAV_COUNT_SCALE  # (E, 12)
    col_vis = _lg((s.in_window & s.vis[:, None, :]).sum(axis=-1), VIS_COUNT_SCALE)
    col_free = _sat(_masked_max(dist_v, s.in_window & s.seen[:, None, :]), FAR_DIST_SCALE_M)
    out[..., 15] = np.tile(col_nav, (1, NUM_ELEVATIONS))
    out[..., 16] = np.tile(col_vis, (1, NUM_ELEVATIONS))
    out[..., 17] = np.tile(col_free, (1, NUM_ELEVATIONS))

    for level in range(NUM_ELEVATIONS):
        out[:, NUM_HEADINGS * level : NUM_HEADINGS * (level + 1), 18 + level] = 1.0


def _node_dims(out: np.ndarray, s: _Sight) -> None:
    """Dims 21-23: node-level context, the same in all views."""
    degree = s.nav.sum(axis=-1)
    out[..., 21] = (degree / DEGREE_SCALE)[:, None]
    out[..., 22] = _lg(s.seen.sum(axis=-1), SEEN_TOTAL_SCALE)[:, None]
    mean_edge = np.where(s.nav, s.dist, 0.0).sum(axis=-1) / np.maximum(degree, 1)
    out[..., 23] = (mean_edge / EDGE_SCALE_M)[:, None]


def scan_geometric_features(conn: ScanConnectivity, rows: np.ndarray) -> np.ndarray:
    """Geometric features of some viewpoints of one scan.

    Args:
        conn: the parsed connectivity file.
        rows: ``(E,)`` file indices of the viewpoints to describe.

    Returns:
        ``(E, 36, GEOMETRIC_DIM)`` float32, layout in the module docstring.

    Raises:
        DataError: when the file has no ``visible`` rows (the graph alone does not need them).
    """
    if conn.visible is None:
        raise DataError("geometric features need the 'visible' rows of the connectivity file", path=conn.path)
    rows = np.asarray(rows, dtype=np.int64)
    out = np.zeros((rows.size, NUM_VIEWS, GEOMETRIC_DIM), dtype=np.float32)
    if rows.size == 0:
        return out
    sight = _sight(conn, conn.visible, rows)
    _navigable_dims(out, sight)
    _visible_dims(out, sight)
    _space_dims(out, sight)
    _node_dims(out, sight)
    return out


def compute_geometric_features(
    connectivity_dir: str | Path,
    expected_keys: ExpectedKeys,
    *,
    dim: int | None = None,
    dtype: object = "float32",
    connectivity: Mapping[str, ScanConnectivity] | None = None,
) -> FeatureTable:
    """Geometric features (module docstring) for the expected keys.

    Args:
        connectivity_dir: folder of ``{scan}_connectivity.json`` files.
        expected_keys, dtype: as for `coopvln_env.features.load_features`; the scans to read
            are taken from the keys.
        dim: None or `GEOMETRIC_DIM` (the width is fixed by the layout).
        connectivity: scan -> the already parsed file of that scan (`load_world` parses each
            file once for the graphs and the features); other scans are read from the folder.

    Returns:
        A table whose row r is ``expected_keys[r]``; viewpoints of the files that are not expected
        (excluded or isolated ones) are counted in ``skipped_rows`` and logged at INFO.

    Raises:
        ConfigError: for a ``dim`` other than `GEOMETRIC_DIM` or a bad dtype.
        DataError: naming the file for a missing / malformed connectivity JSON, and listing the
            expected viewpoints a file lacks.
    """
    request = FeatureRequest.make(expected_keys, dim, dtype)
    if request.dim not in (None, GEOMETRIC_DIM):
        raise ConfigError(f"geometric features have dim {GEOMETRIC_DIM} (fixed layout), got dim={dim}")
    keys = request.keys
    data = np.empty((len(keys), NUM_VIEWS, GEOMETRIC_DIM), dtype=request.dtype)

    by_scan: dict[str, list[int]] = {}
    for r, (scan, _) in enumerate(keys):
        by_scan.setdefault(scan, []).append(r)
    skipped = 0
    for scan, table_rows in by_scan.items():
        conn = (connectivity or {}).get(scan) or load_scan_connectivity(connectivity_dir, scan)
        scan_keys: list[Key] = [keys[r] for r in table_rows]
        file_rows = np.array([conn.index.get(vp, -1) for _, vp in scan_keys], dtype=np.int64)
        raise_if_missing(file_rows >= 0, scan_keys, conn.path)
        data[table_rows] = _cached_scan_features(conn, file_rows, request.dtype)
        skipped += len(conn.viewpoints) - len(table_rows)
    log_skipped(f"geometric features from {connectivity_dir}", skipped, len(keys))
    return FeatureTable(keys, data, source=GEOMETRIC_SPEC, skipped_rows=skipped)


CACHE_SWITCH_ENV = "COOPVLN_GEOMETRIC_CACHE"
"""Set to ``0`` to compute the geometric features at every load (no cache read or written)."""


def geometric_cache_dir() -> Path | None:
    """``$COOPVLN_CACHE/geometric`` (default ``~/.cache/coopvln/geometric``); None when turned off."""
    if os.environ.get(CACHE_SWITCH_ENV, "1").strip() == "0":
        return None
    root = os.environ.get("COOPVLN_CACHE")  # the cache root of `procedural.writer.default_cache_dir`
    return (Path(root).expanduser() if root else Path.home() / ".cache" / "coopvln") / "geometric"


def _cache_path(conn: ScanConnectivity, rows: np.ndarray, dtype: np.dtype) -> Path | None:
    directory = geometric_cache_dir()
    if directory is None or not isinstance(conn.path, Path):
        return None
    digest = hashlib.blake2b(digest_size=16)
    try:
        digest.update(conn.path.read_bytes())
    except OSError:
        return None
    digest.update(np.ascontiguousarray(rows, dtype=np.int64).tobytes())
    digest.update(f"{GEOMETRIC_VERSION}|{GEOMETRIC_DIM}|{np.dtype(dtype).str}".encode())
    return directory / f"v{GEOMETRIC_VERSION}-{conn.scan}-{digest.hexdigest()}.npy"


def _cached_scan_features(conn: ScanConnectivity, rows: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """`scan_geometric_features` of ``rows`` in ``dtype``, read from the cache when it holds them."""
    path = _cache_path(conn, rows, dtype)
    shape = (rows.size, NUM_VIEWS, GEOMETRIC_DIM)
    if path is not None and path.is_file():
        try:
            cached = np.load(path, allow_pickle=False)
            if cached.shape == shape and cached.dtype == dtype:
                return cached
        except (OSError, ValueError):
            pass
        logger.info("ignoring the unreadable geometric cache file %s", path)
    block = scan_geometric_features(conn, rows).astype(dtype, copy=False)
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            try:
                with os.fdopen(fd, "wb") as handle:
                    np.save(handle, block, allow_pickle=False)
                os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide a shared $COOPVLN_CACHE from others
                os.replace(tmp, path)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
        except OSError as exc:
            logger.info("cannot write the geometric cache %s: %s", path, exc)
    return block
