"""Per-view feature stores behind one interface, `FeatureTable`.

Sources:

* ``*.tsv``: EnvDrop / R2R / CLIP-ViL TSV (base64 float32 rows), `read_envdrop_tsv`;
* ``*.h5`` / ``*.hdf5``: HAMT / DUET HDF5 (one dataset per viewpoint), `read_hdf5_features`,
  needs the ``hdf5`` extra;
* ``*.npz``: the procedural world's own file, `read_npz_features`;
* ``*.npy``: the memory-mapped format ``coopvln data convert-features`` writes (with its key index
  ``*.keys.txt``), `read_npy_features`: no copy of the features in any process;
* ``"geometric"``: features computed from the connectivity graphs alone,
  `compute_geometric_features`, for real graphs without images.

`load_features` picks the reader from the spec. Every reader returns a table whose row r is the
r-th expected key, and fails with a `DataError` naming the file and the key rather than guess.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from coopvln_env.errors import ConfigError, DataError
from coopvln_env.features.envdrop_tsv import read_envdrop_tsv
from coopvln_env.features.geometric import (
    GEOMETRIC_DIM,
    GEOMETRIC_FEATURE_NAMES,
    GEOMETRIC_SPEC,
    GEOMETRIC_VERSION,
    compute_geometric_features,
    scan_geometric_features,
)
from coopvln_env.features.hdf5 import read_hdf5_features
from coopvln_env.features.npy import read_npy_features, source_keys, write_npy_features
from coopvln_env.features.procedural_npz import read_npz_features
from coopvln_env.features.table import STORAGE_DTYPES, ExpectedKeys, FeatureTable, Key
from coopvln_env.graph.connectivity import ScanConnectivity, load_raw_connectivity, load_scan_connectivity
from coopvln_env.graph.geometry import NUM_VIEWS
from coopvln_env.io import check_file

__all__ = [
    "FEATURE_FILE_SUFFIXES",
    "GEOMETRIC_DIM",
    "GEOMETRIC_FEATURE_NAMES",
    "GEOMETRIC_SPEC",
    "GEOMETRIC_VERSION",
    "NUM_VIEWS",
    "STORAGE_DTYPES",
    "FeatureTable",
    "Key",
    "ScanConnectivity",
    "compute_geometric_features",
    "convert_features",
    "load_features",
    "load_raw_connectivity",
    "load_scan_connectivity",
    "read_envdrop_tsv",
    "read_hdf5_features",
    "read_npy_features",
    "read_npz_features",
    "scan_geometric_features",
]

FEATURE_FILE_SUFFIXES: dict[str, str] = {
    ".tsv": "tsv",
    ".h5": "hdf5",
    ".hdf5": "hdf5",
    ".npz": "npz",
    ".npy": "npy",
}
"""File suffix (lower case) -> reader kind."""


def load_features(
    spec: str | Path,
    expected_keys: ExpectedKeys,
    *,
    connectivity_dir: str | Path | None = None,
    dim: int | None = None,
    dtype: object = "float32",
    connectivity: Mapping[str, ScanConnectivity] | None = None,
) -> FeatureTable:
    """Load per-view features for the expected keys from any supported source.

    Args:
        spec: ``"geometric"`` or a path ending in ``.tsv``, ``.h5``, ``.hdf5``, ``.npz`` or ``.npy``
            (memory-mapped; its table keeps the file's rows, see `read_npy_features`).
        expected_keys: ``(scan, viewpoint)`` of each wanted row, in row order (the graph nodes of
            the loaded scans, in world order).
        connectivity_dir: folder of the connectivity JSON files; required for ``"geometric"``.
        dim: feature width: checked for TSV and ``.npz``, the slice width for HDF5 (768 drops
            the ImageNet logits), None or `GEOMETRIC_DIM` for geometric.
        dtype: storage dtype, ``"float32"`` or ``"float16"``.
        connectivity: for ``"geometric"``, scans whose files are already parsed (read once).

    Returns:
        A `FeatureTable` whose row r is ``expected_keys[r]``.

    Raises:
        DataError: for an unknown extension or a missing file (naming the path), and for any
            problem inside the source (see the readers).
        ConfigError: for ``"geometric"`` without ``connectivity_dir``, a bad ``dim`` or dtype.
    """
    if isinstance(spec, str) and spec.strip().lower() == GEOMETRIC_SPEC:
        if connectivity_dir is None:
            raise ConfigError("geometric features need connectivity_dir (the folder of *_connectivity.json)")
        return compute_geometric_features(
            connectivity_dir, expected_keys, dim=dim, dtype=dtype, connectivity=connectivity
        )
    path = Path(spec)
    kind = FEATURE_FILE_SUFFIXES.get(path.suffix.lower())
    if kind is None:
        raise DataError(
            f"unknown feature source {str(spec)!r}: expected {GEOMETRIC_SPEC!r} or a file ending in "
            f"{', '.join(FEATURE_FILE_SUFFIXES)}",
            path=path,
        )
    check_file(path, "feature file")
    if kind == "tsv":
        return read_envdrop_tsv(path, expected_keys, dim=dim, dtype=dtype)
    if kind == "hdf5":
        return read_hdf5_features(path, expected_keys, dim=dim, dtype=dtype)
    if kind == "npy":
        return read_npy_features(path, expected_keys, dim=dim, dtype=dtype)
    return read_npz_features(path, expected_keys, dim=dim, dtype=dtype)


def convert_features(src: str | Path, out: str | Path, *, dtype: object = "float32") -> FeatureTable:
    """Convert every row of a ``.tsv`` / ``.hdf5`` / ``.npz`` feature file to the mapped ``.npy`` format.

    The source is read by its own reader (all of its checks apply: widths, NaN / inf, float16
    overflow, repeated keys), so the ``.npy`` loader can trust the values it maps.

    Returns:
        The table written (in memory).

    Raises:
        DataError: an unknown or missing source, anything wrong inside it, an output not ending
            in ``.npy``.
    """
    path = Path(src)
    kind = FEATURE_FILE_SUFFIXES.get(path.suffix.lower())
    if kind is None or kind == "npy":
        raise DataError("convert-features reads a .tsv, .h5/.hdf5 or .npz feature file", path=path)
    if Path(out).suffix.lower() != ".npy":
        raise DataError("the output of convert-features must end in .npy", path=out)
    keys = source_keys(path, kind)
    table = load_features(path, keys, dtype=dtype)
    write_npy_features(table, out)
    return table
