"""Reference paths: weighted shortest paths between sampled start/goal pairs, as in R2R.

R2R paths are shortest paths of 4-7 viewpoints whose ends are 5-25 m apart; here every
(start, goal) pair that meets the configured limits is a candidate, the number of viewpoints is
drawn to match R2R's histogram, and pairs that cross rooms are preferred (R2R paths almost always
leave the start room).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from coopvln_env.graph.geometry import FULL_TURN_RAD, wrap_heading

logger = logging.getLogger(__name__)

#: R2R train path lengths in viewpoints (4: 8, 5: 1655, 6: 1325, 7: 1687), smoothed a little.
R2R_LENGTH_WEIGHTS = {4: 0.03, 5: 0.33, 6: 0.29, 7: 0.35}


@dataclass(frozen=True)
class HouseGraph:
    """The navigation graph of a house as the loaders build it (included viewpoints only).

    Attributes:
        nodes: (m,) house viewpoint index of each graph node, ascending.
        distances: (m, m) geodesic metres (Dijkstra on 3-D edge lengths).
        predecessors: (m, m) scipy predecessor matrix (-9999 where none).
        hops: (m, m) edges on the weighted shortest path.
    """

    nodes: np.ndarray
    distances: np.ndarray
    predecessors: np.ndarray
    hops: np.ndarray

    def path(self, s: int, g: int) -> list[int]:
        """Graph-node indices of the shortest path from s to g (inclusive)."""
        out = [g]
        while out[-1] != s:
            out.append(int(self.predecessors[s, out[-1]]))
        return out[::-1]


def house_graph(positions: np.ndarray, edges: np.ndarray, included: np.ndarray) -> HouseGraph:
    """Builds the loader's graph: edges between included viewpoints, weight = 3-D distance."""
    keep = included[edges[:, 0]] & included[edges[:, 1]]
    e = edges[keep]
    nodes = np.unique(e)
    local = np.searchsorted(nodes, e)
    w = np.linalg.norm(positions[e[:, 0]] - positions[e[:, 1]], axis=1)
    m = len(nodes)
    adj = coo_matrix((np.maximum(w, 1e-9), (local[:, 0], local[:, 1])), shape=(m, m)).tocsr()
    dist, pred = dijkstra(adj, directed=False, return_predecessors=True)
    hops = np.where(np.eye(m, dtype=bool), 0, -1)
    rows = np.arange(m)[:, None]
    for _ in range(m):
        safe = np.where(pred < 0, 0, pred)
        parent = hops[rows, safe]
        todo = (hops < 0) & (pred >= 0) & (parent >= 0)
        if not todo.any():
            break
        hops[todo] = parent[todo] + 1
    return HouseGraph(nodes, dist, pred, hops)


def sample_paths(
    rng: np.random.Generator,
    graph: HouseGraph,
    node_room: np.ndarray,
    counts: list[int],
    min_viewpoints: int,
    max_viewpoints: int,
    min_distance: float,
    max_distance: float,
) -> list[list[list[int]]]:
    """Draws disjoint groups of reference paths from one house.

    Args:
        rng: The house's path stream.
        graph: Its navigation graph.
        node_room: (m,) room index of each graph node (to prefer paths that change rooms).
        counts: How many paths each group needs (e.g. [train, val_seen]); no start/goal pair
            (in either direction) is shared between or within groups.
        min_viewpoints, max_viewpoints: Path length limits in viewpoints.
        min_distance, max_distance: Start-goal geodesic distance limits in metres.

    Returns:
        Per group, a list of paths as house viewpoint indices. A group is shorter than asked
        when the house has too few valid pairs (logged).
    """
    n_vp = graph.hops + 1
    valid = (
        (graph.distances >= min_distance)
        & (graph.distances <= max_distance)
        & (n_vp >= min_viewpoints)
        & (n_vp <= max_viewpoints)
        & (graph.hops > 0)
    )
    starts, goals = np.nonzero(valid)
    prefer = np.where(node_room[starts] != node_room[goals], 4.0, 1.0)
    weights_by_len = {L: R2R_LENGTH_WEIGHTS.get(L, 0.25) for L in range(min_viewpoints, max_viewpoints + 1)}
    total = sum(counts)
    picked = _draw_pairs(
        rng, starts, goals, n_vp[starts, goals], prefer, weights_by_len, len(graph.nodes), total
    )
    if len(picked) < total:
        logger.warning("house has only %d valid start/goal pairs, %d paths asked", len(picked), total)
    # Draws are exchangeable, so consecutive chunks give every group the same mix of lengths.
    groups: list[list[list[int]]] = []
    cursor = 0
    for c in counts:
        chunk = picked[cursor : cursor + c]
        cursor += c
        groups.append(
            [[int(graph.nodes[v]) for v in graph.path(int(starts[k]), int(goals[k]))] for k in chunk]
        )
    return groups


def _draw_pairs(
    rng: np.random.Generator,
    starts: np.ndarray,
    goals: np.ndarray,
    lengths: np.ndarray,
    prefer: np.ndarray,
    weights_by_len: dict[int, float],
    n_nodes: int,
    total: int,
) -> list[int]:
    """Indices of up to `total` distinct (start, goal) pairs: a length drawn by R2R's weights,
    then a pair of that length, preferring room changes and starts not used yet. A pair's
    reverse is never drawn after it."""
    used = np.zeros(len(starts), dtype=bool)
    start_uses = np.zeros(n_nodes)
    pair_index = {(int(s), int(g)): k for k, (s, g) in enumerate(zip(starts, goals))}
    picked: list[int] = []
    for _ in range(total):
        free = ~used
        if not free.any():
            break
        present = [int(L) for L in np.unique(lengths[free])]
        p_len = np.array([weights_by_len[L] for L in present])
        want = present[int(rng.choice(len(present), p=p_len / p_len.sum()))]
        pool = np.nonzero(free & (lengths == want))[0]
        w = prefer[pool] / (1.0 + start_uses[starts[pool]])
        k = int(pool[int(rng.choice(len(pool), p=w / w.sum()))])
        used[k] = True
        back = pair_index.get((int(goals[k]), int(starts[k])))
        if back is not None:
            used[back] = True
        start_uses[starts[k]] += 1
        picked.append(k)
    return picked


def start_heading(rng: np.random.Generator, first_edge_heading: float) -> float:
    """R2R-like start heading: facing roughly along the path, to one side, or away from it.

    Returns:
        Heading in [0, 2pi), 3 decimals like R2R.
    """
    kind = rng.choice(4, p=[0.4, 0.2, 0.2, 0.2])
    lo, hi = ((-35.0, 35.0), (-130.0, -50.0), (50.0, 130.0), (145.0, 215.0))[int(kind)]
    offset = math.radians(rng.uniform(lo, hi))  # = first edge heading - start heading
    heading = round(float(wrap_heading(first_edge_heading - offset)), 3)
    return heading if heading < FULL_TURN_RAD else 0.0
