"""R2R episodes: one per instruction, asymmetric pairing, validation against the graphs."""

from __future__ import annotations

import json

import pytest

from coopvln_env.data.episodes import agent_start_indices, load_r2r_split, read_r2r_items
from coopvln_env.errors import ConfigError, DataError
from coopvln_env.graph import load_connectivity_dir
from coopvln_env.stats import split_stats, summary
from tests.helpers import line_world


def test_pairing_for_two_and_three_agents():
    # T = len(path) - 1; agent k starts at floor(k*T/N).
    assert agent_start_indices(6, 2) == [0, 2]  # T = 5: the paper's midpoint floor(5/2)
    assert agent_start_indices(7, 2) == [0, 3]
    assert agent_start_indices(5, 2) == [0, 2]
    assert agent_start_indices(7, 3) == [0, 2, 4]
    assert agent_start_indices(4, 3) == [0, 1, 2]
    assert agent_start_indices(5, 1) == [0]
    with pytest.raises(ValueError):
        agent_start_indices(5, 0)


def test_one_episode_per_instruction(tmp_path):
    conn, r2r = line_world(tmp_path)
    graphs = load_connectivity_dir(conn)
    eps = load_r2r_split(r2r / "R2R_train.json", graphs)
    assert len(eps) == 9 and eps[0].split == "train"
    assert [e.instr_id for e in eps[:4]] == ["0_0", "0_1", "0_2", "1_0"]
    assert eps[0].goal == "vp4"


def test_real_splits_counts(connectivity_dir, r2r_dir):
    graphs = load_connectivity_dir(connectivity_dir)
    for split, (paths, instr) in {"val_seen": (340, 1021), "val_unseen": (783, 2349)}.items():
        eps = load_r2r_split(r2r_dir / f"R2R_{split}.json", graphs)
        assert len(eps) == instr and len({e.path_id for e in eps}) == paths


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda items: items[0].__setitem__("path", ["vp0", "vp2", "vp3"]), "not adjacent"),
        (lambda items: items[0].__setitem__("scan", "nowhere"), "unknown scan 'nowhere'"),
        (lambda items: items[0]["path"].__setitem__(1, "vp99"), "unknown viewpoint 'vp99'"),
        (lambda items: items[1].pop("instructions"), "lacks"),
        (lambda items: items[1].__setitem__("path_id", items[0]["path_id"]), "duplicate path_id"),
        (lambda items: items[0].__setitem__("instructions", []), "non-empty list"),
    ],
)
def test_bad_r2r_items_name_file_and_path(tmp_path, mutate, message):
    conn, r2r = line_world(tmp_path)
    path = r2r / "R2R_train.json"
    items = json.loads(path.read_text())
    mutate(items)
    path.write_text(json.dumps(items))
    with pytest.raises(DataError, match=message) as err:
        load_r2r_split(path, load_connectivity_dir(conn))
    assert str(path) in str(err.value)


def test_missing_and_malformed_split(tmp_path):
    conn, r2r = line_world(tmp_path)
    graphs = load_connectivity_dir(conn)
    with pytest.raises(DataError, match="not found"):
        load_r2r_split(r2r / "R2R_test.json", graphs)
    (r2r / "R2R_val_seen.json").write_text('[{"scan": ')
    with pytest.raises(DataError, match="malformed JSON"):
        load_r2r_split(r2r / "R2R_val_seen.json", graphs)


def test_split_that_is_not_a_list_or_not_a_file(tmp_path):
    conn, r2r = line_world(tmp_path)
    graphs = load_connectivity_dir(conn)
    (r2r / "R2R_obj.json").write_text('{"scan": "line"}')
    with pytest.raises(DataError, match="must hold a JSON list, got dict") as err:
        load_r2r_split(r2r / "R2R_obj.json", graphs)
    assert "R2R_obj.json" in str(err.value)
    (r2r / "R2R_dir.json").mkdir()
    with pytest.raises(DataError, match="is a directory") as err:
        load_r2r_split(r2r / "R2R_dir.json", graphs)
    assert "R2R_dir.json" in str(err.value)


def test_bad_pairing_arguments_are_package_errors():
    with pytest.raises(ConfigError, match="num_agents"):
        agent_start_indices(5, 0)
    with pytest.raises(DataError, match="at least one viewpoint"):
        agent_start_indices(0, 2)


def test_split_stats_summaries(tmp_path):
    conn, r2r = line_world(tmp_path)
    items = read_r2r_items(r2r / "R2R_train.json")
    s = split_stats(items, load_connectivity_dir(conn), percentiles=(95,))
    assert (s["paths"], s["instructions"], s["scans"]) == (3, 9, 1)
    assert s["path_viewpoints"] == {"min": 5.0, "median": 6.0, "mean": 5.6667, "p95": 6.0, "max": 6.0}
    assert s["start_goal_distance_m"]["max"] == pytest.approx(10.0)
    assert summary([]) == {} and list(summary([1, 2], (50,))) == ["min", "median", "mean", "p50", "max"]
