"""VLN metrics (TL NE SR OSR SPL nDTW SDTW CLS), communication metrics, R2R submission files.

Every metric is a pure function of a predicted node sequence ``P``, a reference node sequence
``R`` and the geodesic all-pairs distance matrix ``dist`` of the scan (``NavGraph.distances``,
metres). Node sequences are node indices (rows of ``dist``); :func:`viewpoint_indices` and
:func:`trajectory_metrics` are the thin wrappers for viewpoint ids. Working on indices and one
matrix keeps the hot path to a few numpy gathers, and it is what the batched env holds anyway.

Definitions follow VLN-CONVENTIONS section 4, i.e. what the HAMT/DUET evaluators compute:

- ``TL = sum_k d(p_{k-1}, p_k)``; ``NE = d(p_n, r_m)``.
- ``SR = 1[NE < 3.0]`` (strict, :data:`coopvln_env.task.SUCCESS_RADIUS_M`); ``OSR = 1[min_k d(p_k, r_m) < 3.0]``.
- ``SPL = SR * L / max(TL, L, 0.01)``. By default ``L`` is the reference length
  ``sum_k d(r_{k-1}, r_k)`` (HAMT/DUET, ``spl_form="reference"``); ``spl_form="shortest"`` gives
  the Anderson/EnvDrop form ``L = d(r_0, r_m)`` (with the same 0.01 m floor, which only matters
  for a zero-length reference). The two differ on the 8 val_unseen paths that are not shortest
  paths on the current graphs.
- ``nDTW = exp(-DTW(P, R) / (|R| * 3.0))`` with ``|R|`` the number of reference **nodes**;
  ``SDTW = SR * nDTW`` with the strict SR, as HAMT and DUET do.
- ``CLS = PC * LS`` (Jain et al. 2019) with ``PC = mean_r exp(-min_p d(r, p) / 3.0)``,
  ``EPL = PC * PL(R)``, ``LS = EPL / (EPL + |EPL - PL(P)|)`` and path lengths ``PL`` through ``d``.

Consecutive duplicate predicted viewpoints (an agent that "moves" to where it is, or a logger
that appends one entry per turn) are collapsed before DTW: they would add one extra ``d(p, r)``
term each and lower nDTW/SDTW, while every other metric is unchanged by them. The reference is
used as given (R2R reference paths never repeat a node). Rates are fractions, not percent.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from coopvln_env.errors import DataError, MetricsInputError
from coopvln_env.io import atomic_write_text, read_json
from coopvln_env.task import SUCCESS_RADIUS_M

__all__ = [
    "METRIC_KEYS",
    "SPL_LENGTH_FLOOR_M",
    "DistanceGraph",
    "EpisodeLike",
    "aggregate",
    "cls",
    "collapse_repeats",
    "communication_by_agent",
    "communication_metrics",
    "dtw",
    "episode_metrics",
    "messages_per_episode",
    "messages_per_step",
    "navigation_error",
    "ndtw",
    "oracle_success",
    "read_submission",
    "score_submission",
    "score_submission_by_episode",
    "sdtw",
    "spl",
    "success",
    "trajectory_length",
    "trajectory_metrics",
    "viewpoint_indices",
    "write_submission",
]

SPL_LENGTH_FLOOR_M = 0.01
"""Floor of the SPL denominator ``max(TL, L, 0.01)`` (HAMT/DUET), so that 0/0 cannot happen."""

METRIC_KEYS: tuple[str, ...] = ("TL", "NE", "SR", "OSR", "SPL", "nDTW", "SDTW", "CLS")
"""Keys of :func:`episode_metrics`, in reporting order."""

SplForm = Literal["reference", "shortest"]
NodeSequence = Sequence[int] | np.ndarray


class DistanceGraph(Protocol):
    """What scoring needs of a scan: the ``NavGraph`` fields ``index`` and ``distances``."""

    @property
    def index(self) -> Mapping[str, int]:
        """Viewpoint id -> node index (row of ``distances``)."""
        ...

    @property
    def distances(self) -> np.ndarray:
        """(n, n) geodesic all-pairs distances in metres."""
        ...


class EpisodeLike(Protocol):
    """What scoring needs of an episode: the ``Episode`` fields ``instr_id``, ``scan``, ``path``."""

    @property
    def instr_id(self) -> str:
        """``f"{path_id}_{j}"``."""
        ...

    @property
    def scan(self) -> str:
        """Scan id, a key of the ``graphs`` mapping."""
        ...

    @property
    def path(self) -> Sequence[str]:
        """Reference viewpoint ids, start to goal."""
        ...


# --------------------------------------------------------------------------------------------
# Node-index metrics
# --------------------------------------------------------------------------------------------


def _as_nodes(nodes: NodeSequence, dist: np.ndarray, what: str) -> np.ndarray:
    """Validate a node sequence against ``dist``; negative indices would silently wrap in numpy."""
    arr = np.asarray(nodes)
    if arr.ndim != 1 or arr.size == 0:
        raise MetricsInputError(
            f"{what} must be a non-empty 1-D sequence of node indices, got shape {arr.shape}"
        )
    if not np.issubdtype(arr.dtype, np.integer):
        raise MetricsInputError(f"{what} must hold integer node indices, got dtype {arr.dtype}")
    if dist.ndim != 2 or dist.shape[0] != dist.shape[1]:
        raise MetricsInputError(f"dist must be a square (n, n) matrix, got shape {dist.shape}")
    if arr.min() < 0 or arr.max() >= dist.shape[0]:
        raise MetricsInputError(f"{what} has node indices outside [0, {dist.shape[0]}): {arr.tolist()}")
    return arr.astype(np.intp, copy=False)


def collapse_repeats(nodes: NodeSequence) -> np.ndarray:
    """Drop consecutive duplicates, keeping the first of each run.

    DTW charges every entry of ``P``, so a viewpoint logged twice in a row would be charged
    twice; collapsing makes the DTW family depend on the route only, as in HAMT's logging
    (one entry per move).

    Args:
        nodes: Node indices (or any 1-D array).

    Returns:
        The sequence without consecutive repeats, as a new 1-D array.

    Example:
        >>> collapse_repeats([3, 3, 1, 1, 3]).tolist()
        [3, 1, 3]
    """
    arr = np.asarray(nodes)
    if arr.size == 0:
        return arr.copy()
    keep = np.ones(arr.shape[0], dtype=bool)
    keep[1:] = arr[1:] != arr[:-1]
    return arr[keep]


def _path_length(nodes: np.ndarray, dist: np.ndarray) -> float:
    return float(dist[nodes[:-1], nodes[1:]].sum()) if nodes.shape[0] > 1 else 0.0


def _dtw_from_cost(cost: np.ndarray) -> float:
    """DTW with D[0][0] = 0 and infinite borders, on a (|P|, |R|) cost matrix."""
    rows = cost.tolist()  # python floats: far faster than numpy scalars for these tiny tables
    m = len(rows[0])
    inf = math.inf
    prev = [0.0] + [inf] * m
    for row in rows:
        cur = [inf] * (m + 1)
        for j in range(1, m + 1):
            cur[j] = row[j - 1] + min(prev[j], cur[j - 1], prev[j - 1])
        prev = cur
    return prev[m]


def _cls_from_cost(cost: np.ndarray, pl_pred: float, pl_ref: float, radius: float) -> float:
    pc = float(np.exp(-cost.min(axis=0) / radius).mean())
    epl = pc * pl_ref
    denom = epl + abs(epl - pl_pred)
    # denom == 0 only when the reference has length 0 and so has the prediction: a perfect match.
    ls = epl / denom if denom > 0.0 else 1.0
    return pc * ls


def _reference_length(ref: np.ndarray, dist: np.ndarray, spl_form: SplForm) -> float:
    if spl_form == "reference":
        return _path_length(ref, dist)
    if spl_form == "shortest":
        return float(dist[ref[0], ref[-1]])
    raise MetricsInputError(
        f"spl_form must be 'reference' (HAMT/DUET) or 'shortest' (Anderson), got {spl_form!r}"
    )


def trajectory_length(pred: NodeSequence, dist: np.ndarray) -> float:
    """TL: sum of geodesic distances between consecutive predicted nodes, in metres.

    Any pair is accepted (through ``dist``), as in EnvDrop/HAMT/DUET, so a DUET-style jump
    counts its shortest-path length.
    """
    return _path_length(_as_nodes(pred, dist, "pred"), dist)


def navigation_error(pred: NodeSequence, ref: NodeSequence, dist: np.ndarray) -> float:
    """NE: geodesic distance from the final predicted node to the goal ``ref[-1]``, in metres."""
    p = _as_nodes(pred, dist, "pred")
    r = _as_nodes(ref, dist, "ref")
    return float(dist[p[-1], r[-1]])


def success(
    pred: NodeSequence, ref: NodeSequence, dist: np.ndarray, *, radius: float = SUCCESS_RADIUS_M
) -> float:
    """SR for one episode: 1.0 if ``NE < radius`` (strict, as every R2R evaluator), else 0.0."""
    return float(navigation_error(pred, ref, dist) < radius)


def oracle_success(
    pred: NodeSequence, ref: NodeSequence, dist: np.ndarray, *, radius: float = SUCCESS_RADIUS_M
) -> float:
    """OSR for one episode: 1.0 if any predicted node is strictly within ``radius`` of the goal."""
    p = _as_nodes(pred, dist, "pred")
    r = _as_nodes(ref, dist, "ref")
    return float(dist[p, r[-1]].min() < radius)


def spl(
    pred: NodeSequence,
    ref: NodeSequence,
    dist: np.ndarray,
    *,
    spl_form: SplForm = "reference",
    radius: float = SUCCESS_RADIUS_M,
) -> float:
    """SPL for one episode: ``SR * L / max(TL, L, 0.01)``.

    Args:
        pred: Predicted node indices, starting at the start node.
        ref: Reference node indices.
        dist: (n, n) geodesic distances.
        spl_form: ``"reference"`` (default, HAMT/DUET): ``L`` = sum of the reference's edge
            distances. ``"shortest"`` (Anderson/EnvDrop): ``L = d(r_0, r_m)``. They differ only
            where the reference is not a shortest path (8 val_unseen paths).
        radius: Success radius in metres.

    Returns:
        SPL in [0, 1].
    """
    p = _as_nodes(pred, dist, "pred")
    r = _as_nodes(ref, dist, "ref")
    length = _reference_length(r, dist, spl_form)
    if not dist[p[-1], r[-1]] < radius:
        return 0.0
    return length / max(_path_length(p, dist), length, SPL_LENGTH_FLOOR_M)


def dtw(pred: NodeSequence, ref: NodeSequence, dist: np.ndarray) -> float:
    """Dynamic-time-warping cost of ``pred`` against ``ref`` with geodesic costs, in metres.

    Consecutive duplicates of ``pred`` are collapsed first (see the module docstring).
    """
    p = collapse_repeats(_as_nodes(pred, dist, "pred"))
    r = _as_nodes(ref, dist, "ref")
    return _dtw_from_cost(dist[np.ix_(p, r)])


def ndtw(
    pred: NodeSequence, ref: NodeSequence, dist: np.ndarray, *, radius: float = SUCCESS_RADIUS_M
) -> float:
    """nDTW = ``exp(-DTW / (|R| * radius))``, ``|R|`` = number of reference nodes (not metres)."""
    r = _as_nodes(ref, dist, "ref")
    return math.exp(-dtw(pred, r, dist) / (r.shape[0] * radius))


def sdtw(
    pred: NodeSequence, ref: NodeSequence, dist: np.ndarray, *, radius: float = SUCCESS_RADIUS_M
) -> float:
    """SDTW = strict SR * nDTW (HAMT/DUET; google-research's ``<=`` differs only on ties)."""
    return success(pred, ref, dist, radius=radius) * ndtw(pred, ref, dist, radius=radius)


def cls(
    pred: NodeSequence, ref: NodeSequence, dist: np.ndarray, *, radius: float = SUCCESS_RADIUS_M
) -> float:
    """Coverage weighted by Length Score (Jain et al. 2019), path lengths through ``dist``.

    Note the argument order ``(pred, ref)``: google-research's ``cls(reference, prediction)``
    doctests have the opposite order. Duplicates do not change CLS.
    """
    p = _as_nodes(pred, dist, "pred")
    r = _as_nodes(ref, dist, "ref")
    return _cls_from_cost(dist[np.ix_(p, r)], _path_length(p, dist), _path_length(r, dist), radius)


def episode_metrics(
    pred: NodeSequence,
    ref: NodeSequence,
    dist: np.ndarray,
    *,
    spl_form: SplForm = "reference",
    radius: float = SUCCESS_RADIUS_M,
) -> dict[str, float]:
    """All eight metrics of one episode, sharing one gather of the (|P|, |R|) cost block.

    Args:
        pred: Predicted node indices, one per viewpoint reached, starting at the start node;
            the last one is where the agent stopped (or was cut off).
        ref: Reference node indices, start to goal.
        dist: (n, n) geodesic all-pairs distances of the scan, metres.
        spl_form: Which ``L`` SPL uses; see :func:`spl`.
        radius: Success radius ``d_th`` in metres.

    Returns:
        ``{"TL", "NE", "SR", "OSR", "SPL", "nDTW", "SDTW", "CLS"}`` as python floats; TL and NE
        in metres, the rest fractions in [0, 1].

    Example:
        >>> d = np.array([[0.0, 4.0], [4.0, 0.0]])
        >>> m = episode_metrics([0, 1], [0, 1], d)
        >>> m["SR"], m["SPL"], m["nDTW"], m["CLS"]
        (1.0, 1.0, 1.0, 1.0)
    """
    p = collapse_repeats(_as_nodes(pred, dist, "pred"))
    r = _as_nodes(ref, dist, "ref")
    cost = dist[np.ix_(p, r)]
    tl = _path_length(p, dist)
    pl_ref = _path_length(r, dist)
    ne = float(cost[-1, -1])
    sr = float(ne < radius)
    osr = float(cost[:, -1].min() < radius)
    length = pl_ref if spl_form == "reference" else _reference_length(r, dist, spl_form)
    spl_value = sr * length / max(tl, length, SPL_LENGTH_FLOOR_M)
    ndtw_value = math.exp(-_dtw_from_cost(cost) / (r.shape[0] * radius))
    return {
        "TL": tl,
        "NE": ne,
        "SR": sr,
        "OSR": osr,
        "SPL": spl_value,
        "nDTW": ndtw_value,
        "SDTW": sr * ndtw_value,
        "CLS": _cls_from_cost(cost, tl, pl_ref, radius),
    }


def aggregate(rows: Iterable[Mapping[str, float]]) -> dict[str, float]:
    """Average per-episode metric dicts over instructions (the R2R convention).

    Args:
        rows: One dict per instruction, all with the same keys (e.g. :func:`episode_metrics`).

    Returns:
        The mean of every key, in the key order of the first row.

    Raises:
        MetricsInputError: No rows, or rows with different keys (a silent partial mean would be wrong).
    """
    rows = list(rows)
    if not rows:
        raise MetricsInputError("aggregate() needs at least one episode")
    keys = list(rows[0])
    for k, row in enumerate(rows):
        if set(row) != set(keys):
            raise MetricsInputError(f"row {k} has keys {sorted(row)}, expected {sorted(keys)}")
    table = np.array([[float(row[key]) for key in keys] for row in rows], dtype=np.float64)
    return dict(zip(keys, (float(v) for v in table.mean(axis=0)), strict=True))


# --------------------------------------------------------------------------------------------
# Communication metrics
# --------------------------------------------------------------------------------------------


def _as_counts(values: Sequence[int] | np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1 or arr.size == 0:
        raise MetricsInputError(
            f"{what} must be a non-empty 1-D sequence (one count per episode), got shape {arr.shape}"
        )
    if not np.issubdtype(arr.dtype, np.integer) and not np.array_equal(arr, np.round(arr)):
        raise MetricsInputError(f"{what} must hold whole counts, got {arr.tolist()}")
    if (arr < 0).any():
        raise MetricsInputError(f"{what} must be non-negative, got {arr.tolist()}")
    return arr.astype(np.int64)


def messages_per_episode(transmissions: Sequence[int] | np.ndarray) -> float:
    """Mean number of transmissions per episode (to set against the budget B).

    Args:
        transmissions: Messages sent in each episode (by one agent, or by the team: the
            caller decides and says so in the metric name).
    """
    return float(_as_counts(transmissions, "transmissions").mean())


def messages_per_step(transmissions: Sequence[int] | np.ndarray, steps: Sequence[int] | np.ndarray) -> float:
    """Pooled transmission rate: total messages / total steps over all episodes.

    Pooling (rather than averaging per-episode rates) is the fraction of step slots that carried
    a message, and it stays defined for episodes with zero steps.

    Args:
        transmissions: Messages sent in each episode.
        steps: Steps taken in each episode, counted the same way as the transmissions (e.g.
            actions of the same agent, STOP included).

    Raises:
        MetricsInputError: Mismatched lengths, or messages sent with zero steps in total.
    """
    tx = _as_counts(transmissions, "transmissions")
    st = _as_counts(steps, "steps")
    if tx.shape != st.shape:
        raise MetricsInputError(f"got {tx.shape[0]} transmission counts but {st.shape[0]} step counts")
    total_steps = int(st.sum())
    if total_steps == 0:
        if tx.sum() > 0:
            raise MetricsInputError("transmissions were counted but the episodes have zero steps in total")
        return 0.0
    return float(tx.sum()) / total_steps


def communication_metrics(
    transmissions: Sequence[int] | np.ndarray, steps: Sequence[int] | np.ndarray
) -> dict[str, float]:
    """``{"messages_per_episode", "messages_per_step"}``; see the two functions of those names."""
    return {
        "messages_per_episode": messages_per_episode(transmissions),
        "messages_per_step": messages_per_step(transmissions, steps),
    }


def communication_by_agent(
    transmissions: np.ndarray, steps: np.ndarray, agents: Sequence[str]
) -> dict[str, Any]:
    """The communication block of an evaluation, per agent: what ``coopvln eval`` reports.

    Args:
        transmissions: (P, N) messages each agent sent in each episode.
        steps: (P, N) steps each agent took in each episode (STOP included).
        agents: the N agent ids, in column order.

    Returns:
        ``{"total": int, "per_episode": {agent: messages_per_episode},
        "per_step": {agent: messages_per_step}}``.
    """
    tx, st = np.asarray(transmissions), np.asarray(steps)
    shape = (tx.shape[0], len(agents)) if tx.ndim == 2 else None
    if shape is None or tx.shape != shape or st.shape != shape:
        raise MetricsInputError(
            f"transmissions and steps must both be (episodes, {len(agents)}) arrays, got {tx.shape} and {st.shape}"
        )
    return {
        "total": int(_as_counts(tx.reshape(-1), "transmissions").sum()),
        "per_episode": {a: messages_per_episode(tx[:, i]) for i, a in enumerate(agents)},
        "per_step": {a: messages_per_step(tx[:, i], st[:, i]) for i, a in enumerate(agents)},
    }


# --------------------------------------------------------------------------------------------
# Viewpoint-id wrappers
# --------------------------------------------------------------------------------------------


def viewpoint_indices(
    viewpoints: Iterable[str],
    index: Mapping[str, int],
    *,
    path: object | None = None,
    item: object | None = None,
) -> np.ndarray:
    """Map viewpoint ids to node indices.

    Args:
        viewpoints: Viewpoint ids.
        index: ``NavGraph.index``.
        path: File to name in the error, if the ids came from one.
        item: Item to name in the error (e.g. the instr_id).

    Raises:
        DataError: A viewpoint is not a node of the graph; names its position.
    """
    out = []
    for k, vp in enumerate(viewpoints):
        try:
            out.append(index[vp])
        except (KeyError, TypeError):
            where = f"{item}, position {k}" if item is not None else f"position {k}"
            raise DataError(
                f"unknown viewpoint {vp!r}: not a node of the scan's graph", path=path, item=where
            ) from None
    return np.asarray(out, dtype=np.intp)


def trajectory_metrics(
    pred_viewpoints: Sequence[str],
    ref_viewpoints: Sequence[str],
    graph: DistanceGraph,
    *,
    spl_form: SplForm = "reference",
    radius: float = SUCCESS_RADIUS_M,
) -> dict[str, float]:
    """:func:`episode_metrics` for viewpoint ids on one scan's graph."""
    pred = viewpoint_indices(pred_viewpoints, graph.index, item="prediction")
    ref = viewpoint_indices(ref_viewpoints, graph.index, item="reference")
    return episode_metrics(pred, ref, np.asarray(graph.distances), spl_form=spl_form, radius=radius)


# --------------------------------------------------------------------------------------------
# R2R submission files
# --------------------------------------------------------------------------------------------


def _check_entry(entry: Any, k: int, path: object | None) -> tuple[str, list[str]]:
    """Validate one submission entry; return its instr_id and viewpoint ids."""
    if not isinstance(entry, Mapping):
        raise DataError(
            f"submission entries must be objects, got {type(entry).__name__}", path=path, item=f"entry {k}"
        )
    instr_id = entry.get("instr_id")
    if not isinstance(instr_id, str):
        raise DataError(f"'instr_id' must be a string, got {instr_id!r}", path=path, item=f"entry {k}")
    traj = entry.get("trajectory")
    if not isinstance(traj, (list, tuple)) or not traj:
        raise DataError(
            "'trajectory' must be a non-empty list of [viewpoint, heading, elevation]",
            path=path,
            item=instr_id,
        )
    vps = []
    for t, point in enumerate(traj):
        if not isinstance(point, (list, tuple)) or not point or not isinstance(point[0], str):
            raise DataError(
                f"trajectory[{t}] must be [viewpoint_id, heading, elevation], got {point!r}",
                path=path,
                item=instr_id,
            )
        vps.append(point[0])
    return instr_id, vps


def write_submission(path: str | os.PathLike[str], trajectories: Iterable[Mapping[str, Any]]) -> Path:
    """Write trajectories in the R2R submission format, atomically.

    The format is ``[{"instr_id": str, "trajectory": [[viewpoint_id, heading, elevation], ...]}]``,
    which every R2R evaluator reads, so any run can be re-scored offline with
    :func:`score_submission`. One file holds one agent's trajectories; a multi-agent run writes
    one file per agent id.

    Args:
        path: Destination file; missing parent directories are created.
        trajectories: Entries as above; headings and elevations may be numpy scalars.

    Returns:
        The path written.

    Raises:
        DataError: An entry is malformed or an instr_id repeats (names the entry).
    """
    path = Path(path)
    out: list[dict[str, Any]] = []
    seen: set[str] = set()
    for k, entry in enumerate(trajectories):
        instr_id, _ = _check_entry(entry, k, path)
        if instr_id in seen:
            raise DataError("instr_id appears twice in the submission", path=path, item=instr_id)
        seen.add(instr_id)
        points = []
        for t, point in enumerate(entry["trajectory"]):
            if len(point) != 3:
                raise DataError(
                    f"trajectory[{t}] must be [viewpoint_id, heading, elevation], got {point!r}",
                    path=path,
                    item=instr_id,
                )
            points.append([point[0], float(point[1]), float(point[2])])
        out.append({"instr_id": instr_id, "trajectory": points})
    atomic_write_text(path, json.dumps(out))
    return path


def read_submission(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read and validate an R2R submission file.

    Only the viewpoint of each trajectory point is checked (headings are not scored), so files
    written by other R2R codebases are accepted.

    Raises:
        DataError: The file is missing, is not valid JSON, is not a list of entries, or an entry
            is malformed; the message names the file (and the entry).
    """
    path = Path(path)
    data = read_json(path, "submission file", expect=list)
    for k, entry in enumerate(data):
        _check_entry(entry, k, path)
    return data


def score_submission_by_episode(
    submission: str | os.PathLike[str] | Sequence[Mapping[str, Any]],
    episodes: Sequence[EpisodeLike],
    graphs: Mapping[str, DistanceGraph],
    *,
    spl_form: SplForm = "reference",
    radius: float = SUCCESS_RADIUS_M,
) -> dict[str, dict[str, float]]:
    """Score a submission offline, one metrics dict per instruction.

    The file must cover the split exactly: a missing episode would inflate the mean, and an
    unknown one means the wrong split or the wrong file. Each trajectory must start at
    ``episode.path[0]``; for agents that start elsewhere (e.g. agent_1 on the second half of a
    path) pass episode objects whose ``path`` is that agent's reference sub-path.

    Args:
        submission: A submission file, or its already-parsed list of entries.
        episodes: The split: objects with ``instr_id``, ``scan`` and ``path``.
        graphs: Scan id -> object with ``index`` and ``distances`` (a ``NavGraph``).
        spl_form: Which ``L`` SPL uses; see :func:`spl`.
        radius: Success radius in metres.

    Returns:
        instr_id -> :func:`episode_metrics` dict, in the order of ``episodes``.

    Raises:
        DataError: Malformed file or entry, a repeated or unknown instr_id, an episode of the
            split without a trajectory, an unknown viewpoint, a trajectory that does not start at
            the episode's start, or a scan missing from ``graphs``.
    """
    src, predicted = _predicted_paths(submission)
    by_id = _match_episodes(predicted, episodes, src)
    results: dict[str, dict[str, float]] = {}
    for instr_id, ep in by_id.items():
        graph = graphs.get(ep.scan)
        if graph is None:
            raise DataError(f"scan {ep.scan!r} of the episode has no graph", path=src, item=instr_id)
        vps = predicted[instr_id]
        if len(ep.path) == 0:
            raise DataError("episode has an empty reference path", path=src, item=instr_id)
        if vps[0] != ep.path[0]:
            raise DataError(
                f"trajectory starts at {vps[0]!r}, not at the episode's start viewpoint {ep.path[0]!r}",
                path=src,
                item=instr_id,
            )
        pred = viewpoint_indices(vps, graph.index, path=src, item=f"{instr_id} (scan {ep.scan}) trajectory")
        ref = viewpoint_indices(
            ep.path, graph.index, path=src, item=f"{instr_id} (scan {ep.scan}) reference path"
        )
        _check_walkable(pred, graph, src, instr_id)
        results[instr_id] = episode_metrics(
            pred, ref, np.asarray(graph.distances), spl_form=spl_form, radius=radius
        )
    return results


def _check_walkable(pred: Sequence[int], graph: DistanceGraph, src: object, instr_id: str) -> None:
    """Each move of a trajectory must follow an edge: a teleport would be scored as a short walk.

    Graphs that do not expose their edges (``neighbours_of``, as ``NavGraph`` does) are not checked.
    """
    neighbours_of = getattr(graph, "neighbours_of", None)
    if neighbours_of is None:
        return
    for a, b in zip(pred, pred[1:]):
        if a != b and b not in neighbours_of(a):
            ids = getattr(graph, "viewpoints", None) or [str(i) for i in range(max(a, b) + 1)]
            raise DataError(
                f"trajectory jumps from {ids[a]} to {ids[b]}, which are not adjacent",
                path=src,
                item=instr_id,
            )


def _predicted_paths(
    submission: str | os.PathLike[str] | Sequence[Mapping[str, Any]],
) -> tuple[object | None, dict[str, list[str]]]:
    """(the file, or None for parsed entries; instr_id -> predicted viewpoints), each id once."""
    if isinstance(submission, (str, os.PathLike)):
        src: object | None = Path(submission)
        entries: Sequence[Mapping[str, Any]] = read_submission(submission)
    else:
        src = None
        entries = submission
        if not isinstance(entries, Sequence):
            raise DataError(f"a submission must be a list of entries, got {type(entries).__name__}")
    predicted: dict[str, list[str]] = {}
    for k, entry in enumerate(entries):
        instr_id, vps = _check_entry(entry, k, src)
        if instr_id in predicted:
            raise DataError("instr_id appears twice in the submission", path=src, item=instr_id)
        predicted[instr_id] = vps
    return src, predicted


def _match_episodes(
    predicted: Mapping[str, list[str]], episodes: Sequence[EpisodeLike], src: object | None
) -> dict[str, EpisodeLike]:
    """The split by instr_id, once the submission is known to cover exactly its episodes."""
    by_id: dict[str, EpisodeLike] = {}
    for ep in episodes:
        if ep.instr_id in by_id:
            raise MetricsInputError(f"episodes list has instr_id {ep.instr_id!r} twice")
        by_id[ep.instr_id] = ep
    unknown = [i for i in predicted if i not in by_id]
    if unknown:
        raise DataError(
            f"{len(unknown)} instr_id(s) of the submission are not episodes of the split being scored "
            f"(first: {unknown[0]!r}); wrong split or wrong file?",
            path=src,
            item=unknown[0],
        )
    missing = [i for i in by_id if i not in predicted]
    if missing:
        raise DataError(
            f"{len(missing)} of {len(by_id)} episodes of the split have no trajectory "
            f"(first: {missing[0]!r})",
            path=src,
            item=missing[0],
        )
    return by_id


def score_submission(
    submission: str | os.PathLike[str] | Sequence[Mapping[str, Any]],
    episodes: Sequence[EpisodeLike],
    graphs: Mapping[str, DistanceGraph],
    *,
    spl_form: SplForm = "reference",
    radius: float = SUCCESS_RADIUS_M,
) -> dict[str, float]:
    """Score a submission offline: the eight metrics averaged over the split's instructions.

    See :func:`score_submission_by_episode` for the arguments and the errors.

    Raises:
        MetricsInputError: ``episodes`` is empty.
    """
    per_episode = score_submission_by_episode(submission, episodes, graphs, spl_form=spl_form, radius=radius)
    return aggregate(per_episode.values())
