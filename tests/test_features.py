"""Feature stores: EnvDrop TSV, HAMT/DUET HDF5, procedural .npz, geometric, and the dispatcher.

The readers are tested on small files written here in exactly the published formats (the real
feature files need the Matterport licence); the geometric features are tested on a hand-built
connectivity file with hand-computed values and on the real graphs when ../shared/data exists.
"""

from __future__ import annotations

import base64
import csv
import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest

from coopvln_env.errors import ConfigError, DataError
from coopvln_env.features import (
    GEOMETRIC_DIM,
    GEOMETRIC_FEATURE_NAMES,
    FeatureTable,
    load_features,
    load_raw_connectivity,
    load_scan_connectivity,
    read_envdrop_tsv,
    read_hdf5_features,
    read_npz_features,
)
from coopvln_env.graph import load_connectivity

h5py = pytest.importorskip("h5py")

SCAN_A = "aaaaaaaaaaa"
SCAN_B = "bbbbbbbbbbb"
TSV_FIELDS = ["scanId", "viewpointId", "image_w", "image_h", "vfov", "features"]
HDF5_STORED_WIDTH = 768 + 1000  # ViT-B/16 features + ImageNet logits (--out_image_logits)
F = {name: i for i, name in enumerate(GEOMETRIC_FEATURE_NAMES)}


def vp(i: int) -> str:
    """A 32-hex-char viewpoint id, like Matterport's."""
    return f"{i:032x}"


def make_rows(keys: list[tuple[str, str]], dim: int, seed: int = 0) -> dict[tuple[str, str], np.ndarray]:
    rng = np.random.default_rng(seed)
    return {key: rng.standard_normal((36, dim)).astype(np.float32) for key in keys}


def encode(block: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(block, dtype="<f4").tobytes()).decode("ascii")


def write_tsv(
    path: Path, rows: dict[tuple[str, str], np.ndarray], *, raw_lines: dict[int, str] | None = None
) -> Path:
    """Write an EnvDrop TSV as precompute_img_features.py does (DictWriter, tab, no header).

    ``raw_lines`` maps a 0-based line number to a literal line inserted there (for malformed input).
    """
    raw_lines = raw_lines or {}
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, delimiter="\t", fieldnames=TSV_FIELDS)
        for line, ((scan, viewpoint), block) in enumerate(rows.items()):
            if line in raw_lines:
                handle.write(raw_lines[line] + "\r\n")
            writer.writerow(
                {
                    "scanId": scan,
                    "viewpointId": viewpoint,
                    "image_w": 640,
                    "image_h": 480,
                    "vfov": 60,
                    "features": encode(block),
                }
            )
    return path


def write_hdf5(path: Path, rows: dict[tuple[str, str], np.ndarray]) -> Path:
    """Write a HAMT/DUET HDF5 as their preprocess scripts do (dtype 'float' = float64, gzip, attrs)."""
    with h5py.File(path, "w") as handle:
        for (scan, viewpoint), block in rows.items():
            key = f"{scan}_{viewpoint}"
            handle.create_dataset(key, block.shape, dtype="float", compression="gzip")
            handle[key][...] = block
            handle[key].attrs["scanId"] = scan
            handle[key].attrs["viewpointId"] = viewpoint
            handle[key].attrs["image_w"] = 640
            handle[key].attrs["image_h"] = 480
            handle[key].attrs["vfov"] = 60
    return path


@pytest.fixture
def keys() -> list[tuple[str, str]]:
    """Expected keys in 'world order' (scan B before scan A, not the file order)."""
    return [(SCAN_B, vp(7)), (SCAN_A, vp(2)), (SCAN_A, vp(1)), (SCAN_B, vp(3))]


# ---------------------------------------------------------------------------------------------
# EnvDrop TSV


