"""The procedural-houses world: determinism, file formats, graph and path statistics, the
held-out test split, groundable instructions, and the atomic cache."""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import math
import os
import subprocess
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from coopvln_env.data.tokenizer import tokenize
from coopvln_env.errors import ConfigError, DataError
from coopvln_env.procedural import (
    FEATURES_FILE,
    GENERATOR_VERSION,
    INFORMATIVE_DIMS,
    OBJECT_TYPES,
    ROOM_TYPES,
    SPLITS,
    ProceduralConfig,
    build_world,
    ensure_procedural_world,
    feature_layout,
    generate_world,
    mentions,
    world_dir,
)
from coopvln_env.procedural import writer as writer_module
from coopvln_env.procedural.catalog import DIM, VISIBLE_THRESHOLD
from coopvln_env.stats import format_stats, world_stats
from coopvln_env.worlds import load_world

#: SHA-256 of the split files of the default world of seed 0 as generator version 2 wrote them
#: (before the test split existed): the committed reproduction report was made on these bytes.
SEED0_SPLIT_SHA256 = {
    "train": "a2af4432bb0d366935d68eb66956e6d6413753ac6893f34ad2d53d479e507a77",
    "val_seen": "f8b7aeee1f63ad439c839959bb49e763e3ca6cbeeaaffce61e7b3a020e1f709c",
    "val_unseen": "24fbff998c1a94937397f15a710a3b77a87e20f6e48e91ce070aeac937b47624",
}
SMALL = {
    "train_houses": 3,
    "unseen_houses": 2,
    "paths_per_house": 10,
    "val_seen_paths_per_house": 3,
    "unseen_paths_per_house": 8,
}
R2R_KEYS = {"distance", "scan", "path_id", "path", "heading", "instructions"}
CONNECTIVITY_KEYS = {"image_id", "pose", "included", "unobstructed", "visible", "height"}


def small_config(**overrides) -> ProceduralConfig:
    return ProceduralConfig(**(SMALL | {"seed": 7} | overrides))


def tiny_config() -> ProceduralConfig:
    """One house per group and a handful of paths: for tests that generate in a subprocess or twice."""
    return small_config(
        train_houses=1,
        unseen_houses=1,
        paths_per_house=4,
        val_seen_paths_per_house=1,
        unseen_paths_per_house=3,
    )


def file_digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def load_graph(path: Path) -> tuple[nx.Graph, list[dict]]:
    """The loaders' rule (VLN-CONVENTIONS section 1): neighbours = unobstructed and included."""
    data = json.loads(path.read_text())
    g = nx.Graph()
    for i, item in enumerate(data):
        if not item["included"]:
            continue
        for j, ok in enumerate(item["unobstructed"]):
            if ok and data[j]["included"]:
                assert data[j]["unobstructed"][i], f"asymmetric unobstructed {i} {j} in {path.name}"
                pi = np.array(item["pose"])[[3, 7, 11]]
                pj = np.array(data[j]["pose"])[[3, 7, 11]]
                g.add_edge(item["image_id"], data[j]["image_id"], weight=float(np.linalg.norm(pi - pj)))
    for item in data:
        if item["image_id"] in g:
            g.nodes[item["image_id"]]["position"] = np.array(item["pose"])[[3, 7, 11]]
    return g, data


@pytest.fixture(scope="module")
def world_path(tmp_path_factory) -> Path:
    """A small noise-free world, so that feature values can be checked exactly."""
    return generate_world(small_config(feature_noise=0.0), tmp_path_factory.mktemp("world") / "w")


@pytest.fixture(scope="module")
def graphs(world_path) -> dict[str, nx.Graph]:
    out = {}
    for p in sorted((world_path / "connectivity").glob("*_connectivity.json")):
        out[p.name[: -len("_connectivity.json")]], _ = load_graph(p)
    return out


@pytest.fixture(scope="module")
def splits(world_path) -> dict[str, list[dict]]:
    return {s: json.loads((world_path / "r2r" / f"R2R_{s}.json").read_text()) for s in SPLITS}


@pytest.fixture(scope="module")
def features(world_path) -> dict[str, np.ndarray]:
    with np.load(world_path / "features" / "procedural_features.npz", allow_pickle=False) as z:
        keys, data = z["keys"], z["features"]
    return {str(k): data[r] for r, k in enumerate(keys)}


