"""The 36-view discretisation of Matterport panoramas, from poses alone (no simulator).

Conventions (VLN-CONVENTIONS section 2, from MatterSim): z is up, heading 0 faces +y and grows
clockwise seen from above, so a displacement (dx, dy, dz) has heading ``atan2(dx, dy)`` and
elevation ``atan2(dz, hypot(dx, dy))``. View ``ix = 12*l + k`` looks at heading ``k*30deg`` and
elevation ``(l-1)*30deg``: 0-11 look down, 12-23 at the horizon, 24-35 up.
"""

from __future__ import annotations

import math

import numpy as np

from coopvln_env.errors import ConfigError

NUM_VIEWS = 36
"""Discretised views per panorama: 12 headings x 3 elevations."""
NUM_HEADINGS = 12
NUM_ELEVATIONS = 3
VIEW_STEP_RAD = math.pi / 6
"""Spacing of the view headings and elevations (30 deg)."""
HALF_HFOV_RAD = math.radians(40.0)
"""Horizontal half field of view, vfov 60deg * (640/480) / 2: a neighbour is listed in a view within this."""
FULL_TURN_RAD = 2 * math.pi

VIEW_HEADINGS = (np.arange(NUM_VIEWS) % NUM_HEADINGS) * VIEW_STEP_RAD
VIEW_ELEVATIONS = (np.arange(NUM_VIEWS) // NUM_HEADINGS - 1) * VIEW_STEP_RAD
HEADING_CENTRES = np.arange(NUM_HEADINGS) * VIEW_STEP_RAD
"""Heading of the view centres of one elevation row (``VIEW_HEADINGS[:12]``)."""


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to (-pi, pi]."""
    w = np.mod(np.asarray(a, dtype=np.float64) + math.pi, FULL_TURN_RAD) - math.pi
    w = np.where(w <= -math.pi, w + FULL_TURN_RAD, w)
    return float(w) if np.ndim(w) == 0 else w


def wrap_heading(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap headings to [0, 2pi), Matterport's range for absolute headings."""
    w = np.mod(np.asarray(a, dtype=np.float64), FULL_TURN_RAD)
    return float(w) if np.ndim(w) == 0 else w


def heading_elevation(delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Absolute heading in [0, 2pi) and elevation of displacements ``delta[..., 3]``."""
    dx, dy, dz = delta[..., 0], delta[..., 1], delta[..., 2]
    heading = np.mod(np.arctan2(dx, dy), FULL_TURN_RAD)
    elevation = np.arctan2(dz, np.hypot(dx, dy))
    return heading, elevation


def start_view_index(heading: float) -> int:
    """View index at episode start: elevation 0 and the heading snapped to 30deg (``12 + k``)."""
    k = int(math.floor(heading / VIEW_STEP_RAD + 0.5)) % NUM_HEADINGS  # C lround for non-negative input
    return NUM_HEADINGS + k


def view_of_direction(heading: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """The view index in which a neighbour at (heading, elevation) is seen best (its ``pointId``).

    EnvDrop's ``make_candidate`` keeps, for each neighbour, the view of smallest
    ``sqrt(rel_h^2 + rel_e^2)`` among the views that list it (horizontal angle <= 40deg), ties
    going to the lower index. We evaluate exactly that rule over the 36 views.
    """
    heading = np.asarray(heading, dtype=np.float64)[..., None]
    elevation = np.asarray(elevation, dtype=np.float64)[..., None]
    rel_h = wrap_angle(heading - VIEW_HEADINGS)
    rel_e = elevation - VIEW_ELEVATIONS
    score = np.sqrt(rel_h**2 + rel_e**2)
    score = np.where(np.abs(rel_h) <= HALF_HFOV_RAD + 1e-12, score, np.inf)
    return np.argmin(score, axis=-1).astype(np.int16)


def candidate_order(heading: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """Order of first appearance over views 0..35, as EnvDrop's candidate dict is filled.

    Every neighbour is listed in some view of the first row (0-11, looking down), so the first
    view listing it is the lowest k with horizontal angle <= 40deg; within one view the simulator
    sorts neighbours by ``sqrt(rel_h^2 + rel_e^2)``.
    """
    heading = np.asarray(heading, dtype=np.float64)
    elevation = np.asarray(elevation, dtype=np.float64)
    if heading.size == 0:
        return np.zeros(0, dtype=np.int64)
    rel_h = wrap_angle(heading[:, None] - VIEW_HEADINGS[None, :NUM_HEADINGS])
    listed = np.abs(rel_h) <= HALF_HFOV_RAD + 1e-12
    first = np.argmax(listed, axis=1)
    rows = np.arange(len(heading))
    within = np.sqrt(rel_h[rows, first] ** 2 + (elevation - VIEW_ELEVATIONS[first]) ** 2)
    return np.lexsort((within, first))


def angle_features(heading: np.ndarray, elevation: np.ndarray, size: int = 4) -> np.ndarray:
    """``[sin h, cos h, sin e, cos e]`` repeated ``size/4`` times, float32 (EnvDrop/HAMT form)."""
    if size % 4 != 0 or size <= 0:
        raise ConfigError(f"angle feature size must be a positive multiple of 4, got {size}")
    h = np.asarray(heading, dtype=np.float64)
    e = np.asarray(elevation, dtype=np.float64)
    base = np.stack([np.sin(h), np.cos(h), np.sin(e), np.cos(e)], axis=-1).astype(np.float32)
    return np.tile(base, size // 4) if size > 4 else base
