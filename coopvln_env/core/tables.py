"""Flat lookup tables over every node of a world, so that a step is a handful of gathers.

Global node ids run over all scans (``World.node_offset``). Per-scan square tables (geodesic
distances, teacher moves) are stored flat, one block per scan, and addressed as
``row_base[node] + local[goal]``.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from coopvln_env.data.episodes import Episode, agent_start_indices
from coopvln_env.errors import ConfigError, DataError
from coopvln_env.graph.geometry import (
    HEADING_CENTRES,
    NUM_HEADINGS,
    NUM_VIEWS,
    VIEW_ELEVATIONS,
    VIEW_HEADINGS,
    angle_features,
    start_view_index,
)
from coopvln_env.graph.navgraph import NavGraph
from coopvln_env.worlds import World, instruction_tokens


@dataclass(eq=False)
class GraphTables:
    """Static per-node arrays of a world, padded to K candidates."""

    num_nodes: int
    max_candidates: int
    neighbors: np.ndarray  # (G, K) int64 global ids; padded slots point at the node itself
    degree: np.ndarray  # (G,) int64
    point_ids: np.ndarray  # (G, K) int64 view index of each candidate; 0 when padded
    move_mask: np.ndarray  # (G, K+1) int8: real candidates and STOP
    cand_angles: np.ndarray  # (G*12, K, 4) float32 angle features per (node, agent heading); 0 when padded
    pano_angles: np.ndarray  # (12, 36, 4) float32 angle features of the 36 views per agent heading
    feature_row: (
        np.ndarray
    )  # (G,) int64 first row of the node's 36 views in the flat feature table; -1 when none
    local: np.ndarray  # (G,) int64 node index inside its scan
    row_base: np.ndarray  # (G,) int64 start of the node's row in the flat square tables
    distances: np.ndarray  # flat float64 geodesic distances, one n*n block per scan
    teacher_move: np.ndarray  # flat int8: move index of the next hop toward the goal; K at the goal


def build_graph_tables(world: World, max_candidates: int) -> GraphTables:
    """Build the flat tables of ``world`` (a :class:`coopvln_env.worlds.World`)."""
    g_total = world.num_nodes
    k = max_candidates
    neighbors = np.repeat(np.arange(g_total, dtype=np.int64)[:, None], k, axis=1)
    degree = np.zeros(g_total, dtype=np.int64)
    point_ids = np.zeros((g_total, k), dtype=np.int64)
    headings = np.zeros((g_total, k))
    elevations = np.zeros((g_total, k))
    local = np.zeros(g_total, dtype=np.int64)
    row_base = np.zeros(g_total, dtype=np.int64)
    dist_blocks, move_blocks = [], []
    block = 0
    for scan in world.scans:
        g = world.graphs[scan]
        off, n = world.node_offset[scan], g.num_nodes
        if g.max_degree > k:
            worst = int(np.argmax(g.degree))
            raise ConfigError(
                f"max_candidates={k} is smaller than the degree {g.max_degree} of viewpoint "
                f"{g.viewpoints[worst]} in scan {scan}; raise max_candidates"
            )
        sl = slice(off, off + n)
        d = g.degree.astype(np.int64)
        degree[sl] = d
        w = g.neighbors.shape[1]
        valid = g.neighbors >= 0
        nb = np.where(valid, g.neighbors + off, np.arange(off, off + n)[:, None])
        neighbors[sl, :w] = nb
        point_ids[sl, :w] = np.where(valid, g.point_ids, 0)
        headings[sl, :w] = g.headings
        elevations[sl, :w] = g.elevations
        local[sl] = np.arange(n)
        row_base[sl] = block + np.arange(n) * n
        dist_blocks.append(g.distances.ravel())
        move_blocks.append(_teacher_slots(g, k).ravel())
        block += n * n

    cand_valid = np.arange(k)[None, :] < degree[:, None]
    move_mask = np.zeros((g_total, k + 1), dtype=np.int8)
    move_mask[:, :k] = cand_valid
    move_mask[:, k] = 1
    # Candidate angle features relative to each of the 12 snapped agent headings (EnvDrop form:
    # heading relative to the agent, elevation absolute).
    theta = HEADING_CENTRES
    rel = headings[:, None, :] - theta[None, :, None]  # (G, 12, K)
    ang = angle_features(rel, np.broadcast_to(elevations[:, None, :], rel.shape), 4)
    ang[~np.broadcast_to(cand_valid[:, None, :], rel.shape)] = 0.0
    pano = angle_features(
        VIEW_HEADINGS[None, :] - theta[:, None],
        np.broadcast_to(VIEW_ELEVATIONS, (NUM_HEADINGS, NUM_VIEWS)),
        4,
    )

    return GraphTables(
        num_nodes=g_total,
        max_candidates=k,
        neighbors=neighbors,
        degree=degree,
        point_ids=point_ids,
        move_mask=move_mask,
        cand_angles=np.ascontiguousarray(ang.reshape(g_total * NUM_HEADINGS, k, 4)),
        pano_angles=np.ascontiguousarray(pano),
        feature_row=_feature_rows(world),
        local=local,
        row_base=row_base,
        distances=np.concatenate(dist_blocks),
        teacher_move=np.concatenate(move_blocks),
    )


def _teacher_slots(g: NavGraph, k: int) -> np.ndarray:
    """(n, n) int8: the candidate slot of ``next_hop[u, goal]`` in u's list; STOP (K) at the goal."""
    n = g.num_nodes
    slot = np.full((n, n), k, dtype=np.int8)
    for u in range(n):
        where = np.full(n, -1, dtype=np.int64)
        where[g.neighbors[u, : g.degree[u]]] = np.arange(g.degree[u])
        s = where[g.next_hop[u]]
        s[u] = k
        slot[u] = s
    return slot