# --- config -----------------------------------------------------------------------------------


def test_config_validation_and_hash():
    with pytest.raises(ConfigError):
        ProceduralConfig(feature_dim=INFORMATIVE_DIMS - 1)
    with pytest.raises(ConfigError):
        ProceduralConfig(min_floors=3, max_floors=2)
    with pytest.raises(ConfigError):
        ProceduralConfig(max_degree=14)
    with pytest.raises(ConfigError):
        ProceduralConfig.from_dict({"seed": 1, "trian_houses": 3})
    for bad in (-1, True, 2.0):
        with pytest.raises(ConfigError, match="test_houses"):
            ProceduralConfig(test_houses=bad)
    with pytest.raises(ConfigError, match="test_paths_per_house"):
        ProceduralConfig(test_paths_per_house=-1)
    # The test split is sized like val_unseen unless told otherwise.
    like_unseen = ProceduralConfig(unseen_houses=4, unseen_paths_per_house=9)
    assert (like_unseen.test_house_count, like_unseen.test_path_count) == (4, 9)
    own = ProceduralConfig(test_houses=2, test_paths_per_house=5)
    assert (own.test_house_count, own.test_path_count) == (2, 5)
    assert ProceduralConfig.from_dict({"seed": 1}) == ProceduralConfig(seed=1)
    assert ProceduralConfig(floor_height=3).config_hash() == ProceduralConfig(floor_height=3.0).config_hash()
    assert ProceduralConfig(seed=1).config_hash() != ProceduralConfig(seed=2).config_hash()
    assert (
        world_dir(ProceduralConfig(), "/c")
        == Path("/c/procedural") / f"{GENERATOR_VERSION}-{ProceduralConfig().config_hash()}"
    )


def test_feature_layout_covers_every_dim():
    layout = feature_layout(64)
    assert layout["room_types"] == (0, len(ROOM_TYPES))
    assert layout["objects"] == (len(ROOM_TYPES), len(ROOM_TYPES) + len(OBJECT_TYPES))
    covered = sorted(d for a, b in layout.values() for d in range(a, b))
    assert covered == list(range(64))


# --- determinism ------------------------------------------------------------------------------


def test_same_seed_gives_identical_files_and_other_seed_differs(tmp_path):
    cfg = small_config(train_houses=2, unseen_houses=1)
    a = file_digests(generate_world(cfg, tmp_path / "a"))
    b = file_digests(generate_world(cfg, tmp_path / "b"))
    assert a == b
    c = file_digests(generate_world(small_config(train_houses=2, unseen_houses=1, seed=8), tmp_path / "c"))
    assert set(c) != set(a) or all(c[k] != a[k] for k in a if k.startswith(("r2r", "features")))
    assert a["features/procedural_features.npz"] != c.get("features/procedural_features.npz")


def test_output_does_not_depend_on_python_hash_seed(tmp_path):
    cfg = tiny_config()
    here = file_digests(generate_world(cfg, tmp_path / "here"))
    code = (
        "import sys; from coopvln_env.procedural import ProceduralConfig, generate_world;"
        f"generate_world(ProceduralConfig.from_dict({cfg.to_dict()!r}), sys.argv[1])"
    )
    for hash_seed in ("1", "12345"):
        out = tmp_path / f"sub{hash_seed}"
        subprocess.run(
            [sys.executable, "-c", code, str(out)], check=True, env=os.environ | {"PYTHONHASHSEED": hash_seed}
        )
        assert file_digests(out) == here


def test_adding_houses_keeps_existing_houses(tmp_path):
    small = build_world(small_config(train_houses=2, unseen_houses=1))
    large = build_world(small_config(train_houses=3, unseen_houses=1))
    assert [h.scan for h in small.houses[:2]] == [h.scan for h in large.houses[:2]]
    assert np.array_equal(small.houses[1].local_xy, large.houses[1].local_xy)


# --- formats ----------------------------------------------------------------------------------


