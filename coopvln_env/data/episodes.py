"""R2R episodes and the asymmetric pairing of agents on one reference path.

One R2R item (a reference path with about three instructions) gives one episode per
instruction, ``instr_id = f"{path_id}_{j}"``. Every agent hears the full instruction; agent k
of N starts at index ``floor(k*T/N)`` of the path ``[v_0..v_T]`` (the paper's pairing: agent_0
walks the whole path, agent_1 of two starts at its midpoint), and all share the goal ``v_T``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from coopvln_env.errors import ConfigError, DataError
from coopvln_env.graph.geometry import wrap_heading
from coopvln_env.graph.navgraph import NavGraph
from coopvln_env.io import read_json

R2R_PREFIX = "R2R_"
_ITEM_FIELDS = ("scan", "path_id", "path", "heading", "instructions")


@dataclass(frozen=True)
class Episode:
    """One instruction on one reference path."""

    instr_id: str
    path_id: int
    scan: str
    path: tuple[str, ...]
    heading: float
    instruction: str
    split: str

    @property
    def goal(self) -> str:
        return self.path[-1]


def agent_start_indices(path_len: int, num_agents: int) -> list[int]:
    """Start index on the reference path for each agent: ``floor(k*T/N)`` with ``T = len - 1``."""
    if num_agents < 1:
        raise ConfigError(f"num_agents must be >= 1, got {num_agents}")
    if path_len < 1:
        raise DataError(f"path must hold at least one viewpoint, got {path_len}")
    t = path_len - 1
    return [(k * t) // num_agents for k in range(num_agents)]


def read_r2r_items(path: str | Path) -> list[dict]:
    """Read a raw R2R JSON split and check the fields every item must have."""
    path = Path(path)
    items = read_json(path, "R2R split file", expect=list)
    if not items and split_name(path) == "train":
        raise DataError("the train split holds no items (the vocabulary is built from it)", path=path)
    seen: set[int] = set()
    for k, item in enumerate(items):
        where = (
            f"item {k}" if not isinstance(item, dict) else f"path_id {item.get('path_id', '?')} (item {k})"
        )
        if not isinstance(item, dict):
            raise DataError("R2R item is not an object", path=path, item=where)
        missing = [f for f in _ITEM_FIELDS if f not in item]
        if missing:
            raise DataError(f"R2R item lacks {missing}", path=path, item=where)
        if (
            not isinstance(item["path"], list)
            or len(item["path"]) < 2
            or not all(isinstance(v, str) for v in item["path"])
        ):
            raise DataError("path must be a list of at least two viewpoint ids", path=path, item=where)
        instr = item["instructions"]
        if (
            not isinstance(instr, list)
            or not instr
            or not all(isinstance(s, str) and s.strip() for s in instr)
        ):
            raise DataError(
                "instructions must be a non-empty list of non-empty strings", path=path, item=where
            )
        _check_item_types(item, path, where)
        pid = item["path_id"]
        if pid in seen:
            raise DataError("duplicate path_id", path=path, item=where)
        seen.add(pid)
    return items


def _check_item_types(item: dict, path: Path, where: str) -> None:
    """Exact JSON types: a float or bool ``path_id`` or a string ``heading`` would be misread."""
    if not isinstance(item["scan"], str) or not item["scan"]:
        raise DataError(f"scan must be a scan id (a string), got {item['scan']!r}", path=path, item=where)
    pid = item["path_id"]
    if isinstance(pid, bool) or not isinstance(pid, int):
        raise DataError(f"path_id must be an integer, got {pid!r}", path=path, item=where)
    heading = item["heading"]
    if isinstance(heading, bool) or not isinstance(heading, (int, float)):
        raise DataError(f"heading must be a number (radians), got {heading!r}", path=path, item=where)
    if not math.isfinite(heading):
        raise DataError("heading is not finite", path=path, item=where)


def validate_item_on_graphs(item: dict, graphs: Mapping[str, NavGraph], path: str | Path) -> None:
    """An item's scan must be loaded, its viewpoints graph nodes, its consecutive viewpoints adjacent."""
    where = f"path_id {item['path_id']}"
    scan = item["scan"]
    if scan not in graphs:
        raise DataError(f"unknown scan {scan!r} (no connectivity graph loaded for it)", path=path, item=where)
    g = graphs[scan]
    nodes = []
    for vp in item["path"]:
        if vp not in g.index:
            raise DataError(f"unknown viewpoint {vp!r} in scan {scan}", path=path, item=where)
        nodes.append(g.index[vp])
    for a, b in zip(nodes, nodes[1:]):
        if b not in g.neighbours_of(a):
            raise DataError(
                f"consecutive viewpoints {g.viewpoints[a]} -> {g.viewpoints[b]} are not adjacent in scan {scan}",
                path=path,
                item=where,
            )


def episodes_from_items(items: list[dict], split: str) -> list[Episode]:
    """One Episode per instruction of each item, in file order."""
    out = []
    for item in items:
        for j, text in enumerate(item["instructions"]):
            out.append(
                Episode(
                    instr_id=f"{item['path_id']}_{j}",
                    path_id=int(item["path_id"]),
                    scan=item["scan"],
                    path=tuple(item["path"]),
                    heading=float(wrap_heading(float(item["heading"]))),
                    instruction=text,
                    split=split,
                )
            )
    return out


def load_r2r_split(
    path: str | Path, graphs: Mapping[str, NavGraph], split: str | None = None
) -> list[Episode]:
    """Load and validate one R2R split file against the loaded graphs."""
    path = Path(path)
    if split is None:
        split = split_name(path)
    items = read_r2r_items(path)
    for item in items:
        validate_item_on_graphs(item, graphs, path)
    return episodes_from_items(items, split)


def split_name(path: Path) -> str:
    """``R2R_val_unseen.json`` -> ``val_unseen``."""
    stem = path.stem
    return stem[len(R2R_PREFIX) :] if stem.startswith(R2R_PREFIX) else stem


def find_splits(r2r_dir: str | Path) -> dict[str, Path]:
    """Split name -> file for every ``R2R_*.json`` in a directory (sorted by name)."""
    r2r_dir = Path(r2r_dir)
    if not r2r_dir.is_dir():
        raise DataError("R2R directory not found", path=r2r_dir)
    files = sorted(r2r_dir.glob(f"{R2R_PREFIX}*.json"))
    if not files:
        raise DataError(f"no {R2R_PREFIX}*.json split files", path=r2r_dir)
    return {split_name(p): p for p in files}