def test_tsv_round_trip_in_expected_order(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    rows = make_rows(sorted(keys), 64)
    table = read_envdrop_tsv(write_tsv(tmp_path / "f.tsv", rows), keys)
    assert table.keys == keys
    assert table.data.shape == (4, 36, 64) and table.dim == 64
    assert table.data.dtype == np.float32 and table.data.flags.c_contiguous
    for r, key in enumerate(keys):
        assert table.row(*key) == r
        np.testing.assert_array_equal(table.get(*key), rows[key])
    assert table.skipped_rows == 0 and table.nbytes == 4 * 36 * 64 * 4


def test_tsv_full_width_row_needs_field_size_limit(tmp_path: Path) -> None:
    """A (36, 2048) ResNet row is ~393k base64 chars, above csv's default 131,072 limit."""
    key = (SCAN_A, vp(1))
    rows = make_rows([key], 2048)
    table = read_envdrop_tsv(write_tsv(tmp_path / "resnet.tsv", rows), [key], dim=2048)
    np.testing.assert_array_equal(table.get(*key), rows[key])


def test_tsv_skipped_rows_are_counted_and_logged(
    tmp_path: Path, keys: list[tuple[str, str]], caplog: pytest.LogCaptureFixture
) -> None:
    extra = [("ccccccccccc", vp(1)), ("ccccccccccc", vp(2)), (SCAN_A, vp(99))]
    rows = make_rows(extra[:2] + keys + extra[2:], 8)
    with caplog.at_level(logging.INFO, logger="coopvln_env.features"):
        table = read_envdrop_tsv(write_tsv(tmp_path / "f.tsv", rows), keys)
    assert table.skipped_rows == 3
    assert any("skipped 3 rows" in rec.getMessage() and rec.levelno == logging.INFO for rec in caplog.records)
    np.testing.assert_array_equal(table.get(*keys[0]), rows[keys[0]])


def test_tsv_float16_storage(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    rows = make_rows(keys, 32)
    path = write_tsv(tmp_path / "f.tsv", rows)
    table16 = read_envdrop_tsv(path, keys, dtype="float16")
    table32 = read_envdrop_tsv(path, keys)
    assert table16.data.dtype == np.float16 and table16.nbytes * 2 == table32.nbytes
    got = table16.get(*keys[1])
    assert got.dtype == np.float32 and got.shape == (36, 32)
    np.testing.assert_allclose(got, rows[keys[1]], rtol=1e-3, atol=1e-3)
    converted = table32.astype("float16")
    np.testing.assert_array_equal(converted.data, table16.data)
    assert table32.astype(np.float32) is table32


def test_tsv_missing_viewpoint(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    rows = make_rows(keys[:2], 8)
    path = write_tsv(tmp_path / "f.tsv", rows)
    with pytest.raises(DataError, match="2 of 4 expected") as info:
        read_envdrop_tsv(path, keys)
    assert str(path) in str(info.value) and keys[2][1] in str(info.value) and keys[3][1] in str(info.value)


def test_tsv_wrong_width_against_dim(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    path = write_tsv(tmp_path / "f.tsv", make_rows(keys, 8))
    with pytest.raises(DataError, match="width 8") as info:
        read_envdrop_tsv(path, keys, dim=16)
    assert str(path) in str(info.value) and keys[0][1] in str(info.value)


def test_tsv_rows_of_unequal_width(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    rows = make_rows(keys, 8)
    rows[keys[2]] = np.zeros((36, 9), np.float32)
    with pytest.raises(DataError, match="width 9") as info:
        read_envdrop_tsv(write_tsv(tmp_path / "f.tsv", rows), keys)
    assert keys[2][1] in str(info.value)


def test_tsv_not_divisible_into_36_views(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    rows = make_rows(keys, 8)
    rows[keys[1]] = np.zeros(35 * 8, np.float32)
    with pytest.raises(DataError, match="not divisible into 36 views") as info:
        read_envdrop_tsv(write_tsv(tmp_path / "f.tsv", rows), keys)
    assert keys[1][1] in str(info.value)


def test_tsv_nan(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    rows = make_rows(keys, 8)
    rows[keys[3]][5, 2] = np.nan
    path = write_tsv(tmp_path / "f.tsv", rows)
    with pytest.raises(DataError, match="NaN") as info:
        read_envdrop_tsv(path, keys)
    assert str(path) in str(info.value) and keys[3][1] in str(info.value)


def test_tsv_malformed_base64(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    rows = make_rows(keys, 8)
    bad = "\t".join([*keys[0], "640", "480", "60", "not*base64!"])
    path = write_tsv(tmp_path / "f.tsv", dict(list(rows.items())[1:]), raw_lines={1: bad})
    with pytest.raises(DataError, match="line 2.*base64") as info:
        read_envdrop_tsv(path, keys)
    assert str(path) in str(info.value)


def test_tsv_wrong_field_count(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    path = write_tsv(tmp_path / "f.tsv", make_rows(keys, 8), raw_lines={2: f"{SCAN_A}\t{vp(1)}\t640"})
    with pytest.raises(DataError, match="line 3 has 3 tab-separated fields") as info:
        read_envdrop_tsv(path, keys)
    assert str(path) in str(info.value)


def test_tsv_repeated_key(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    rows = make_rows(keys, 8)
    line = "\t".join([*keys[0], "640", "480", "60", encode(rows[keys[0]])])
    with pytest.raises(DataError, match="repeats"):
        read_envdrop_tsv(write_tsv(tmp_path / "f.tsv", rows, raw_lines={3: line}), keys)


# ---------------------------------------------------------------------------------------------
# HAMT / DUET HDF5


@pytest.fixture
def hdf5_rows(keys: list[tuple[str, str]]) -> dict[tuple[str, str], np.ndarray]:
    rng = np.random.default_rng(1)
    # float64 values that do not round-trip through float32, so the cast is exercised.
    return {key: rng.standard_normal((36, HDF5_STORED_WIDTH)) for key in keys}


def test_hdf5_slice_and_cast(tmp_path: Path, keys: list[tuple[str, str]], hdf5_rows: dict) -> None:
    extra = {("ccccccccccc", vp(5)): np.ones((36, HDF5_STORED_WIDTH))}
    path = write_hdf5(tmp_path / "f.hdf5", {**extra, **hdf5_rows})
    table = read_hdf5_features(path, keys, dim=768)
    assert table.data.shape == (4, 36, 768) and table.data.dtype == np.float32
    assert table.skipped_rows == 1
    for key in keys:
        np.testing.assert_array_equal(table.get(*key), hdf5_rows[key][:, :768].astype(np.float32))
    full = load_features(path, keys)  # dispatcher; default dim = stored width
    assert full.dim == HDF5_STORED_WIDTH
    np.testing.assert_array_equal(full.get(*keys[2]), hdf5_rows[keys[2]].astype(np.float32))
    half = read_hdf5_features(path, keys, dim=768, dtype="float16")
    assert half.data.dtype == np.float16
    np.testing.assert_allclose(half.get(*keys[0]), hdf5_rows[keys[0]][:, :768], rtol=1e-3, atol=1e-3)


def test_hdf5_stored_width_smaller_than_dim(
    tmp_path: Path, keys: list[tuple[str, str]], hdf5_rows: dict
) -> None:
    path = write_hdf5(tmp_path / "f.h5", hdf5_rows)
    with pytest.raises(DataError, match=f"stored width {HDF5_STORED_WIDTH}") as info:
        read_hdf5_features(path, keys, dim=2048)
    assert str(path) in str(info.value) and keys[0][1] in str(info.value)


def test_hdf5_missing_viewpoint(tmp_path: Path, keys: list[tuple[str, str]], hdf5_rows: dict) -> None:
    del hdf5_rows[keys[1]]
    path = write_hdf5(tmp_path / "f.h5", hdf5_rows)
    with pytest.raises(DataError, match="1 of 4 expected") as info:
        read_hdf5_features(path, keys, dim=768)
    assert str(path) in str(info.value) and keys[1][1] in str(info.value)


def test_hdf5_wrong_view_count_and_nan(tmp_path: Path, keys: list[tuple[str, str]], hdf5_rows: dict) -> None:
    bad = dict(hdf5_rows)
    bad[keys[2]] = np.zeros((35, HDF5_STORED_WIDTH))
    with pytest.raises(DataError, match=r"shape \(35, 1768\)") as info:
        read_hdf5_features(write_hdf5(tmp_path / "shape.h5", bad), keys)
    assert keys[2][1] in str(info.value)
    bad = dict(hdf5_rows)
    bad[keys[3]] = hdf5_rows[keys[3]].copy()
    bad[keys[3]][0, 0] = np.inf
    with pytest.raises(DataError, match="NaN or inf") as info:
        read_hdf5_features(write_hdf5(tmp_path / "nan.h5", bad), keys, dim=768)
    assert keys[3][1] in str(info.value)


def test_hdf5_not_an_hdf5_file(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    path = tmp_path / "junk.h5"
    path.write_text("not hdf5")
    with pytest.raises(DataError, match="cannot open as HDF5"):
        load_features(path, keys)


@pytest.mark.parametrize("stored", ["int32", "uint8"])
def test_hdf5_integer_features_are_refused(
    tmp_path: Path, keys: list[tuple[str, str]], hdf5_rows: dict, stored: str
) -> None:
    """Quantised (integer) features must not be cast and read as if they were raw floats."""
    path = tmp_path / "int.h5"
    with h5py.File(path, "w") as handle:
        for (scan, viewpoint), block in hdf5_rows.items():
            handle.create_dataset(f"{scan}_{viewpoint}", data=(block * 10).astype(stored))
    with pytest.raises(DataError, match=f"stored as {stored}, expected a float") as info:
        read_hdf5_features(path, keys, dim=768)
    assert str(path) in str(info.value) and keys[0][1] in str(info.value)


def test_hdf5_first_row_sets_the_width(tmp_path: Path, keys: list[tuple[str, str]], hdf5_rows: dict) -> None:
    rows = dict(hdf5_rows)
    rows[keys[3]] = np.zeros((36, 768))
    with pytest.raises(DataError, match="width 768, but the first row read has width 1768") as info:
        read_hdf5_features(write_hdf5(tmp_path / "f.h5", rows), keys)
    assert keys[3][1] in str(info.value)


# ---------------------------------------------------------------------------------------------
# Procedural .npz


def test_npz_round_trip_reorders_and_skips(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    file_keys = [*reversed(keys), ("ccccccccccc", vp(9))]
    rows = make_rows(file_keys, 16)
    path = tmp_path / "world.npz"
    np.savez(path, keys=np.array([f"{s}_{v}" for s, v in file_keys]), features=np.stack(list(rows.values())))
    table = load_features(path, keys)
    assert table.skipped_rows == 1 and table.keys == keys
    for key in keys:
        np.testing.assert_array_equal(table.get(*key), rows[key])
    with pytest.raises(DataError, match="1 of 5 expected"):
        read_npz_features(path, [*keys, (SCAN_A, vp(42))])
    with pytest.raises(DataError, match="dim=8"):
        read_npz_features(path, keys, dim=8)


def test_npz_malformed(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    path = tmp_path / "bad.npz"
    np.savez(path, keys=np.array(["a_b"]), features=np.zeros((2, 36, 4), np.float32))
    with pytest.raises(DataError, match="must have shape"):
        read_npz_features(path, keys)
    np.savez(path, features=np.zeros((2, 36, 4), np.float32))
    with pytest.raises(DataError, match="'keys' missing"):
        read_npz_features(path, keys)
    features = np.zeros((4, 36, 4), np.float32)
    features[2, 0, 0] = np.nan
    np.savez(path, keys=np.array([f"{s}_{v}" for s, v in keys]), features=features)
    with pytest.raises(DataError, match="NaN") as info:
        read_npz_features(path, keys)
    assert keys[2][1] in str(info.value)


def test_npz_integer_features_are_refused(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    path = tmp_path / "int.npz"
    np.savez(path, keys=np.array([f"{s}_{v}" for s, v in keys]), features=np.ones((4, 36, 4), np.int32))
    with pytest.raises(DataError, match="'features' are stored as int32") as info:
        read_npz_features(path, keys)
    assert str(path) in str(info.value)


def test_npz_repeated_key(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    path = tmp_path / "dup.npz"
    names = [f"{s}_{v}" for s, v in [*keys, keys[1]]]
    np.savez(path, keys=np.array(names), features=np.zeros((5, 36, 4), np.float32))
    with pytest.raises(DataError, match="repeats an earlier row") as info:
        read_npz_features(path, keys)
    assert keys[1][1] in str(info.value)


# ---------------------------------------------------------------------------------------------
# Dispatcher and FeatureTable


def test_dispatcher_errors(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    with pytest.raises(DataError, match="unknown feature source") as info:
        load_features(tmp_path / "features.pt", keys)
    assert "features.pt" in str(info.value)
    with pytest.raises(DataError, match="not found") as info:
        load_features(tmp_path / "absent.tsv", keys)
    assert "absent.tsv" in str(info.value)
    with pytest.raises(ConfigError, match="connectivity_dir"):
        load_features("geometric", keys)
    path = write_tsv(tmp_path / "f.tsv", make_rows(keys, 4))
    with pytest.raises(ConfigError, match="dtype"):
        load_features(path, keys, dtype="float64")
    with pytest.raises(ConfigError, match="dim"):
        load_features(path, keys, dim=0)
    with pytest.raises(DataError, match="twice"):
        load_features(path, [*keys, keys[0]])


def test_get_unknown_key_names_scan_and_viewpoint(tmp_path: Path, keys: list[tuple[str, str]]) -> None:
    table = load_features(write_tsv(tmp_path / "f.tsv", make_rows(keys, 4)), keys)
    with pytest.raises(DataError) as info:
        table.get(SCAN_A, vp(1234))
    assert SCAN_A in str(info.value) and vp(1234) in str(info.value)
    with pytest.raises(DataError):
        table.row("zzzzzzzzzzz", vp(1))
    view = table.get(*keys[0])
    with pytest.raises(ValueError):
        view[0, 0] = 1.0  # read-only view: callers cannot corrupt the table


def test_table_checks_shape_and_overflow() -> None:
    keys = [(SCAN_A, vp(1))]
    with pytest.raises(DataError, match="shape"):
        FeatureTable(keys, np.zeros((1, 35, 4), np.float32))
    big = FeatureTable(keys, np.full((1, 36, 4), 1e6, np.float32))
    with pytest.raises(DataError, match="float16"):
        big.astype("float16")


# ---------------------------------------------------------------------------------------------
# Geometric features


def _pose(x: float, y: float, z: float) -> list[float]:
    return [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z, 0, 0, 0, 1]


def write_toy_connectivity(folder: Path) -> list[str]:
    """Five viewpoints around 'a' at the origin, chosen so each feature has a hand value.

    b: (0, 2, 0), navigable and visible from a: straight ahead (heading 0, horizon, view 12).
    c: (2, 0, 1.5), navigable but not visible: heading 90 deg, elevation 36.9 deg (up row, view 27).
    d: (-4, 0, 0), excluded, visible from a: heading 270 deg (view 21), free space.
    e: (0, -6, 0), included but isolated and hidden: heading 180 deg (view 18), extent only.
    """
    positions = {"a": (0, 0, 0), "b": (0, 2, 0), "c": (2, 0, 1.5), "d": (-4, 0, 0), "e": (0, -6, 0)}
    names = list(positions)
    nav = {("a", "b"), ("a", "c"), ("b", "c")}
    visible = {("a", "b"), ("a", "d"), ("b", "d")}
    entries = []
    for i in names:
        entries.append(
            {
                "image_id": vp(names.index(i)),
                "pose": _pose(*positions[i]),
                "included": i != "d",
                "visible": [(i, j) in visible or (j, i) in visible for j in names],
                "unobstructed": [(i, j) in nav or (j, i) in nav for j in names],
                "height": 1.5,
            }
        )
    folder.mkdir(exist_ok=True)
    (folder / f"{SCAN_A}_connectivity.json").write_text(json.dumps(entries))
    return [vp(i) for i in range(len(names))]


def test_geometric_hand_values(tmp_path: Path) -> None:
    ids = write_toy_connectivity(tmp_path)
    conn = load_scan_connectivity(tmp_path, SCAN_A)
    assert conn.graph_nodes().tolist() == [0, 1, 2]  # d excluded, e isolated
    keys = [(SCAN_A, ids[i]) for i in conn.graph_nodes()]
    table = load_features("geometric", keys, connectivity_dir=tmp_path)
    assert table.data.shape == (3, 36, GEOMETRIC_DIM) and table.skipped_rows == 2
    a = table.get(SCAN_A, ids[0])
    assert np.isfinite(table.data).all()

    # b straight ahead in view 12; seen at 30 deg off-centre from views 13 and 23 (weight 0.25).
    assert a[12, F["nav_count"]] == 0.5 and a[12, F["nav_aligned"]] == pytest.approx(1.0)
    assert a[12, F["nav_near"]] == pytest.approx(math.exp(-2 / 2.5))
    assert a[12, F["nav_offset"]] == pytest.approx(0.0, abs=1e-6)
    assert a[23, F["nav_offset"]] == pytest.approx(0.75) and a[13, F["nav_offset"]] == pytest.approx(-0.75)
    assert a[13, F["nav_aligned"]] == pytest.approx(0.25)
    assert a[14, F["nav_count"]] == 0 and a[0, F["nav_count"]] == 0 and a[24, F["nav_count"]] == 0
    # c is up the stairs: up row only, rise 1.5 m, distance 2.5 m; hidden but navigable, so "seen".
    for ix in (26, 27, 28):
        assert a[ix, F["nav_count"]] == 0.5 and a[ix, F["nav_up"]] == pytest.approx(1.5)
    assert a[15, F["nav_count"]] == 0 and a[15, F["col_nav_count"]] == 0.5
    assert a[27, F["nav_near"]] == pytest.approx(math.exp(-1.0))
    # d: visible, not navigable (excluded), 4 m to the left.
    assert a[21, F["vis_count"]] == pytest.approx(math.log1p(1) / math.log1p(8))
    assert a[21, F["vis_near"]] == pytest.approx(math.exp(-4 / 2.5))
    assert a[21, F["free_space"]] == pytest.approx(4 / 9) and a[21, F["seen_fraction"]] == 1.0
    assert a[21, F["nav_count"]] == 0
    # e: behind, 6 m away, not seen: extent only.
    assert a[18, F["extent"]] == pytest.approx(6 / 11)
    assert a[18, F["free_space"]] == 0 and a[18, F["seen_fraction"]] == 0
    # Rows and node-level context.
    assert a[:12, F["row_down"]].all() and a[12:24, F["row_horizon"]].all() and a[24:, F["row_up"]].all()
    np.testing.assert_allclose(a[:, F["degree"]], 2 / 5)
    np.testing.assert_allclose(a[:, F["mean_edge"]], (2 + 2.5) / 2 / 3)
    np.testing.assert_allclose(a[:, F["seen_total"]], math.log1p(3) / math.log1p(32), rtol=1e-6)
    # From b, a lies behind (heading 180: view 18); from c, a is below (down row, drop 1.5 m).
    b = table.get(SCAN_A, ids[1])
    assert b[18, F["nav_count"]] > 0
    c = table.get(SCAN_A, ids[2])
    assert c[9, F["nav_down"]] == pytest.approx(1.5)  # heading 270 deg, down row


def test_geometric_errors(tmp_path: Path) -> None:
    ids = write_toy_connectivity(tmp_path)
    with pytest.raises(DataError, match="1 of 2 expected") as info:
        load_features("geometric", [(SCAN_A, ids[0]), (SCAN_A, vp(77))], connectivity_dir=tmp_path)
    assert f"{SCAN_A}_connectivity.json" in str(info.value) and vp(77) in str(info.value)
    with pytest.raises(DataError, match="not found") as info:
        load_features("geometric", [(SCAN_B, ids[0])], connectivity_dir=tmp_path)
    assert f"{SCAN_B}_connectivity.json" in str(info.value)
    with pytest.raises(ConfigError, match="dim"):
        load_features("geometric", [(SCAN_A, ids[0])], connectivity_dir=tmp_path, dim=16)


def test_geometric_features_and_graph_read_the_file_through_one_parser(tmp_path: Path) -> None:
    """A malformed connectivity file fails with the same message for the graph and the features."""
    ids = write_toy_connectivity(tmp_path)
    path = tmp_path / f"{SCAN_A}_connectivity.json"
    entries = json.loads(path.read_text())
    entries[1]["pose"] = entries[1]["pose"][:15]
    path.write_text(json.dumps(entries))
    with pytest.raises(DataError, match="16 numbers") as from_features:
        load_features("geometric", [(SCAN_A, ids[0])], connectivity_dir=tmp_path)
    with pytest.raises(DataError, match="16 numbers") as from_graph:
        load_connectivity(path)
    assert str(from_features.value) == str(from_graph.value) and str(path) in str(from_graph.value)


def test_geometric_features_need_the_visible_rows(tmp_path: Path) -> None:
    ids = write_toy_connectivity(tmp_path)
    path = tmp_path / f"{SCAN_A}_connectivity.json"
    entries = [{k: v for k, v in e.items() if k != "visible"} for e in json.loads(path.read_text())]
    path.write_text(json.dumps(entries))
    assert load_connectivity(path).num_nodes == 3  # the graph does not need them
    with pytest.raises(DataError, match="'visible'") as info:
        load_features("geometric", [(SCAN_A, ids[0])], connectivity_dir=tmp_path)
    assert str(path) in str(info.value)


REAL_SCANS = ["17DRP5sb8fy", "2n8kARJN3HM", "B6ByNegPMKs", "2azQ1b91cZZ"]


@pytest.mark.realdata
def test_geometric_real_scans(connectivity_dir: Path) -> None:
    raw = load_raw_connectivity(connectivity_dir, REAL_SCANS)
    keys = [(scan, conn.viewpoints[i]) for scan, conn in raw.items() for i in conn.graph_nodes()]
    table = load_features("geometric", keys, connectivity_dir=connectivity_dir, dtype="float16")
    assert table.data.shape == (len(keys), 36, GEOMETRIC_DIM) and table.data.dtype == np.float16
    assert np.isfinite(table.data).all()
    assert table.skipped_rows == sum(len(c.viewpoints) for c in raw.values()) - len(keys)
    assert table.skipped_rows >= 3  # B6ByNegPMKs has 3 isolated included nodes
    assert np.abs(table.data).max() < 4

    # Candidate rule: each neighbour's pointId (nearest heading, nearest elevation bin) is a
    # view with a nonzero navigable count, and every node has some navigable view.
    for scan, conn in raw.items():
        nav = conn.navigable
        for i in conn.graph_nodes()[:40]:
            feats = table.get(scan, conn.viewpoints[i])
            assert (feats[:, F["nav_count"]] > 0).any()
            for j in np.flatnonzero(nav[i]):
                dx, dy, dz = conn.positions[j] - conn.positions[i]
                k = round(math.degrees(math.atan2(dx, dy)) % 360 / 30) % 12
                elevation = math.degrees(math.atan2(dz, math.hypot(dx, dy)))
                level = 0 if elevation < -15 else 2 if elevation > 15 else 1
                assert feats[12 * level + k, F["nav_count"]] > 0, (
                    scan,
                    conn.viewpoints[i],
                    conn.viewpoints[j],
                )
            np.testing.assert_allclose(feats[:, F["degree"]], nav[i].sum() / 5, rtol=1e-3)


def test_geometric_features_are_cached_by_file_content(tmp_path: Path, monkeypatch) -> None:
    """A second load reads the cached block (bit-identical); a changed file is a new key; 0 turns it off."""
    from coopvln_env.features import geometric

    monkeypatch.setenv("COOPVLN_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("COOPVLN_GEOMETRIC_CACHE", raising=False)
    conn_dir = tmp_path / "conn"
    ids = write_toy_connectivity(conn_dir)
    keys = [(SCAN_A, ids[i]) for i in range(3)]
    first = load_features("geometric", keys, connectivity_dir=conn_dir, dtype="float16")
    cached = list((tmp_path / "cache" / "geometric").glob("*.npy"))
    assert len(cached) == 1

    def no_compute(*a, **k):
        raise AssertionError("computed again")

    monkeypatch.setattr(geometric, "scan_geometric_features", no_compute)
    again = load_features("geometric", keys, connectivity_dir=conn_dir, dtype="float16")
    assert again.data.dtype == np.float16 and np.array_equal(again.data, first.data)
    monkeypatch.undo()
    monkeypatch.setenv("COOPVLN_CACHE", str(tmp_path / "cache"))
    # The same file content gives the same features whichever way they come.
    monkeypatch.setenv("COOPVLN_GEOMETRIC_CACHE", "0")
    fresh = load_features("geometric", keys, connectivity_dir=conn_dir, dtype="float16")
    assert np.array_equal(fresh.data, first.data)
    monkeypatch.delenv("COOPVLN_GEOMETRIC_CACHE")
    # An edited file (a viewpoint moved) is recomputed, never served stale.
    path = conn_dir / f"{SCAN_A}_connectivity.json"
    entries = json.loads(path.read_text())
    entries[1]["pose"][3] += 1.0
    path.write_text(json.dumps(entries))
    moved = load_features("geometric", keys, connectivity_dir=conn_dir, dtype="float16")
    assert not np.array_equal(moved.data, first.data)
    assert len(list((tmp_path / "cache" / "geometric").glob("*.npy"))) == 2
