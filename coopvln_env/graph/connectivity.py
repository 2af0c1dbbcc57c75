"""The one parser of Matterport ``{scan}_connectivity.json`` files (VLN-CONVENTIONS section 1).

A file is a JSON list with one entry per panorama: ``image_id``, a row-major 4x4 camera-to-world
``pose`` (the camera centre is ``pose[3], pose[7], pose[11]``), ``included``, and the ``N``-long
boolean rows ``unobstructed`` (navigable) and ``visible`` (line of sight). `ScanConnectivity`
keeps every entry, excluded ones included: the graph loader (`coopvln_env.graph.navgraph`) keeps
only the graph nodes, while the geometric features also describe what excluded viewpoints see.
Both read the file through this module, so a malformed file fails the same way in both.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coopvln_env.errors import DataError
from coopvln_env.io import read_json

CONNECTIVITY_SUFFIX = "_connectivity.json"
POSE_LENGTH = 16
"""A pose is a row-major 4x4 matrix."""
POSITION_ENTRIES = (3, 7, 11)
"""Where the camera centre (x, y, z) sits in the flattened pose."""
REQUIRED_FIELDS = ("image_id", "pose", "included", "unobstructed")
"""Fields every entry must have; ``visible`` is optional (only the geometric features read it)."""


@dataclass(frozen=True)
class ScanConnectivity:
    """Everything in one ``{scan}_connectivity.json``, in file order, excluded viewpoints included.

    Attributes:
        scan: scan id.
        path: the JSON file (or ``"<memory>"`` for parsed entries).
        viewpoints: ``image_id`` of each entry, in file order.
        index: viewpoint id -> file index.
        positions: ``(N, 3)`` float64 camera centres, metres, z up.
        included: ``(N,)`` bool.
        unobstructed: ``(N, N)`` bool, navigable transitions as stored.
        visible: ``(N, N)`` bool, line of sight as stored; None when the file has no ``visible``.
    """

    scan: str
    path: Path | str
    viewpoints: tuple[str, ...]
    positions: np.ndarray
    included: np.ndarray
    unobstructed: np.ndarray
    visible: np.ndarray | None
    index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "index", {vp: i for i, vp in enumerate(self.viewpoints)})

    @property
    def navigable(self) -> np.ndarray:
        """``(N, N)`` bool: the graph's edges (unobstructed, both ends included, no self loop)."""
        nav: np.ndarray = self.unobstructed & self.included[:, None] & self.included[None, :]
        np.fill_diagonal(nav, False)
        return nav

    def graph_nodes(self) -> np.ndarray:
        """File indices of the graph nodes: included viewpoints with an included neighbour."""
        return np.flatnonzero(self.included & self.navigable.any(axis=1))


def connectivity_path(connectivity_dir: str | Path, scan: str) -> Path:
    """Path of one scan's connectivity JSON inside ``connectivity_dir``."""
    return Path(connectivity_dir) / f"{scan}{CONNECTIVITY_SUFFIX}"


def _bool_row(entry: dict, name: str, n: int, path: Path | str, vp: str) -> np.ndarray:
    row = entry[name]
    # Exactly true/false: numbers or null would be read as some edge (or none) without a word.
    # numpy gives a list of Python bools, and only that, the bool dtype (a 0 or None widens it).
    try:
        values = np.asarray(row) if isinstance(row, list) and len(row) == n else None
    except ValueError:  # ragged nesting
        values = None
    if values is None or values.dtype != np.bool_ or values.shape != (n,):
        raise DataError(f"{name} must be a list of {n} booleans (true/false)", path=path, item=vp)
    return values


def _parse_entry(entry: Any, i: int, n: int, path: Path | str) -> tuple[str, np.ndarray]:
    """Check one entry; return its id and camera centre."""
    if not isinstance(entry, dict):
        raise DataError("viewpoint entry is not an object", path=path, item=f"entry {i}")
    missing = [k for k in REQUIRED_FIELDS if k not in entry]
    if missing:
        raise DataError(f"viewpoint entry lacks {missing}", path=path, item=f"entry {i}")
    vp = entry["image_id"]
    if not isinstance(vp, str) or not vp:
        raise DataError("image_id must be a non-empty string", path=path, item=f"entry {i}")
    pose = entry["pose"]
    if not isinstance(pose, list) or len(pose) != POSE_LENGTH:
        raise DataError(f"pose must be a list of {POSE_LENGTH} numbers", path=path, item=vp)
    try:
        matrix = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError("pose holds non-numbers", path=path, item=vp) from None
    position = matrix[list(POSITION_ENTRIES)]
    if not np.all(np.isfinite(position)):
        raise DataError("pose position is not finite", path=path, item=vp)
    return vp, position


