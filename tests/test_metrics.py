"""Tests of the VLN metrics (VLN-CONVENTIONS section 4) and of R2R submission files."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from coopvln_env.errors import DataError, MetricsInputError
from coopvln_env.metrics import (
    METRIC_KEYS,
    aggregate,
    cls,
    collapse_repeats,
    communication_by_agent,
    communication_metrics,
    dtw,
    episode_metrics,
    messages_per_episode,
    messages_per_step,
    navigation_error,
    ndtw,
    oracle_success,
    read_submission,
    score_submission,
    score_submission_by_episode,
    sdtw,
    spl,
    success,
    trajectory_length,
    trajectory_metrics,
    viewpoint_indices,
    write_submission,
)
from coopvln_env.task import SUCCESS_RADIUS_M

# --------------------------------------------------------------------------------------------
# The google-research doctests on the 4x3 unit grid
# --------------------------------------------------------------------------------------------

GRID = nx.grid_graph([3, 4])  # nodes (x, y), x in 0..3, y in 0..2, unit edges
GRID_NODES = list(GRID.nodes)
GRID_INDEX = {node: k for k, node in enumerate(GRID_NODES)}
GRID_DIST = nx.floyd_warshall_numpy(GRID, nodelist=GRID_NODES)


def ix(nodes: list[tuple[int, int]]) -> list[int]:
    return [GRID_INDEX[n] for n in nodes]


P = ix([(0, 0), (1, 0), (2, 0), (3, 0)])
R = ix([(0, 0), (1, 0), (2, 1), (3, 2)])
R2 = ix([(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (3, 2)])
P_CLS = ix([(0, 0), (0, 1), (1, 1), (2, 1), (3, 1), (3, 2)])
ROW = ix([(0, 1), (1, 1), (2, 1), (3, 1)])


def test_grid_distances_are_manhattan() -> None:
    a, b = GRID_INDEX[(0, 0)], GRID_INDEX[(3, 2)]
    assert GRID_DIST[a, b] == 5.0


def test_dtw_ndtw_sdtw_doctests() -> None:
    assert dtw(P, R, GRID_DIST) == pytest.approx(3.0)
    assert ndtw(P, R, GRID_DIST) == pytest.approx(0.7788008, abs=1e-7)
    assert sdtw(P, R, GRID_DIST) == pytest.approx(0.7788008, abs=1e-7)
    assert sdtw(P[:2], R, GRID_DIST) == 0.0
    assert math.exp(-3.0 / (4 * 3.0)) == pytest.approx(0.7788008, abs=1e-7)  # |R| = 4 nodes


def test_cls_doctests() -> None:
    assert cls(R2, R2, GRID_DIST) == pytest.approx(1.0)
    assert cls(P_CLS, R2, GRID_DIST) == pytest.approx(0.8199492, abs=1e-7)
    # google-research calls cls(reference, prediction): the swapped pair gives the other value
    assert cls(R2, ROW, GRID_DIST) == pytest.approx(0.4419720, abs=1e-7)
    assert cls(ROW, R2, GRID_DIST) == pytest.approx(0.6435695, abs=1e-7)


def test_episode_metrics_match_the_single_functions() -> None:
    m = episode_metrics(P, R, GRID_DIST)
    assert list(m) == list(METRIC_KEYS)
    assert all(type(v) is float for v in m.values())
    assert m["TL"] == trajectory_length(P, GRID_DIST) == 3.0
    assert m["NE"] == navigation_error(P, R, GRID_DIST) == 2.0
    assert m["SR"] == success(P, R, GRID_DIST) == 1.0
    assert m["OSR"] == oracle_success(P, R, GRID_DIST) == 1.0
    assert m["SPL"] == pytest.approx(spl(P, R, GRID_DIST))
    assert m["SPL"] == pytest.approx(5.0 / 5.0)  # L = 1 + 2 + 2 = 5 > TL = 3
    assert m["nDTW"] == pytest.approx(ndtw(P, R, GRID_DIST))
    assert m["SDTW"] == pytest.approx(sdtw(P, R, GRID_DIST))
    assert m["CLS"] == pytest.approx(cls(P, R, GRID_DIST))


def test_success_is_strict_at_three_metres() -> None:
    line = np.abs(np.arange(5.0)[:, None] - np.arange(5.0)[None, :])  # a path graph, unit steps
    ref = [0, 1, 2, 3]
    assert SUCCESS_RADIUS_M == 3.0
    assert success([0], ref, line) == 0.0  # NE = 3.0 exactly: not a success
    assert success([0, 1], ref, line) == 1.0  # NE = 2.0
    assert oracle_success([0], ref, line) == 0.0
    assert oracle_success([0, 1, 0], ref, line) == 1.0  # passed within 3 m, stopped outside
    m = episode_metrics([0, 1, 0], ref, line)
    assert (m["SR"], m["OSR"], m["SPL"], m["SDTW"]) == (0.0, 1.0, 0.0, 0.0)


def test_never_move_edge_case_formulas() -> None:
    rng = np.random.default_rng(0)
    g = nx.connected_watts_strogatz_graph(30, 4, 0.3, seed=1)
    for u, v in g.edges:
        g.edges[u, v]["weight"] = float(rng.uniform(0.5, 4.0))
    dist = nx.floyd_warshall_numpy(g, nodelist=range(30), weight="weight")
    ref = nx.shortest_path(g, 0, 17, weight="weight")
    assert dist[ref[0], ref[-1]] >= 3.0
    m = episode_metrics([ref[0]], ref, dist)
    pc = np.mean(np.exp(-dist[ref[0], ref] / 3.0))
    assert m["TL"] == 0.0
    assert m["NE"] == pytest.approx(dist[ref[0], ref[-1]])
    assert m["SR"] == m["OSR"] == m["SPL"] == m["SDTW"] == 0.0
    assert m["nDTW"] == pytest.approx(math.exp(-dist[ref[0], ref].sum() / (3.0 * len(ref))))
    assert m["CLS"] == pytest.approx(0.5 * pc)  # LS = EPL / (EPL + EPL) = 1/2


def test_duplicates_are_collapsed_before_dtw_and_change_nothing_else() -> None:
    assert collapse_repeats([5, 5, 5, 2, 2, 5]).tolist() == [5, 2, 5]
    assert collapse_repeats(np.array([], dtype=np.int64)).tolist() == []
    dup = [P[0], P[0], P[1], P[1], P[1], P[2], P[3], P[3]]
    assert dtw(dup, R, GRID_DIST) == pytest.approx(3.0)
    assert episode_metrics(dup, R, GRID_DIST) == pytest.approx(episode_metrics(P, R, GRID_DIST))
    # without collapsing, the DTW of the duplicated sequence would be higher
    naive = np.full((len(dup) + 1, len(R) + 1), np.inf)
    naive[0, 0] = 0.0
    for i in range(1, len(dup) + 1):
        for j in range(1, len(R) + 1):
            naive[i, j] = GRID_DIST[dup[i - 1], R[j - 1]] + min(
                naive[i - 1, j], naive[i, j - 1], naive[i - 1, j - 1]
            )
    assert naive[-1, -1] > 3.0


def test_spl_forms() -> None:
    # R2 is a shortest path (length 5 = Manhattan); a detour reference is not: L_ref = 7, L_geo = 5
    detour_ref = ix([(0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (3, 2), (3, 1), (3, 2)])
    shortcut = ix([(0, 0), (1, 0), (2, 0), (3, 0), (3, 1), (3, 2)])  # TL = 5, stops at the goal
    assert spl(shortcut, detour_ref, GRID_DIST) == pytest.approx(7.0 / 7.0)  # L_ref = 7 > TL
    assert spl(shortcut, detour_ref, GRID_DIST, spl_form="shortest") == pytest.approx(5.0 / 5.0)
    longer = shortcut + ix([(2, 2), (3, 2), (2, 2), (3, 2)])  # TL = 9
    assert spl(longer, detour_ref, GRID_DIST) == pytest.approx(7.0 / 9.0)
    assert spl(longer, detour_ref, GRID_DIST, spl_form="shortest") == pytest.approx(5.0 / 9.0)
    assert episode_metrics(longer, detour_ref, GRID_DIST, spl_form="shortest")["SPL"] == pytest.approx(
        5.0 / 9.0
    )
    # zero-length reference and prediction: the 0.01 floor avoids 0/0
    assert spl([3], [3], GRID_DIST) == 0.0  # SR = 1 but L = 0: 0 / max(0, 0, 0.01)
    assert cls([3], [3], GRID_DIST) == 1.0
    with pytest.raises(ValueError, match="spl_form"):
        spl(P, R, GRID_DIST, spl_form="anderson")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="spl_form"):
        episode_metrics(P, R, GRID_DIST, spl_form="bad")  # type: ignore[arg-type]


def test_bad_node_sequences_are_rejected() -> None:
    with pytest.raises(ValueError, match="non-empty"):
        episode_metrics([], R, GRID_DIST)
    with pytest.raises(ValueError, match="outside"):
        episode_metrics([-1, 0], R, GRID_DIST)  # would silently wrap in numpy
    with pytest.raises(ValueError, match="outside"):
        episode_metrics([0], [12], GRID_DIST)
    with pytest.raises(ValueError, match="integer"):
        episode_metrics([0.0, 1.0], R, GRID_DIST)
    with pytest.raises(ValueError, match="square"):
        episode_metrics([0], [0], GRID_DIST[:3])


def test_aggregate_averages_over_instructions() -> None:
    rows = [episode_metrics(P, R, GRID_DIST), episode_metrics(P[:2], R, GRID_DIST)]
    agg = aggregate(rows)
    assert list(agg) == list(METRIC_KEYS)
    for key in METRIC_KEYS:
        assert agg[key] == pytest.approx((rows[0][key] + rows[1][key]) / 2)
    assert agg["SR"] == 0.5
    with pytest.raises(ValueError, match="at least one"):
        aggregate([])
    with pytest.raises(ValueError, match="keys"):
        aggregate([{"SR": 1.0}, {"NE": 2.0}])


def test_communication_metrics() -> None:
    assert messages_per_episode([3, 0, 1, 2]) == 1.5
    assert messages_per_step([3, 0, 1, 2], [6, 4, 5, 5]) == 6 / 20
    assert communication_metrics(np.array([1, 1]), np.array([2, 2])) == {
        "messages_per_episode": 1.0,
        "messages_per_step": 0.5,
    }
    assert messages_per_step([0, 0], [0, 0]) == 0.0
    with pytest.raises(ValueError, match="zero steps"):
        messages_per_step([1], [0])
    with pytest.raises(ValueError, match="step counts"):
        messages_per_step([1, 2], [3])
    with pytest.raises(ValueError, match="non-negative"):
        messages_per_episode([-1])
    with pytest.raises(ValueError, match="non-empty"):
        messages_per_episode([])


def test_communication_by_agent() -> None:
    """The per-agent block closed-loop evaluation reports."""
    sent = np.array([[3, 0], [1, 2]])
    steps = np.array([[6, 4], [5, 5]])
    assert communication_by_agent(sent, steps, ["agent_0", "agent_1"]) == {
        "total": 6,
        "per_episode": {"agent_0": 2.0, "agent_1": 1.0},
        "per_step": {"agent_0": 4 / 11, "agent_1": 2 / 9},
    }
    with pytest.raises(MetricsInputError, match="episodes, 3"):
        communication_by_agent(sent, steps, ["agent_0", "agent_1", "agent_2"])


# --------------------------------------------------------------------------------------------
# Submission files and offline scoring, on stand-in graphs and episodes
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StubEpisode:
    instr_id: str
    scan: str
    path: tuple[str, ...]


@dataclass(frozen=True)
class StubGraph:
    index: dict[str, int]
    distances: np.ndarray


def vp(node: tuple[int, int]) -> str:
    return f"vp{node[0]}{node[1]}"


GRID_GRAPH = StubGraph({vp(n): k for k, n in enumerate(GRID_NODES)}, GRID_DIST)
GRAPHS = {"gridscan": GRID_GRAPH}
EPISODES = [
    StubEpisode("1_0", "gridscan", tuple(vp(GRID_NODES[k]) for k in R)),
    StubEpisode("1_1", "gridscan", tuple(vp(GRID_NODES[k]) for k in R)),
    StubEpisode("2_0", "gridscan", tuple(vp(GRID_NODES[k]) for k in R2)),
]


def entry(instr_id: str, nodes: list[int]) -> dict:
    return {"instr_id": instr_id, "trajectory": [[vp(GRID_NODES[k]), 0.5, 0.0] for k in nodes]}


def good_submission() -> list[dict]:
    return [entry("1_0", P), entry("1_1", P[:2]), entry("2_0", P_CLS)]


def test_viewpoint_wrappers() -> None:
    assert viewpoint_indices(["vp00", "vp32"], GRID_GRAPH.index).tolist() == [0, 11]
    pred = [vp(GRID_NODES[k]) for k in P]
    assert trajectory_metrics(pred, EPISODES[0].path, GRID_GRAPH) == episode_metrics(P, R, GRID_DIST)
    with pytest.raises(DataError, match="unknown viewpoint 'nope'.*position 1"):
        viewpoint_indices(["vp00", "nope"], GRID_GRAPH.index)


def test_submission_round_trip_and_scores(tmp_path: Path) -> None:
    sub = good_submission()
    sub[0]["trajectory"][0][1] = np.float32(0.25)  # numpy scalars must serialise
    out = write_submission(tmp_path / "agent_0.json", sub)
    assert out == tmp_path / "agent_0.json"
    assert [p.name for p in tmp_path.iterdir()] == ["agent_0.json"]  # no temp file left behind
    back = read_submission(out)
    assert back[0]["trajectory"][0] == ["vp00", 0.25, 0.0]
    assert [e["instr_id"] for e in back] == ["1_0", "1_1", "2_0"]
    assert json.loads(out.read_text()) == back

    per = score_submission_by_episode(out, EPISODES, GRAPHS)
    assert list(per) == ["1_0", "1_1", "2_0"]
    assert per["1_0"] == episode_metrics(P, R, GRID_DIST)
    assert per["1_1"]["SDTW"] == 0.0
    assert per["2_0"]["CLS"] == pytest.approx(0.8199492, abs=1e-7)
    scores = score_submission(out, EPISODES, GRAPHS)
    assert scores == pytest.approx(aggregate(per.values()))
    assert score_submission(back, EPISODES, GRAPHS) == scores  # a parsed list scores the same
    assert score_submission(list(reversed(back)), EPISODES, GRAPHS) == pytest.approx(scores)

    write_submission(out, sub[:1])  # overwrite in place
    assert len(read_submission(out)) == 1


def test_write_submission_rejects_bad_entries(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="twice"):
        write_submission(tmp_path / "x.json", [entry("1_0", P), entry("1_0", P)])
    with pytest.raises(DataError, match="heading, elevation"):
        write_submission(tmp_path / "x.json", [{"instr_id": "1_0", "trajectory": [["vp00"]]}])
    with pytest.raises(DataError, match="instr_id"):
        write_submission(tmp_path / "x.json", [{"instr_id": 7, "trajectory": [["vp00", 0, 0]]}])
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda s: s[:2], r"1 of 3 episodes of the split have no trajectory \(first: '2_0'\)"),
        (lambda s: s + [entry("9_0", P)], r"not episodes of the split.*'9_0'"),
        (lambda s: s + [entry("1_0", P)], "appears twice"),
        (lambda s: [s[0], entry("1_1", P[1:]), s[2]], "does not start|not at the episode's start"),
        (
            lambda s: [s[0], {"instr_id": "1_1", "trajectory": [["vp00", 0, 0], ["vpXX", 0, 0]]}, s[2]],
            r"unknown viewpoint 'vpXX'.*1_1 \(scan gridscan\) trajectory, position 1",
        ),
        (lambda s: [s[0], {"instr_id": "1_1", "trajectory": []}, s[2]], "non-empty list"),
        (lambda s: [s[0], {"instr_id": "1_1", "trajectory": [[3, 0, 0]]}, s[2]], r"trajectory\[0\]"),
        (lambda s: [s[0], "1_1", s[2]], "must be objects.*entry 1"),
    ],
    ids=[
        "missing",
        "unknown-instr",
        "duplicate",
        "wrong-start",
        "unknown-vp",
        "empty",
        "bad-point",
        "not-object",
    ],
)
def test_scoring_errors(tmp_path: Path, mutate, match: str) -> None:
    sub = mutate(good_submission())
    path = tmp_path / "sub.json"
    path.write_text(json.dumps(sub))
    with pytest.raises(DataError, match=match) as err:
        score_submission(path, EPISODES, GRAPHS)
    assert err.value.path == path
    assert str(path) in str(err.value)
    with pytest.raises(DataError, match=match):
        score_submission(sub, EPISODES, GRAPHS)  # the in-memory form fails the same way


def test_scoring_error_items(tmp_path: Path) -> None:
    sub = good_submission()
    sub[1] = entry("1_1", P[1:])
    with pytest.raises(DataError) as err:
        score_submission(sub, EPISODES, GRAPHS)
    assert err.value.item == "1_1"
    with pytest.raises(DataError, match="no graph"):
        score_submission(good_submission(), EPISODES, {})
    bad_ref = [*EPISODES[:2], StubEpisode("2_0", "gridscan", ("vp00", "ghost"))]
    with pytest.raises(DataError, match="unknown viewpoint 'ghost'.*reference path"):
        score_submission(good_submission(), bad_ref, GRAPHS)


def test_malformed_and_missing_files_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('[{"instr_id": "1_0", "trajectory": [["vp00", 0, 0]]')
    with pytest.raises(DataError, match="malformed JSON") as err:
        score_submission(path, EPISODES, GRAPHS)
    assert err.value.path == path and "broken.json" in str(err.value)
    path.write_text('{"instr_id": "1_0"}')
    with pytest.raises(DataError, match="JSON list"):
        read_submission(path)
    with pytest.raises(DataError, match="not found"):
        read_submission(tmp_path / "absent.json")


# --------------------------------------------------------------------------------------------
# Real data: the never-moving agent on R2R
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RealEpisode:
    instr_id: str
    scan: str
    path: tuple[str, ...]


def load_graph_nx(connectivity_dir: Path, scan: str) -> nx.Graph:
    """Section 1: included nodes, unobstructed edges to included nodes, 3-D Euclidean weights."""
    with (connectivity_dir / f"{scan}_connectivity.json").open() as f:
        data = json.load(f)
    g = nx.Graph()
    for item in data:
        if not item["included"]:
            continue
        pos_i = np.array([item["pose"][3], item["pose"][7], item["pose"][11]])
        for j, conn in enumerate(item["unobstructed"]):
            other = data[j]
            if conn and other["included"]:
                pos_j = np.array([other["pose"][3], other["pose"][7], other["pose"][11]])
                g.add_edge(item["image_id"], other["image_id"], weight=float(np.linalg.norm(pos_i - pos_j)))
    return g


def graph_networkx(connectivity_dir: Path, scan: str) -> StubGraph:
    g = load_graph_nx(connectivity_dir, scan)
    nodes = list(g.nodes)
    index = {v: k for k, v in enumerate(nodes)}
    dist = np.full((len(nodes), len(nodes)), np.inf)
    for u, row in nx.all_pairs_dijkstra_path_length(g, weight="weight"):
        for v, d in row.items():
            dist[index[u], index[v]] = d
    return StubGraph(index, dist)


def graph_scipy(connectivity_dir: Path, scan: str) -> StubGraph:
    from scipy.sparse.csgraph import dijkstra

    g = load_graph_nx(connectivity_dir, scan)
    nodes = list(g.nodes)
    dist = dijkstra(
        nx.to_scipy_sparse_array(g, nodelist=nodes, weight="weight", format="csr"), directed=False
    )
    return StubGraph({v: k for k, v in enumerate(nodes)}, dist)


def load_episodes(r2r_dir: Path, split: str) -> list[RealEpisode]:
    with (r2r_dir / f"R2R_{split}.json").open() as f:
        items = json.load(f)
    return [
        RealEpisode(f"{it['path_id']}_{j}", it["scan"], tuple(it["path"]))
        for it in items
        for j in range(len(it["instructions"]))
    ]


def stop_submission(episodes: list[RealEpisode]) -> list[dict]:
    return [{"instr_id": e.instr_id, "trajectory": [[e.path[0], 0.0, 0.0]]} for e in episodes]


@pytest.mark.realdata
def test_stop_policy_on_a_few_real_val_unseen_scans(r2r_dir: Path, connectivity_dir: Path) -> None:
    episodes = load_episodes(r2r_dir, "val_unseen")
    by_scan: dict[str, list[RealEpisode]] = defaultdict(list)
    for e in episodes:
        by_scan[e.scan].append(e)
    scans = sorted(by_scan, key=lambda s: len(by_scan[s]))[:3]  # the smallest three: fast
    graphs = {s: graph_networkx(connectivity_dir, s) for s in scans}
    subset = [e for s in scans for e in by_scan[s]]
    assert len(subset) >= 30
    per = score_submission_by_episode(stop_submission(subset), subset, graphs)
    for e in subset:
        m = per[e.instr_id]
        d = graphs[e.scan].distances
        ref = [graphs[e.scan].index[v] for v in e.path]
        assert np.isfinite(d).all()  # every scan is one connected component
        assert m["TL"] == 0.0 and m["SR"] == m["OSR"] == m["SPL"] == m["SDTW"] == 0.0
        assert 5.0 <= m["NE"] <= 25.0  # R2R start-goal distances lie in [5.0, 25.2] m
        assert m["nDTW"] == pytest.approx(math.exp(-d[ref[0], ref].sum() / (3.0 * len(ref))))
        assert m["CLS"] == pytest.approx(0.5 * np.mean(np.exp(-d[ref[0], ref] / 3.0)))
    agg = aggregate(per.values())
    assert 7.0 < agg["NE"] < 12.0
    assert 0.1 < agg["nDTW"] < 0.4
    assert 0.1 < agg["CLS"] < 0.3
    # the scipy build used by the slow test gives the same distances
    for s in scans:
        fast = graph_scipy(connectivity_dir, s)
        assert fast.index == graphs[s].index
        np.testing.assert_allclose(fast.distances, graphs[s].distances, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.parametrize(
    ("split", "ne", "ndtw_", "cls_"),
    [("val_unseen", 9.48, 0.225, 0.182), ("val_seen", 10.18, 0.209, 0.178)],
)
def test_stop_baseline_full_split(
    r2r_dir: Path, connectivity_dir: Path, split: str, ne: float, ndtw_: float, cls_: float
) -> None:
    episodes = load_episodes(r2r_dir, split)
    graphs = {s: graph_scipy(connectivity_dir, s) for s in sorted({e.scan for e in episodes})}
    scores = score_submission(stop_submission(episodes), episodes, graphs)
    assert scores["NE"] == pytest.approx(ne, abs=0.01)
    assert scores["nDTW"] == pytest.approx(ndtw_, abs=0.002)
    assert scores["CLS"] == pytest.approx(cls_, abs=0.002)
    assert scores["SR"] == scores["OSR"] == scores["SPL"] == scores["SDTW"] == scores["TL"] == 0.0

    # the reference itself scores perfectly with HAMT/DUET's SPL; Anderson's SPL (L = d(r_0, r_m))
    # differs exactly on the val_unseen paths that are not shortest paths on the current graphs
    teacher = [{"instr_id": e.instr_id, "trajectory": [[v, 0.0, 0.0] for v in e.path]} for e in episodes]
    ref_form = score_submission_by_episode(teacher, episodes, graphs)
    geo_form = score_submission_by_episode(teacher, episodes, graphs, spl_form="shortest")
    for m in ref_form.values():
        assert m["NE"] == 0.0
        assert m["SR"] == m["OSR"] == m["SPL"] == m["nDTW"] == m["SDTW"] == m["CLS"] == 1.0
    differ = {i.split("_")[0] for i in ref_form if geo_form[i]["SPL"] < ref_form[i]["SPL"] - 1e-12}
    expected = (
        {"601", "2847", "3108", "6939", "1404", "3090", "5476", "7053"} if split == "val_unseen" else set()
    )
    assert differ == expected
