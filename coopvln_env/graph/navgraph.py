"""Matterport3D navigation graphs as arrays.

The loading rule is the one every R2R codebase shares (VLN-CONVENTIONS section 1): an
undirected edge (i, j) for each included i and included j with ``unobstructed[i][j]``, weighted
by the 3-D distance between camera centres; a node enters the graph only through an edge. We
keep the result as dense arrays (neighbour tables in candidate order, all-pairs geodesic
distances, next hops) because the environment core gathers from them in batches.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from coopvln_env.errors import DataError
from coopvln_env.graph.connectivity import (
    CONNECTIVITY_SUFFIX,
    ScanConnectivity,
    connectivity_path,
    list_scans,
    parse_scan_connectivity,
    read_connectivity_file,
)
from coopvln_env.graph.geometry import candidate_order, heading_elevation, view_of_direction

logger = logging.getLogger(__name__)

__all__ = [
    "CONNECTIVITY_SUFFIX",
    "NavGraph",
    "graph_from_connectivity",
    "list_scans",
    "load_connectivity",
    "load_connectivity_dir",
    "parse_connectivity",
]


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


def parse_connectivity(entries: object, scan: str, path: Path | str = "<memory>") -> NavGraph:
    """Build a NavGraph from the parsed JSON list of one ``{scan}_connectivity.json``."""
    return graph_from_connectivity(parse_scan_connectivity(entries, scan, path))


def graph_from_connectivity(conn: ScanConnectivity) -> NavGraph:
    """The navigation graph of a parsed file: its navigable edges, nodes in file order."""
    ids, path = conn.viewpoints, conn.path
    adj = conn.navigable
    asym = np.argwhere(adj != adj.T)
    if len(asym):
        i, j = asym[0]
        raise DataError(
            f"unobstructed is not symmetric between included viewpoints {ids[i]} and {ids[j]}",
            path=path,
            item=ids[i],
        )
    in_graph = adj.any(axis=1)
    dropped = int((conn.included & ~in_graph).sum())
    if dropped:
        logger.info(
            "%s: %d included viewpoint(s) have no included neighbour and are not graph nodes",
            conn.scan,
            dropped,
        )
    keep = np.flatnonzero(in_graph)
    if len(keep) == 0:
        raise DataError("no navigable edges between included viewpoints", path=path)
    adj = adj[np.ix_(keep, keep)]
    pos = conn.positions[keep]
    viewpoints = tuple(ids[i] for i in keep)
    tables = _neighbour_tables(adj, pos)
    dist, next_hop = _geodesics(tables["degree"], tables["neighbors"], tables["edge_lengths"], conn.scan)
    return NavGraph(
        scan=conn.scan,
        viewpoints=viewpoints,
        positions=pos,
        distances=dist,
        next_hop=next_hop,
        index={vp: i for i, vp in enumerate(viewpoints)},
        **tables,
    )


def _neighbour_tables(adj: np.ndarray, pos: np.ndarray) -> dict[str, np.ndarray]:
    """Padded per-node neighbour tables, each row in EnvDrop's candidate order."""
    m = len(pos)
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
    return {
        "degree": degree,
        "neighbors": neighbors,
        "edge_lengths": lengths,
        "point_ids": point_ids,
        "headings": headings,
        "elevations": elevations,
    }


def _geodesics(
    degree: np.ndarray, neighbors: np.ndarray, lengths: np.ndarray, scan: str
) -> tuple[np.ndarray, np.ndarray]:
    """All-pairs metre distances and next hops (``next_hop[u, g]``: u's next node toward g)."""
    m = len(degree)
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
    return dist, next_hop


def load_connectivity(path: str | Path) -> NavGraph:
    """Load one ``{scan}_connectivity.json`` file."""
    return graph_from_connectivity(read_connectivity_file(path))


def load_connectivity_dir(directory: str | Path, scans: Iterable[str] | None = None) -> dict[str, NavGraph]:
    """Load the graphs of ``scans`` (all scans in the directory by default), keyed by scan id."""
    directory = Path(directory)
    available = list_scans(directory)
    wanted = available if scans is None else list(scans)
    unknown = sorted(set(wanted) - set(available))
    if unknown:
        raise DataError(f"no connectivity file for scan(s) {unknown[:5]}", path=directory, item=unknown[0])
    return {s: load_connectivity(connectivity_path(directory, s)) for s in wanted}
