"""Navigation graphs: the loading rule, the 36-view geometry and candidate order, bad input."""

from __future__ import annotations

import json
import math

import networkx as nx
import numpy as np
import pytest

from coopvln_env.errors import DataError
from coopvln_env.graph import load_connectivity, load_connectivity_dir
from coopvln_env.graph.geometry import (
    HEADING_CENTRES,
    NUM_ELEVATIONS,
    NUM_HEADINGS,
    NUM_VIEWS,
    VIEW_HEADINGS,
    angle_features,
    candidate_order,
    start_view_index,
    view_of_direction,
    wrap_angle,
    wrap_heading,
)
from tests.helpers import write_connectivity


def test_real_graphs_match_the_community_counts(connectivity_dir):
    graphs = load_connectivity_dir(connectivity_dir)
    assert len(graphs) == 72
    assert sum(g.num_nodes for g in graphs.values()) == 8589
    assert sum(g.num_edges for g in graphs.values()) == 17563
    deg = np.concatenate([g.degree for g in graphs.values()])
    assert deg.max() == 13 and abs(deg.mean() - 4.09) < 0.005
    assert all(np.isfinite(g.distances).all() for g in graphs.values())  # every scan is connected


def test_view_indices_and_candidate_order_by_hand(connectivity_dir):
    """17DRP5sb8fy, viewpoint 10c252c9...: three neighbours; values worked out by hand from the poses.

    Neighbour displacements (dx, dy, dz): 77a1a119 (1.1551, 0.0200, -0.0016) -> heading 89.0deg, level:
    view 12 + round(89/30) = 15; 0f37bd07 (-0.9331, -0.0688, -0.0076) -> 265.8deg -> 12 + 9 = 21;
    6800f98e (-0.8961, 0.6464, -0.8478) -> 305.8deg, elevation -37.5deg (looking down) -> 0 + 10 = 10.
    First view listing each (|rel heading| <= 40deg in views 0-11): 2 (60deg), 8 (240deg), 9 (270deg).
    """
    g = load_connectivity(connectivity_dir / "17DRP5sb8fy_connectivity.json")
    i = g.node("10c252c90fa24ef3b698c6f54d984c5c")
    nbrs = [g.viewpoints[j] for j in g.neighbours_of(i)]
    assert [v[:8] for v in nbrs] == ["77a1a119", "0f37bd07", "6800f98e"]
    assert g.point_ids[i, :3].tolist() == [15, 21, 10]
    assert math.degrees(g.headings[i, 0]) == pytest.approx(89.007, abs=1e-3)
    assert math.degrees(g.elevations[i, 2]) == pytest.approx(-37.500, abs=1e-3)
    assert g.edge_lengths[i, 0] == pytest.approx(math.sqrt(1.1551**2 + 0.02**2 + 0.0016**2), abs=1e-3)


def test_view_rule_edges():
    # Heading 0 faces +y; +x is heading 90deg (clockwise seen from above).
    assert view_of_direction(0.0, 0.0) == 12
    assert view_of_direction(math.pi / 2, 0.0) == 15
    assert view_of_direction(math.radians(350), 0.0) == 12  # wraps to the first heading
    assert view_of_direction(math.radians(100), math.radians(20)) == 24 + 3
    assert view_of_direction(math.radians(100), math.radians(-20)) == 3
    assert start_view_index(math.radians(44)) == 12 + 1
    assert start_view_index(math.radians(46)) == 12 + 2
    assert start_view_index(math.radians(359)) == 12
    order = candidate_order(np.radians([200.0, 10.0, 95.0]), np.zeros(3))
    assert order.tolist() == [1, 2, 0]
    f = angle_features(np.array([0.0]), np.array([0.0]), 8)
    assert f.dtype == np.float32 and f.tolist() == [[0.0, 1.0, 0.0, 1.0] * 2]


def test_networkx_view_and_geodesics(connectivity_dir):
    g = load_connectivity(connectivity_dir / "8194nk5LbLH_connectivity.json")
    nxg = g.to_networkx()
    assert nxg.number_of_nodes() == g.num_nodes and nxg.number_of_edges() == g.num_edges
    ref = dict(nx.single_source_dijkstra_path_length(nxg, g.viewpoints[0]))
    assert max(abs(ref[v] - g.distances[0, g.node(v)]) for v in g.viewpoints) < 1e-9
    path = g.shortest_path(g.viewpoints[0], g.viewpoints[-1])
    assert sum(g.distance(a, b) for a, b in zip(path, path[1:])) == pytest.approx(g.distances[0, -1])