def test_connectivity_format(world_path, graphs):
    scans = (world_path / "connectivity" / "scans.txt").read_text().split()
    assert sorted(scans) == sorted(graphs)
    excluded_total = 0
    for scan in scans:
        assert len(scan) == 11 and scan.isalnum()
        data = json.loads((world_path / "connectivity" / f"{scan}_connectivity.json").read_text())
        n = len(data)
        for i, item in enumerate(data):
            assert set(item) == CONNECTIVITY_KEYS
            assert len(item["image_id"]) == 32 and all(c in "0123456789abcdef" for c in item["image_id"])
            pose = np.array(item["pose"], dtype=np.float64).reshape(4, 4)
            assert np.allclose(pose[3], [0, 0, 0, 1]) and np.allclose(
                pose[:3, :3] @ pose[:3, :3].T, np.eye(3)
            )
            assert len(item["unobstructed"]) == n and len(item["visible"]) == n
            assert not item["unobstructed"][i] and not item["visible"][i]
            assert 0.66 <= item["height"] <= 1.60
            assert isinstance(item["included"], bool)
        inc = np.array([d["included"] for d in data])
        u = np.array([d["unobstructed"] for d in data])
        assert np.array_equal(u[np.ix_(inc, inc)], u[np.ix_(inc, inc)].T)
        excluded_total += int((~inc).sum())
        # The graph holds exactly the included viewpoints and is one component.
        g = graphs[scan]
        assert set(g.nodes) == {d["image_id"] for d in data if d["included"]}
        assert nx.is_connected(g)
        # z = floor * ~3 m + camera height ~1.5 m.
        z = np.array([d["pose"][11] for d in data])
        floors_z = z - np.array([d["height"] for d in data])
        assert np.all(floors_z > -0.01)
    assert excluded_total > 0, "some viewpoints must be excluded, like the real scans"


def test_feature_file(world_path, graphs, features):
    with np.load(world_path / "features" / "procedural_features.npz", allow_pickle=False) as z:
        assert z["features"].dtype == np.float32
        assert z["features"].shape == (len(z["keys"]), 36, 64)
        assert z["keys"].dtype.kind == "U"
    expected = {f"{scan}_{vp}" for scan, g in graphs.items() for vp in g.nodes}
    assert set(features) == expected


def test_r2r_format_and_paths(splits, graphs):
    ids = [it["path_id"] for s in SPLITS for it in splits[s]]
    assert len(ids) == len(set(ids))
    for split, items in splits.items():
        assert items, split
        for it in items:
            assert set(it) == R2R_KEYS
            g = graphs[it["scan"]]
            path = it["path"]
            assert 4 <= len(path) <= 7
            assert all(g.has_edge(a, b) for a, b in itertools.pairwise(path)), (
                "consecutive viewpoints must be adjacent"
            )
            geodesic = nx.dijkstra_path_length(g, path[0], path[-1])
            along = sum(g[a][b]["weight"] for a, b in itertools.pairwise(path))
            assert abs(along - geodesic) < 1e-6, "the reference path is a shortest path"
            assert abs(it["distance"] - geodesic) <= 0.006
            assert 5.0 <= geodesic <= 20.0
            assert isinstance(it["heading"], float) and 0.0 <= it["heading"] < 2 * math.pi
            assert len(it["instructions"]) == 3 and all(isinstance(t, str) and t for t in it["instructions"])
            assert len(set(it["instructions"])) >= 2


def test_splits_seen_and_unseen(splits, world_path):
    train_scans = {it["scan"] for it in splits["train"]}
    assert {it["scan"] for it in splits["val_seen"]} <= train_scans
    assert not {it["scan"] for it in splits["val_unseen"]} & train_scans
    train_pairs = {(it["path"][0], it["path"][-1]) for it in splits["train"]}
    for it in splits["val_seen"]:
        assert (it["path"][0], it["path"][-1]) not in train_pairs
        assert (it["path"][-1], it["path"][0]) not in train_pairs
    meta = json.loads((world_path / "world.json").read_text())
    assert meta["generator_version"] == GENERATOR_VERSION
    assert ProceduralConfig.from_dict(meta["config"]) == small_config(feature_noise=0.0)
    assert set(meta["splits"]["val_unseen"]["scans"]).isdisjoint(meta["splits"]["train"]["scans"])
    unseen_vps = set()
    for scan in meta["splits"]["val_unseen"]["scans"]:
        unseen_vps |= {
            d["image_id"]
            for d in json.loads((world_path / "connectivity" / f"{scan}_connectivity.json").read_text())
        }
    for scan in meta["splits"]["train"]["scans"]:
        data = json.loads((world_path / "connectivity" / f"{scan}_connectivity.json").read_text())
        assert unseen_vps.isdisjoint(d["image_id"] for d in data)


