"""The navigation graph of a house: which viewpoints are joined, which are excluded.

Two viewpoints of a floor are joined when they are close and see each other (through a door if
they are in different rooms), which yields the real graph statistics (degree ~4, edges ~2 m);
the stairs join their viewpoints in a line. A few room viewpoints are then written with
`included: false`, as in the real scans, never cutting the graph apart.
"""

from __future__ import annotations

import itertools
import logging

import networkx as nx
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from coopvln_env.procedural.config import ProceduralConfig
from coopvln_env.procedural.raster import FloorRaster
from coopvln_env.procedural.viewpoints import KIND_FLIGHT, KIND_ROOM

logger = logging.getLogger(__name__)

#: Longest line of sight tested for edges.
MAX_EDGE_M = 9.0
#: Longest line of sight recorded in `visible`.
MAX_VISIBLE_M = 15.0
#: Probability of keeping a short (not diagonal) candidate edge.
_KEEP_SHORT = 0.92

Edge = tuple[int, int]


def house_edges(
    rng: np.random.Generator,
    cfg: ProceduralConfig,
    rasters: list[FloorRaster],
    xy: np.ndarray,
    level: np.ndarray,
    kind: np.ndarray,
    chains: list[list[int]],
) -> tuple[np.ndarray, np.ndarray]:
    """Edges of every floor plus the stairs, and the line-of-sight matrix.

    Returns:
        edges: (E, 2) int64, sorted pairs i < j.
        visible: (n, n) bool, sight lines within a floor and along every edge.
    """
    n = len(xy)
    edges: set[Edge] = set()
    visible = np.zeros((n, n), dtype=bool)
    for floor, raster in enumerate(rasters):
        members = np.nonzero((kind != KIND_FLIGHT) & (np.rint(level) == floor))[0]
        floor_edges, los = _floor_edges(rng, cfg, raster, xy[members])
        edges |= {(int(members[i]), int(members[j])) for i, j in floor_edges}
        visible[np.ix_(members, members)] = los
    for chain in chains:
        edges |= {(min(a, b), max(a, b)) for a, b in itertools.pairwise(chain)}
    edge_arr = np.array(sorted(edges), dtype=np.int64).reshape(-1, 2)
    visible[edge_arr[:, 0], edge_arr[:, 1]] = True
    visible[edge_arr[:, 1], edge_arr[:, 0]] = True
    np.fill_diagonal(visible, False)
    return edge_arr, visible


def exclude_viewpoints(
    rng: np.random.Generator, edges: np.ndarray, kind: np.ndarray, fraction: float
) -> np.ndarray:
    """(n,) bool `included`: about `fraction` of the room viewpoints excluded, none whose removal
    would disconnect the graph (articulation points), as in the real scans."""
    n = len(kind)
    graph = nx.Graph()
    graph.add_nodes_from(range(n))
    graph.add_edges_from(edges.tolist())
    included = np.ones(n, dtype=bool)
    for _ in range(int(rng.binomial(n, fraction))):
        blocked = set(nx.articulation_points(graph))
        options = [
            v
            for v in sorted(graph.nodes)
            if kind[v] == KIND_ROOM and v not in blocked and graph.degree(v) > 0
        ]
        if len(options) <= 2:
            break
        v = options[int(rng.integers(len(options)))]
        graph.remove_node(v)
        included[v] = False
    return included


def _floor_edges(
    rng: np.random.Generator, cfg: ProceduralConfig, raster: FloorRaster, xy: np.ndarray
) -> tuple[list[Edge], np.ndarray]:
    """Edges among the viewpoints of one floor (local indices) and their line-of-sight matrix.

    Every pair within `edge_radius` that sees each other is a candidate; the minimum spanning
    tree of the candidates is always kept (so each floor is connected), short candidates almost
    always, diagonals and long sight lines sometimes.
    """
    dist = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    los = _sight_lines(raster, xy, dist)
    cand = los & (dist <= cfg.edge_radius)
    # Zero-length edges would vanish from a sparse matrix; the tiny floor keeps them.
    weights = np.where(cand, np.maximum(dist, 1e-6), 0.0)
    forced = _join_components(weights, los, dist)
    mst = minimum_spanning_tree(coo_matrix(np.triu(weights))).tocoo()
    edges = {(min(int(i), int(j)), max(int(i), int(j))) for i, j in zip(mst.row, mst.col)} | forced
    protected = set(edges)
    ci, cj = np.nonzero(np.triu(cand, 1))
    keep_short = rng.random(len(ci)) < _KEEP_SHORT
    keep_diag = rng.random(len(ci)) < cfg.diagonal_edge_prob
    short = dist[ci, cj] <= 1.2 * cfg.viewpoint_spacing
    for k in np.nonzero(np.where(short, keep_short, keep_diag))[0]:
        edges.add((int(ci[k]), int(cj[k])))
    li, lj = np.nonzero(np.triu(los & (dist > cfg.edge_radius) & (dist <= MAX_EDGE_M), 1))
    for k in np.nonzero(rng.random(len(li)) < cfg.long_edge_prob)[0]:
        edges.add((int(li[k]), int(lj[k])))
    _cap_degree(edges, protected, dist, cfg.max_degree)
    return sorted(edges), los


def _sight_lines(raster: FloorRaster, xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(m, m) symmetric bool: pairs within `MAX_VISIBLE_M` with no wall between them."""
    m = len(xy)
    iu, ju = np.triu_indices(m, 1)
    near = dist[iu, ju] <= MAX_VISIBLE_M
    iu, ju = iu[near], ju[near]
    los = np.zeros((m, m), dtype=bool)
    if len(iu):
        clear = raster.line_of_sight(xy[iu], xy[ju])
        los[iu[clear], ju[clear]] = True
        los |= los.T
    return los


def _join_components(weights: np.ndarray, los: np.ndarray, dist: np.ndarray) -> set[Edge]:
    """Edges that join the candidate graph's pieces, shortest sight lines first (then nearest
    pairs, as a last resort); `weights` gains them, so the spanning tree spans the floor."""
    forced: set[Edge] = set()
    n_comp, labels = connected_components(coo_matrix(weights), directed=False)
    if n_comp <= 1:
        return forced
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
    return forced


def _cap_degree(edges: set[Edge], protected: set[Edge], dist: np.ndarray, max_degree: int) -> None:
    """Drops the longest unprotected edges of the viewpoints above `max_degree`, in place."""
    ordered = sorted(edges, key=lambda e: (dist[e], e))
    degree = np.zeros(len(dist), dtype=np.int64)
    for i, j in ordered:
        degree[i] += 1
        degree[j] += 1
    for e in reversed(ordered):
        i, j = e
        if (degree[i] > max_degree or degree[j] > max_degree) and e not in protected:
            edges.discard(e)
            degree[i] -= 1
            degree[j] -= 1