def _feature_rows(world: World) -> np.ndarray:
    """(G,) first row of each node's 36 views in the flat feature table; -1 for nodes without features."""
    feature_row = np.full(world.num_nodes, -1, dtype=np.int64)
    if world.features is None:
        return feature_row
    for scan in world.scans:
        off = world.node_offset[scan]
        for i, vp in enumerate(world.graphs[scan].viewpoints):
            r = world.features.index.get((scan, vp))
            if r is not None:
                feature_row[off + i] = r * NUM_VIEWS
    return feature_row


@dataclass(eq=False)
class EpisodeTables:
    """Per-episode arrays of one split for N agents."""

    episodes: list[Episode]
    start_node: np.ndarray  # (P, N) int64 global ids
    start_view: np.ndarray  # (P, N) int64
    goal: np.ndarray  # (P,) int64
    path_nodes: list[np.ndarray]  # reference path as global ids, per episode
    tokens: np.ndarray  # (P, L) int64
    token_mask: np.ndarray  # (P, L) int8


PARTNER_HEADING_SEED = 20261215
"""Root of the ``partner_heading="uniform"`` draws: fixed, so a split's starts never change."""


def uniform_start_view(episode: Episode, agent: int) -> int:
    """A horizontal start view (``12 + k``) drawn uniformly, fixed per (instruction id, agent).

    Keyed by the instruction id rather than the episode's position, so reordering or filtering a
    split keeps every episode's starts; independent of the env's RNG, so a reset draws nothing.
    """
    key = zlib.crc32(episode.instr_id.encode("utf-8"))
    rng = np.random.default_rng([PARTNER_HEADING_SEED, key, agent])
    return NUM_HEADINGS + int(rng.integers(NUM_HEADINGS))


def build_episode_tables(
    world: World,
    tables: GraphTables,
    episodes: list[Episode],
    num_agents: int,
    instruction_len: int,
    partner_heading: str = "arrival",
) -> EpisodeTables:
    """Starts (asymmetric pairing), goals and encoded instructions of every episode.

    ``partner_heading`` sets where agents k >= 1 face (see `EnvConfig.partner_heading`).
    """
    if not episodes:
        raise DataError("the split holds no episodes")
    if world.vocab is None:
        raise DataError(f"world {world.name} has no vocabulary (it needs a train split)")
    p = len(episodes)
    start_node = np.zeros((p, num_agents), dtype=np.int64)
    start_view = np.zeros((p, num_agents), dtype=np.int64)
    goal = np.zeros(p, dtype=np.int64)
    paths = []
    for e, ep in enumerate(episodes):
        nodes = np.array([world.global_node(ep.scan, vp) for vp in ep.path], dtype=np.int64)
        paths.append(nodes)
        goal[e] = nodes[-1]
        for a, s in enumerate(agent_start_indices(len(nodes), num_agents)):
            start_node[e, a] = nodes[s]
            if s == 0:
                start_view[e, a] = start_view_index(ep.heading)
            elif partner_heading == "uniform":
                start_view[e, a] = uniform_start_view(ep, a)
            else:
                # A later agent faces the way the reference path arrives at its start, as if it had walked there.
                prev = nodes[s - 1]
                slot = int(np.flatnonzero(tables.neighbors[prev, : tables.degree[prev]] == nodes[s])[0])
                start_view[e, a] = tables.point_ids[prev, slot]
    tokens, mask = world.vocab.encode_tokens_batch(
        instruction_tokens(world, [ep.instruction for ep in episodes]), max_len=instruction_len
    )
    return EpisodeTables(
        episodes=episodes,
        start_node=start_node,
        start_view=start_view,
        goal=goal,
        path_nodes=paths,
        tokens=np.ascontiguousarray(tokens, dtype=np.int64),
        token_mask=np.ascontiguousarray(mask, dtype=np.int8),
    )