# --- the held-out test split ---------------------------------------------------------------------


def test_test_split_houses_are_held_out(splits, world_path):
    """test: non-empty, on houses of no other split, numbered after val_unseen, recorded in world.json."""
    test_scans = {it["scan"] for it in splits["test"]}
    assert splits["test"] and len(test_scans) == small_config().test_house_count == SMALL["unseen_houses"]
    assert len(splits["test"]) == len(test_scans) * SMALL["unseen_paths_per_house"]
    for other in ("train", "val_seen", "val_unseen"):
        assert test_scans.isdisjoint(it["scan"] for it in splits[other]), other
    assert min(it["path_id"] for it in splits["test"]) > max(it["path_id"] for it in splits["val_unseen"])
    meta = json.loads((world_path / "world.json").read_text())
    assert set(meta["splits"]["test"]["scans"]) == test_scans
    assert meta["stats"]["splits"]["test"]["paths"] == len(splits["test"])
    other_scans = set(meta["splits"]["train"]["scans"]) | set(meta["splits"]["val_unseen"]["scans"])
    assert test_scans.isdisjoint(other_scans)
    conn = {
        scan: json.loads((world_path / "connectivity" / f"{scan}_connectivity.json").read_text())
        for scan in test_scans | other_scans
    }
    vps = {scan: {d["image_id"] for d in data} for scan, data in conn.items()}
    assert set().union(*(vps[s] for s in test_scans)).isdisjoint(set().union(*(vps[s] for s in other_scans)))
    # New houses, not renamed copies: their own streams give other layouts.
    layout = {scan: [d["pose"] for d in data] for scan, data in conn.items()}
    assert all(layout[t] != layout[o] for t in test_scans for o in other_scans)
    # Test houses come last: appended to scans.txt and to the feature rows.
    scans = (world_path / "connectivity" / "scans.txt").read_text().split()
    assert set(scans[-len(test_scans) :]) == test_scans


def test_test_split_leaves_every_other_file_unchanged(tmp_path):
    """Adding test houses appends to scans.txt and the feature file and changes no other byte."""
    sizes = {"train_houses": 2, "unseen_houses": 1, "paths_per_house": 6, "unseen_paths_per_house": 4}
    without = generate_world(small_config(**sizes, test_houses=0), tmp_path / "without")
    with_test = generate_world(small_config(**sizes), tmp_path / "with")
    a, b = file_digests(without), file_digests(with_test)
    changed = {"connectivity/scans.txt", FEATURES_FILE, "world.json", "r2r/R2R_test.json"}
    assert {k: v for k, v in a.items() if k not in changed} == {
        k: v for k, v in b.items() if k in a and k not in changed
    }
    test_scans = {it["scan"] for it in json.loads((with_test / "r2r" / "R2R_test.json").read_text())}
    assert json.loads((without / "r2r" / "R2R_test.json").read_text()) == [] and len(test_scans) == 1
    assert set(b) - set(a) == {f"connectivity/{s}_connectivity.json" for s in test_scans}
    scans_a = (without / "connectivity" / "scans.txt").read_text()
    assert (with_test / "connectivity" / "scans.txt").read_text().startswith(scans_a)
    with (
        np.load(without / FEATURES_FILE, allow_pickle=False) as za,
        np.load(with_test / FEATURES_FILE, allow_pickle=False) as zb,
    ):
        n = len(za["keys"])
        assert len(zb["keys"]) > n and np.array_equal(za["keys"], zb["keys"][:n])
        assert za["features"].tobytes() == zb["features"][:n].tobytes()
        assert all(str(k).split("_")[0] in test_scans for k in zb["keys"][n:])