def test_excluded_and_isolated_viewpoints_are_not_nodes(tmp_path):
    # vp3 is excluded (its edges are dropped); vp4 is included but its only neighbour is excluded.
    path = write_connectivity(
        tmp_path,
        "tiny",
        [(0, 0, 0), (0, 2, 0), (2, 2, 0), (4, 2, 0), (6, 2, 0)],
        [(0, 1), (1, 2), (2, 3), (3, 4)],
        included=[True, True, True, False, True],
    )
    g = load_connectivity(path)
    assert g.viewpoints == ("vp0", "vp1", "vp2")
    assert g.distance("vp0", "vp2") == pytest.approx(4.0)
    with pytest.raises(DataError, match="unknown viewpoint 'vp4'"):
        g.node("vp4")


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda e: e[0].pop("pose"), "lacks"),
        (lambda e: e[1].__setitem__("pose", [0] * 15), "16 numbers"),
        (lambda e: e[0]["unobstructed"].pop(), "list of 3 booleans"),
        (lambda e: e[0]["unobstructed"].__setitem__(2, True), "not symmetric"),
        (lambda e: e[2].__setitem__("image_id", "vp0"), "duplicate image_id"),
        (lambda e: e[1]["pose"].__setitem__(3, float("nan")), "not finite"),
    ],
)
def test_malformed_connectivity_names_file_and_item(tmp_path, mutate, message):
    path = write_connectivity(tmp_path, "bad", [(0, 0, 0), (0, 2, 0), (2, 2, 0)], [(0, 1), (1, 2)])
    entries = json.loads(path.read_text())
    mutate(entries)
    path.write_text(json.dumps(entries))
    with pytest.raises(DataError, match=message) as err:
        load_connectivity(path)
    assert str(path) in str(err.value)


def test_missing_and_unparseable_files(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_connectivity_dir(tmp_path / "nope")
    with pytest.raises(DataError, match="no \\*_connectivity.json"):
        load_connectivity_dir(tmp_path)
    bad = tmp_path / "x_connectivity.json"
    bad.write_text("[{")
    with pytest.raises(DataError, match="malformed JSON at line 1") as err:
        load_connectivity(bad)
    assert str(bad) in str(err.value)
    write_connectivity(tmp_path / "ok", "a", [(0, 0, 0), (0, 1, 0)], [(0, 1)])
    with pytest.raises(DataError, match="no connectivity file for scan"):
        load_connectivity_dir(tmp_path / "ok", scans=["a", "zzz"])


def test_unreadable_connectivity_files_name_the_file(tmp_path):
    """Every JSON failure comes from the one reader (coopvln_env.io.read_json) as a DataError."""
    folder = tmp_path / "x_connectivity.json"
    folder.mkdir()
    with pytest.raises(DataError, match="is a directory") as err:
        load_connectivity(folder)
    assert str(folder) in str(err.value)
    obj = tmp_path / "y_connectivity.json"
    obj.write_text('{"image_id": "vp0"}')
    with pytest.raises(DataError, match="must hold a JSON list, got dict") as err:
        load_connectivity(obj)
    assert str(obj) in str(err.value)
    latin = tmp_path / "z_connectivity.json"
    latin.write_bytes(b'[{"image_id": "\xe9"}]')
    with pytest.raises(DataError, match="not UTF-8") as err:
        load_connectivity(latin)
    assert str(latin) in str(err.value)
    with pytest.raises(DataError, match="expected a file named"):
        load_connectivity(tmp_path / "graph.json")


def test_visible_rows_are_all_or_nothing(tmp_path):
    path = write_connectivity(tmp_path, "vis", [(0, 0, 0), (0, 2, 0), (2, 2, 0)], [(0, 1), (1, 2)])
    entries = json.loads(path.read_text())
    del entries[1]["visible"]
    path.write_text(json.dumps(entries))
    with pytest.raises(DataError, match="'visible' must be given for every entry or for none") as err:
        load_connectivity(path)
    assert "vp1" in str(err.value)


def test_geometry_constants_and_wrapping():
    assert NUM_VIEWS == NUM_HEADINGS * NUM_ELEVATIONS == 36
    np.testing.assert_array_equal(HEADING_CENTRES, VIEW_HEADINGS[:NUM_HEADINGS])
    assert wrap_angle(-math.pi) == math.pi and wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_heading(-math.pi / 2) == pytest.approx(3 * math.pi / 2) and wrap_heading(2 * math.pi) == 0.0
    for h in (-7.5, -1e-17, 0.0, 1.0, 6.5, 100.25):
        assert wrap_heading(h) == h % (2 * math.pi)  # bit for bit: R2R headings keep their value