@dataclass(frozen=True, eq=False)
class StepTables:
    """Every look-up table a step gathers from, in one array library (built once, in numpy).

    Both cores step over the same tables: the numpy core holds these arrays, the torch core the
    same arrays moved to its device (:meth:`map`). B = E*N agents, K candidates, M = msg width.
    """

    degree: Any  # (G,) int64
    neighbors: Any  # (G*K,) int64 flat GraphTables.neighbors: the node a move to slot k reaches
    point_ids: Any  # (G*K,) int64 flat GraphTables.point_ids: the view an agent faces after it
    move_mask: Any  # (G, K+1) int8
    cand_angles: Any  # (G*12, K, 4) float32
    pano_angles: Any  # (12, 36, 4) float32
    feature_row: Any  # (G,) int64 first feature row of the node's views (0 where it has none)
    cand_rows: Any  # (G, K) int64 feature row of each candidate; the zero pad row where padded
    local: Any  # (G,) int64
    row_base: Any  # (G,) int64
    distances: Any  # flat float64 geodesic distances
    teacher_move: Any  # flat int8 (the oracle's)
    start_node: Any  # (P, N) int64
    start_view: Any  # (P, N) int64
    goal: Any  # (P,) int64
    tokens: Any  # (P, L) int64, or (P*N, L) with per-agent instructions
    token_mask: Any  # (P, L) int8, or (P*N, L)
    budget_left: Any  # (min(budget, R + max_steps) + 1, 1) float32 by transmissions used ((1, 1) without a positive budget)
    step_fraction: Any  # (max_steps + 1, 1) float32 by steps taken
    send_rows: Any  # (2, 2) int8 send mask rows, indexed by "may send now"
    talk_flag: Any  # (2, 1) int8 the talk_round observation, indexed by "in a talk round"
    inactive_mask: Any  # (K+1,) int8 move mask of a finished agent: STOP only
    partner_mask: Any  # (N, N) bool, False on the diagonal
    partner_index: Any  # (N, N-1) int64 the partners of each agent, in order
    partner_rows: Any  # (B, N-1) int64 flat slots e*N + j of the partners of each flat slot
    agent_of_slot: Any  # (B,) int64 agent n of each flat slot e*N + n
    view_offsets: Any  # (36,) int64
    zero_rows: Any  # (B,) int64 zeros (budget_left's row without a positive budget)
    reward_success: Any  # () float64
    reward_failure: Any  # () float64

    def map(self, fn: Callable[[np.ndarray], Any]) -> StepTables:
        """The same tables with ``fn`` applied to each (e.g. moved to a device)."""
        return StepTables(**{f.name: fn(getattr(self, f.name)) for f in dataclasses.fields(self)})


def build_step_tables(
    graph: GraphTables,
    episode: EpisodeTables,
    agent_instructions: tuple[np.ndarray, np.ndarray] | None,
    *,
    num_envs: int,
    num_agents: int,
    pad_row: int,
    budget: int,
    max_steps: int,
    talk_rounds: int = 0,
    success_reward: float,
    failure_reward: float,
) -> StepTables:
    """The :class:`StepTables` of a core (``budget`` -1 for unlimited; ``pad_row`` the zero feature row)."""
    k, n = graph.max_candidates, num_agents
    feature_row = np.where(graph.feature_row < 0, 0, graph.feature_row)
    if budget > 0:
        # An episode lasts at most talk_rounds + max_steps steps, one send each, so no agent uses
        # more: a larger budget never binds, and table rows past that would never be read.
        used = np.arange(min(budget, talk_rounds + max_steps) + 1)
        budget_left = ((budget - used) / budget).astype(np.float32)[:, None]
    else:
        budget_left = np.full((1, 1), 1.0 if budget < 0 else 0.0, dtype=np.float32)
    inactive = np.zeros(k + 1, dtype=np.int8)
    inactive[k] = 1
    tokens, token_mask = (
        (episode.tokens, episode.token_mask) if agent_instructions is None else agent_instructions
    )
    partner_index = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64).reshape(
        n, n - 1
    )
    return StepTables(
        degree=graph.degree,
        neighbors=graph.neighbors.reshape(-1),
        point_ids=graph.point_ids.reshape(-1),
        move_mask=graph.move_mask,
        cand_angles=graph.cand_angles,
        pano_angles=graph.pano_angles,
        feature_row=feature_row,
        cand_rows=np.where(graph.move_mask[:, :k] == 1, feature_row[:, None] + graph.point_ids, pad_row),
        local=graph.local,
        row_base=graph.row_base,
        distances=graph.distances,
        teacher_move=graph.teacher_move,
        start_node=episode.start_node,
        start_view=episode.start_view,
        goal=episode.goal,
        tokens=tokens,
        token_mask=token_mask,
        budget_left=budget_left,
        step_fraction=(np.arange(max_steps + 1) / max_steps).astype(np.float32)[:, None],
        send_rows=np.array([[1, 0], [1, 1]], dtype=np.int8),
        talk_flag=np.array([[0], [1]], dtype=np.int8),
        inactive_mask=inactive,
        partner_mask=~np.eye(n, dtype=bool),
        partner_index=partner_index,
        partner_rows=(np.arange(num_envs)[:, None, None] * n + partner_index).reshape(num_envs * n, n - 1),
        agent_of_slot=np.tile(np.arange(n), num_envs),
        view_offsets=np.arange(NUM_VIEWS),
        zero_rows=np.zeros(num_envs * n, dtype=np.int64),
        reward_success=np.array(success_reward, dtype=np.float64),
        reward_failure=np.array(failure_reward, dtype=np.float64),
    )