def test_load_world_and_stats_know_the_test_split(world_path):
    dirs = {
        "connectivity_dir": world_path / "connectivity",
        "r2r_dir": world_path / "r2r",
        "features": world_path / FEATURES_FILE,
    }
    world = load_world("r2r", **dirs)
    assert list(world.splits) == list(SPLITS) and world.held_out_split == "test"
    test_scans = {e.scan for e in world.episodes("test")}
    assert test_scans and test_scans.isdisjoint(
        e.scan for s in ("train", "val_seen", "val_unseen") for e in world.episodes(s)
    )
    assert all((e.scan, e.path[0]) in world.features.index for e in world.episodes("test"))
    # The vocabulary is built from train alone, whichever splits are loaded.
    train_only = load_world("r2r", **dirs, splits=["train"])
    assert list(train_only.splits) == ["train"] and train_only.held_out_split is None
    assert train_only.vocab.tokens == world.vocab.tokens
    test_only = load_world("r2r", **dirs, splits=["test"])
    assert len(test_only.episodes("test")) == len(world.episodes("test"))
    assert test_only.vocab.tokens == world.vocab.tokens
    stats = world_stats(world_path / "connectivity", world_path / "r2r", name="procedural")
    assert list(stats["splits"]) == list(SPLITS) and stats["held_out_split"] == "test"
    assert stats["splits"]["test"]["scans"] == len(test_scans)
    text = format_stats(stats)
    assert any(line.split()[:1] == ["test"] for line in text.splitlines())
    assert "held-out split: test" in text


def test_unreleased_real_test_split_is_skipped_not_loaded(world_path, tmp_path, caplog):
    """Real R2R's test split has no reference paths: it is skipped and val_unseen stays held out."""
    r2r = tmp_path / "r2r"
    r2r.mkdir()
    for name in ("train", "val_seen", "val_unseen"):
        (r2r / f"R2R_{name}.json").write_bytes((world_path / "r2r" / f"R2R_{name}.json").read_bytes())
    items = json.loads((world_path / "r2r" / "R2R_test.json").read_text())
    unreleased = [{k: v for k, v in it.items() if k not in ("path", "distance")} for it in items]
    (r2r / "R2R_test.json").write_text(json.dumps(unreleased))
    dirs = {
        "connectivity_dir": world_path / "connectivity",
        "r2r_dir": r2r,
        "features": world_path / FEATURES_FILE,
    }
    with caplog.at_level(logging.WARNING, logger="coopvln_env.worlds"):
        world = load_world("r2r", **dirs)
    assert list(world.splits) == ["train", "val_seen", "val_unseen"] and world.held_out_split == "val_unseen"
    assert "no reference paths" in caplog.text
    with pytest.raises(ConfigError, match="no reference paths"):
        load_world("r2r", **dirs, splits=["test"])
    stats = world_stats(world_path / "connectivity", r2r)
    assert list(stats["splits"]) == ["train", "val_seen", "val_unseen"]
    assert (stats["held_out_split"], stats["unreleased_splits"]) == ("val_unseen", ["test"])
    assert "held-out split: val_unseen" in format_stats(stats)


@pytest.mark.slow
def test_default_world_keeps_the_version_2_splits_and_adds_test():
    """Seed 0: train / val_seen / val_unseen are the bytes of generator version 2; test is held out."""
    root = ensure_procedural_world(ProceduralConfig(seed=0))
    digests = {s: hashlib.sha256((root / "r2r" / f"R2R_{s}.json").read_bytes()).hexdigest() for s in SPLITS}
    assert {s: digests[s] for s in SEED0_SPLIT_SHA256} == SEED0_SPLIT_SHA256
    stats = world_stats(root / "connectivity", root / "r2r", name="procedural(seed=0)")
    test, unseen = stats["splits"]["test"], stats["splits"]["val_unseen"]
    assert test["scans"] == unseen["scans"] == 6 and test["paths"] == unseen["paths"] == 300
    meta = json.loads((root / "world.json").read_text())
    held_out = set(meta["splits"]["test"]["scans"])
    assert held_out.isdisjoint(meta["splits"]["train"]["scans"] + meta["splits"]["val_unseen"]["scans"])
    assert "held-out split: test" in format_stats(stats)
    # The test houses come after the others in global node ids and feature rows, so every other
    # node keeps the id and row it had in version 2 (obs_mode="indices" observations unchanged).
    world = load_world("procedural", world_seed=0)
    others = sorted(set(meta["splits"]["train"]["scans"] + meta["splits"]["val_unseen"]["scans"]))
    assert world.scans == others + sorted(held_out) and world.held_out_split == "test"
    first = world.scans[len(others)]
    assert world.features.index[(first, world.graphs[first].viewpoints[0])] == world.node_offset[first]


