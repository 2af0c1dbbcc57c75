"""Matterport3D navigation graphs as arrays.

The loading rule is the one every R2R codebase shares (VLN-CONVENTIONS section 1): an
undirected edge (i, j) for each included i and included j with ``unobstructed[i][j]``, weighted
by the 3-D distance between camera centres; a node enters the graph only through an edge. We
keep the result as dense arrays (neighbour tables in candidate order, all-pairs geodesic
distances, next hops) because the environment core gathers from them in batches.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from coopvln_env.errors import DataError
from coopvln_env.graph.geometry import candidate_order, heading_elevation, view_of_direction

logger = logging.getLogger(__name__)

CONNECTIVITY_SUFFIX = "_connectivity.json"
_REQUIRED_FIELDS = ("image_id", "pose", "included", "unobstructed")


@dataclass(frozen=True, eq=False)
class NavGraph:
    """One scan's navigation graph; node index = rank among graph nodes in file order.

    Attributes are documented in docs/architecture.md ("Data layer").
    """

    scan: str
    viewpoints: tuple[str, ...]
    positions: np.ndarray
    degree: np.ndarray
    neighbors: np.ndarray
    edge_lengths: np.ndarray
    point_ids: np.ndarray
    headings: np.ndarray
    elevations: np.ndarray
    distances: np.ndarray
    next_hop: np.ndarray
    index: dict[str, int] = field(repr=False)

    @property
    def num_nodes(self) -> int:
        return len(self.viewpoints)

    @property
    def num_edges(self) -> int:
        return int(self.degree.sum()) // 2

    @property
    def max_degree(self) -> int:
        return int(self.degree.max()) if len(self.degree) else 0

    def node(self, viewpoint: str) -> int:
        """Node index of a viewpoint id; a clear error for an unknown one."""
        try:
            return self.index[viewpoint]
        except KeyError:
            raise DataError(f"unknown viewpoint {viewpoint!r} in scan {self.scan}", item=viewpoint) from None

    def neighbours_of(self, node: int) -> np.ndarray:
        return self.neighbors[node, : self.degree[node]]

    def distance(self, u: str, v: str) -> float:
        """Geodesic distance in metres between two viewpoint ids."""
        return float(self.distances[self.node(u), self.node(v)])

    def shortest_path(self, u: str, v: str) -> list[str]:
        """A shortest (metre-weighted) path from u to v, as viewpoint ids."""
        a, b = self.node(u), self.node(v)
        path = [a]
        while a != b:
            a = int(self.next_hop[a, b])
            path.append(a)
        return [self.viewpoints[i] for i in path]

    def to_networkx(self):  # -> networkx.Graph; imported lazily, most users never need it
        """An undirected ``networkx.Graph`` keyed by viewpoint id (``weight``, ``position``)."""
        import networkx as nx

        g = nx.Graph()
        for i, vp in enumerate(self.viewpoints):
            g.add_node(vp, position=tuple(float(x) for x in self.positions[i]))
        for i in range(self.num_nodes):
            for j, w in zip(self.neighbours_of(i), self.edge_lengths[i, : self.degree[i]]):
                if i < j:
                    g.add_edge(self.viewpoints[i], self.viewpoints[int(j)], weight=float(w))
        return g


def _read_json(path: Path) -> object:
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise DataError("file not found", path=path) from None
    except json.JSONDecodeError as e:
        raise DataError(f"malformed JSON at line {e.lineno} column {e.colno}: {e.msg}", path=path) from None
    except UnicodeDecodeError as e:
        raise DataError(f"not UTF-8 text: {e}", path=path) from None


def parse_connectivity(entries: object, scan: str, path: Path | str = "<memory>") -> NavGraph:
    """Build a NavGraph from the parsed JSON list of one ``{scan}_connectivity.json``."""
    if not isinstance(entries, list) or not entries:
        raise DataError("expected a non-empty JSON list of viewpoints", path=path)
    n = len(entries)
    ids: list[str] = []
    pos = np.zeros((n, 3))
    included = np.zeros(n, dtype=bool)
    unob = np.zeros((n, n), dtype=bool)
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            raise DataError("viewpoint entry is not an object", path=path, item=f"entry {i}")
        missing = [k for k in _REQUIRED_FIELDS if k not in e]
        if missing:
            raise DataError(f"viewpoint entry lacks {missing}", path=path, item=f"entry {i}")
        vp = e["image_id"]
        if not isinstance(vp, str) or not vp:
            raise DataError("image_id must be a non-empty string", path=path, item=f"entry {i}")
        ids.append(vp)
        pose = e["pose"]
        if not isinstance(pose, list) or len(pose) != 16:
            raise DataError("pose must be a list of 16 numbers", path=path, item=vp)
        try:
            p = np.array([pose[3], pose[7], pose[11]], dtype=np.float64)
        except (TypeError, ValueError):
            raise DataError("pose holds non-numbers", path=path, item=vp) from None
        if not np.all(np.isfinite(p)):
            raise DataError("pose position is not finite", path=path, item=vp)
        pos[i] = p
        included[i] = bool(e["included"])
        u = e["unobstructed"]
        if not isinstance(u, list) or len(u) != n:
            raise DataError(f"unobstructed must be a list of {n} booleans", path=path, item=vp)
        unob[i] = np.asarray(u, dtype=bool)
    if len(set(ids)) != n:
        dup = next(v for v in ids if ids.count(v) > 1)
        raise DataError("duplicate image_id", path=path, item=dup)

    np.fill_diagonal(unob, False)
    adj = unob & included[:, None] & included[None, :]
    asym = np.argwhere(adj != adj.T)
    if len(asym):
        i, j = asym[0]
        raise DataError(
            f"unobstructed is not symmetric between included viewpoints {ids[i]} and {ids[j]}",
            path=path,
            item=ids[i],
        )
    in_graph = adj.any(axis=1)
    dropped = int((included & ~in_graph).sum())
    if dropped:
        logger.info(
            "%s: %d included viewpoint(s) have no included neighbour and are not graph nodes", scan, dropped
        )
    keep = np.flatnonzero(in_graph)
    if len(keep) == 0:
        raise DataError("no navigable edges between included viewpoints", path=path)
    adj = adj[np.ix_(keep, keep)]
    pos = pos[keep]
    viewpoints = tuple(ids[i] for i in keep)
    m = len(keep)

    degree = adj.sum(axis=1).astype(np.int32)
    kmax = int(degree.max())
    neighbors = np.full((m, kmax), -1, dtype=np.int32)
    lengths = np.zeros((m, kmax))
    point_ids = np.full((m, kmax), -1, dtype=np.int16)
    headings = np.zeros((m, kmax))
    elevations = np.zeros((m, kmax))
    for i in range(m):
        nb = np.flatnonzero(adj[i])
        delta = pos[nb] - pos[i]
        h, el = heading_elevation(delta)
        order = candidate_order(h, el)
        nb, delta, h, el = nb[order], delta[order], h[order], el[order]
        d = len(nb)
        neighbors[i, :d] = nb
        lengths[i, :d] = np.linalg.norm(delta, axis=1)
        point_ids[i, :d] = view_of_direction(h, el)
        headings[i, :d] = h
        elevations[i, :d] = el

    rows = np.repeat(np.arange(m), degree)
    cols = neighbors[neighbors >= 0]
    w = np.maximum(lengths[neighbors >= 0], 1e-12)  # a zero weight would vanish from the sparse matrix
    dist, pred = dijkstra(
        csr_matrix((w, (rows, cols)), shape=(m, m)), directed=False, return_predecessors=True
    )
    if not np.all(np.isfinite(dist)):
        logger.warning("%s: the navigation graph has more than one connected component", scan)
    # On an undirected graph the predecessor of u on the path g -> u is u's next hop toward g.
    next_hop = pred.T.astype(np.int32)
    np.fill_diagonal(next_hop, np.arange(m, dtype=np.int32))
    return NavGraph(
        scan=scan,
        viewpoints=viewpoints,
        positions=pos,
        degree=degree,
        neighbors=neighbors,
        edge_lengths=lengths,
        point_ids=point_ids,
        headings=headings,
        elevations=elevations,
        distances=dist,
        next_hop=next_hop,
        index={vp: i for i, vp in enumerate(viewpoints)},
    )


def load_connectivity(path: str | Path) -> NavGraph:
    """Load one ``{scan}_connectivity.json`` file."""
    path = Path(path)
    name = path.name
    if not name.endswith(CONNECTIVITY_SUFFIX):
        raise DataError(f"expected a file named {{scan}}{CONNECTIVITY_SUFFIX}", path=path)
    return parse_connectivity(_read_json(path), name[: -len(CONNECTIVITY_SUFFIX)], path)


def list_scans(directory: str | Path) -> list[str]:
    """Scan ids with a connectivity file in ``directory``, sorted."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DataError("connectivity directory not found", path=directory)
    scans = sorted(p.name[: -len(CONNECTIVITY_SUFFIX)] for p in directory.glob(f"*{CONNECTIVITY_SUFFIX}"))
    if not scans:
        raise DataError(f"no *{CONNECTIVITY_SUFFIX} files", path=directory)
    return scans


def load_connectivity_dir(directory: str | Path, scans: Iterable[str] | None = None) -> dict[str, NavGraph]:
    """Load the graphs of ``scans`` (all scans in the directory by default), keyed by scan id."""
    directory = Path(directory)
    available = list_scans(directory)
    wanted = available if scans is None else list(scans)
    unknown = sorted(set(wanted) - set(available))
    if unknown:
        raise DataError(f"no connectivity file for scan(s) {unknown[:5]}", path=directory, item=unknown[0])
    return {s: load_connectivity(directory / f"{s}{CONNECTIVITY_SUFFIX}") for s in wanted}