def parse_scan_connectivity(entries: object, scan: str, path: Path | str = "<memory>") -> ScanConnectivity:
    """Check and convert the parsed JSON list of one connectivity file.

    Raises:
        DataError: naming the file and the entry for a missing field, a pose that is not 16
            numbers or has a non-finite centre, a matrix row of the wrong length, a duplicate id,
            or ``visible`` on some entries only.
    """
    if not isinstance(entries, list) or not entries:
        raise DataError("expected a non-empty JSON list of viewpoints", path=path)
    n = len(entries)
    ids: list[str] = []
    positions = np.zeros((n, 3))
    included = np.zeros(n, dtype=bool)
    unobstructed = np.zeros((n, n), dtype=bool)
    has_visible = isinstance(entries[0], dict) and "visible" in entries[0]
    visible = np.zeros((n, n), dtype=bool) if has_visible else None
    for i, entry in enumerate(entries):
        vp, positions[i] = _parse_entry(entry, i, n, path)
        ids.append(vp)
        if not isinstance(entry["included"], bool):  # "false" is a truthy string
            raise DataError(f"included must be true or false, got {entry['included']!r}", path=path, item=vp)
        included[i] = entry["included"]
        unobstructed[i] = _bool_row(entry, "unobstructed", n, path, vp)
        if ("visible" in entry) != has_visible:
            raise DataError("'visible' must be given for every entry or for none", path=path, item=vp)
        if visible is not None:
            visible[i] = _bool_row(entry, "visible", n, path, vp)
    if len(set(ids)) != n:
        dup = next(v for v in ids if ids.count(v) > 1)
        raise DataError("duplicate image_id", path=path, item=dup)
    return ScanConnectivity(
        scan=scan,
        path=path,
        viewpoints=tuple(ids),
        positions=positions,
        included=included,
        unobstructed=unobstructed,
        visible=visible,
    )


def scan_of_file(path: str | Path) -> str:
    """``.../{scan}_connectivity.json`` -> ``scan``; a DataError for any other file name."""
    name = Path(path).name
    if not name.endswith(CONNECTIVITY_SUFFIX) or name == CONNECTIVITY_SUFFIX:
        raise DataError(f"expected a file named {{scan}}{CONNECTIVITY_SUFFIX}", path=path)
    return name[: -len(CONNECTIVITY_SUFFIX)]


def read_connectivity_file(path: str | Path) -> ScanConnectivity:
    """Read and check one ``{scan}_connectivity.json``; the scan id comes from the file name."""
    path = Path(path)
    scan = scan_of_file(path)
    return parse_scan_connectivity(read_json(path, "connectivity file", expect=list), scan, path)


def load_scan_connectivity(connectivity_dir: str | Path, scan: str) -> ScanConnectivity:
    """Read one scan's connectivity file from ``connectivity_dir``."""
    path = connectivity_path(connectivity_dir, scan)
    if not path.exists():
        raise DataError(f"connectivity file for scan {scan!r} not found", path=path)
    return read_connectivity_file(path)


def load_raw_connectivity(connectivity_dir: str | Path, scans: Iterable[str]) -> dict[str, ScanConnectivity]:
    """`load_scan_connectivity` for each scan, keyed by scan id in the given order."""
    return {scan: load_scan_connectivity(connectivity_dir, scan) for scan in dict.fromkeys(scans)}


def list_scans(directory: str | Path) -> list[str]:
    """Scan ids with a connectivity file in ``directory``, sorted."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DataError("connectivity directory not found", path=directory)
    scans = sorted(p.name[: -len(CONNECTIVITY_SUFFIX)] for p in directory.glob(f"*{CONNECTIVITY_SUFFIX}"))
    if not scans:
        raise DataError(f"no *{CONNECTIVITY_SUFFIX} files", path=directory)
    return scans