def test_graph_statistics(graphs):
    degrees = np.array([d for g in graphs.values() for _, d in g.degree()])
    lengths = np.array([w for g in graphs.values() for *_, w in g.edges(data="weight")])
    nodes = np.array([g.number_of_nodes() for g in graphs.values()])
    assert degrees.max() <= 13 and degrees.min() >= 1
    assert 3.3 <= degrees.mean() <= 4.9
    assert 1.6 <= np.median(lengths) <= 2.5 and lengths.max() <= 9.5
    assert nodes.min() >= 40 and nodes.max() <= 260


# --- features and instructions ------------------------------------------------------------------


def test_navigable_dim_marks_each_neighbours_view(graphs, features):
    """The view holding a neighbour (pointId by the geometry rule) shows it as navigable."""
    for scan, g in graphs.items():
        for u, v in list(g.edges)[:200]:
            for a, b in ((u, v), (v, u)):
                d = g.nodes[b]["position"] - g.nodes[a]["position"]
                heading = math.atan2(d[0], d[1]) % (2 * math.pi)
                elevation = math.atan2(d[2], math.hypot(d[0], d[1]))
                k = round(heading / (math.pi / 6)) % 12
                level = int(np.argmin([abs(elevation - e) for e in (-math.pi / 6, 0.0, math.pi / 6)]))
                assert features[f"{scan}_{a}"][12 * level + k, DIM["navigable"]] > 0.99


def test_object_features_point_at_objects():
    """An object's strongest view is the one facing it (world headings, rotation included)."""
    world = build_world(small_config(train_houses=2, unseen_houses=0, feature_noise=0.0))
    checked = 0
    for house in world.houses:
        feats = world.clean_features[house.scan]
        for ob in house.objects[:15]:
            dim = len(ROOM_TYPES) + OBJECT_TYPES.index(ob.type)
            target = house.to_world_xy(np.array([ob.x, ob.y]))
            pos = house.positions
            for v in range(house.n):
                horizon = feats[v, 12:24, dim]
                d = target - pos[v, :2]
                if np.hypot(*d) < 1.5 or horizon.max() < 0.3 or house.raster_floor[v] != ob.floor:
                    continue
                # Another instance of the type might be the one seen; skip ambiguous types.
                if sum(o.type == ob.type and o.floor == ob.floor for o in house.objects) > 1:
                    continue
                best = int(np.argmax(horizon)) * 30.0
                heading = math.degrees(math.atan2(d[0], d[1])) % 360
                assert abs((best - heading + 180) % 360 - 180) <= 40.0
                checked += 1
    assert checked > 20


def test_instructions_are_groundable(splits, features):
    """Every room, object, door and stairs an instruction names shows in a view along its path."""
    room0, obj0 = feature_layout()["room_types"][0], feature_layout()["objects"][0]
    named_something = 0
    total = 0
    for split in SPLITS:
        for it in splits[split]:
            views = np.stack([features[f"{it['scan']}_{vp}"] for vp in it["path"]])  # (T, 36, D)
            best = views.max(axis=(0, 1))
            for text in it["instructions"]:
                total += 1
                m = mentions(text)
                named_something += bool(m["rooms"] or m["objects"])
                for room in m["rooms"]:
                    assert best[room0 + ROOM_TYPES.index(room)] >= VISIBLE_THRESHOLD, (room, text)
                for obj in m["objects"]:
                    assert best[obj0 + OBJECT_TYPES.index(obj)] >= VISIBLE_THRESHOLD, (obj, text)
                if m["stairs"]:
                    assert best[DIM["stairs"]] >= VISIBLE_THRESHOLD, text
                if m["door"]:
                    assert best[DIM["door"]] >= VISIBLE_THRESHOLD, text
    assert named_something >= 0.9 * total


def test_instruction_style(splits):
    texts = [t for s in SPLITS for it in splits[s] for t in it["instructions"]]
    tokens = np.array([len(tokenize(t)) for t in texts])
    assert tokens.min() >= 5 and tokens.max() <= 80
    assert 22 <= tokens.mean() <= 36
    for t in texts:
        assert t[0].isupper() and t.endswith("."), t
    assert len(set(texts)) >= 0.9 * len(texts)


def test_turn_around_matches_start_heading(splits, graphs):
    """'Turn around' at the start means the first step goes backwards from the start heading."""
    checked = 0
    for it in splits["train"] + splits["val_unseen"]:
        g = graphs[it["scan"]]
        d = g.nodes[it["path"][1]]["position"] - g.nodes[it["path"][0]]["position"]
        rel = (math.degrees(math.atan2(d[0], d[1]) - it["heading"]) + 180) % 360 - 180
        for t in it["instructions"]:
            low = t.lower()
            if low.startswith(("turn around", "turn all the way around", "turn to face the opposite")):
                assert abs(rel) > 140, (rel, t)
                checked += 1
            elif low.startswith(("turn left", "turn to your left", "make a left")):
                assert -140 <= rel <= -40, (rel, t)
                checked += 1
    assert checked > 5


# --- cache --------------------------------------------------------------------------------------


def test_cache_reuse_and_atomic_write(tmp_path, monkeypatch):
    cfg = tiny_config()
    path = ensure_procedural_world(cfg, cache_dir=tmp_path)
    assert path == world_dir(cfg, tmp_path) and (path / "world.json").is_file()
    stamp = (path / "world.json").stat().st_mtime_ns

    def boom(*args, **kwargs):
        raise AssertionError("a cached world must not be regenerated")

    monkeypatch.setattr(writer_module, "generate_world", boom)
    assert ensure_procedural_world(cfg, cache_dir=tmp_path) == path
    assert (path / "world.json").stat().st_mtime_ns == stamp
    assert [p.name for p in (tmp_path / "procedural").iterdir()] == [path.name], "no temp dirs left behind"


def test_cache_env_var(tmp_path, monkeypatch):
    monkeypatch.setenv("COOPVLN_CACHE", str(tmp_path / "env-cache"))
    assert writer_module.default_cache_dir() == tmp_path / "env-cache"
    assert world_dir(ProceduralConfig()).parent == tmp_path / "env-cache" / "procedural"


def test_interrupted_generation_leaves_nothing(tmp_path, monkeypatch):
    cfg = small_config(train_houses=1, unseen_houses=0)
    real_write = writer_module.write_world

    def interrupted(world, out_dir):
        real_write(world, out_dir)
        (Path(out_dir) / "world.json").unlink()
        raise KeyboardInterrupt

    monkeypatch.setattr(writer_module, "write_world", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ensure_procedural_world(cfg, cache_dir=tmp_path)
    assert list((tmp_path / "procedural").iterdir()) == []


def test_concurrent_generator_keeps_first_world(tmp_path, monkeypatch):
    cfg = small_config(train_houses=1, unseen_houses=0)
    target = world_dir(cfg, tmp_path)
    real_generate = writer_module.generate_world

    def racing(config, out_dir):
        # Another process finishes first and renames its world into place.
        other = tmp_path / "procedural" / ".other"
        real_generate(config, other)
        os.rename(other, target)
        return real_generate(config, out_dir)

    monkeypatch.setattr(writer_module, "generate_world", racing)
    assert ensure_procedural_world(cfg, cache_dir=tmp_path) == target
    assert (target / "world.json").is_file()
    assert [p.name for p in (tmp_path / "procedural").iterdir()] == [target.name]


def test_incomplete_cached_world_is_reported(tmp_path):
    cfg = small_config(train_houses=1, unseen_houses=0)
    world_dir(cfg, tmp_path).mkdir(parents=True)
    with pytest.raises(DataError, match="world.json"):
        ensure_procedural_world(cfg, cache_dir=tmp_path)


def test_generate_world_refuses_non_empty_dir(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "f").write_text("")
    with pytest.raises(FileExistsError):
        generate_world(small_config(train_houses=1, unseen_houses=0), tmp_path / "x")


@pytest.mark.slow
def test_default_world_matches_real_statistics():
    """The default config against VLN-CONVENTIONS section 6 (prints the stats for the docs)."""
    import time

    start = time.perf_counter()
    world = build_world(ProceduralConfig())
    elapsed = time.perf_counter() - start
    stats = world.stats
    print(json.dumps(stats | {"build_seconds": round(elapsed, 2)}, indent=1))
    assert elapsed < 30
    assert 90 <= stats["nodes_per_scan"]["mean"] <= 150
    assert 3.7 <= stats["degree"]["mean"] <= 4.5 and stats["degree"]["max"] <= 13
    assert 1.8 <= stats["edge_length_m"]["median"] <= 2.3
    train = stats["splits"]["train"]
    assert 3000 <= train["instructions"] <= 4500
    assert 5.6 <= train["path_viewpoints"]["mean"] <= 6.3
    assert 25 <= train["instruction_tokens"]["mean"] <= 34
