"""Reader for the procedural world's own feature file (``.npz``).

Format (written by `coopvln_env.procedural`): arrays ``keys`` (R,) str ``"{scan}_{viewpoint}"``
and ``features`` (R, 36, D) float32. The file is small (the embedded world), so it is loaded
whole; when its rows are already the expected keys in order and in the storage dtype, the loaded
array becomes the table without a copy.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from coopvln_env.errors import DataError
from coopvln_env.features._checks import (
    FeatureRequest,
    check_path,
    check_stored_dtype,
    check_width,
    log_skipped,
    raise_if_missing,
    repeated_key,
)
from coopvln_env.features.table import ExpectedKeys, FeatureTable, check_finite_rows, key_string
from coopvln_env.graph.geometry import NUM_VIEWS

NPZ_KEYS_ARRAY = "keys"
NPZ_FEATURES_ARRAY = "features"


def read_npz_features(
    path: str | Path, expected_keys: ExpectedKeys, *, dim: int | None = None, dtype: object = "float32"
) -> FeatureTable:
    """Read the expected rows of a procedural-world ``.npz`` feature file.

    Args:
        path: the ``.npz`` file.
        expected_keys, dtype: as for `coopvln_env.features.load_features`.
        dim: required feature width (checked, not sliced: this is our own format, so a mismatch
            means the world and the features were generated with different settings).

    Returns:
        A table whose row r is ``expected_keys[r]``; unexpected rows are skipped, counted and
        logged at INFO.

    Raises:
        DataError: naming the file for a missing / malformed array, naming the file and the key
            for a duplicate key, a wrong width or NaN / inf, and listing the missing keys.
    """
    path = check_path(path)
    request = FeatureRequest.make(expected_keys, dim, dtype)
    keys, target = request.keys, request.dtype
    file_keys, features = _load_arrays(path)
    row_of = {key_string(*key): r for r, key in enumerate(keys)}
    take = np.full(len(keys), -1, dtype=np.int64)
    for i, name in enumerate(file_keys.tolist()):
        r = row_of.get(name)
        if r is None:
            continue
        if take[r] >= 0:
            raise repeated_key(keys[r], path)
        take[r] = i
    filled = take >= 0
    raise_if_missing(filled, keys, path)
    if keys:
        check_width(keys[0], features.shape[2], request.dim, path)

    in_order = take.size == features.shape[0] and np.array_equal(take, np.arange(take.size))
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported by the check below
        if in_order and features.dtype == target:
            data = features
        else:
            data = features[take].astype(target, copy=False)
    check_finite_rows(data, keys, path, reason=f"hold NaN or inf (or overflow {target.name})")
    skipped = int(features.shape[0] - filled.sum())
    log_skipped(path, skipped, len(keys))
    return FeatureTable(keys, np.ascontiguousarray(data), source=str(path), skipped_rows=skipped)


def _load_arrays(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The checked ``keys`` (R,) str and ``features`` (R, 36, D) float arrays of the file."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            for name in (NPZ_KEYS_ARRAY, NPZ_FEATURES_ARRAY):
                if name not in archive.files:
                    raise DataError(
                        f"array {name!r} missing (has {sorted(archive.files)}); expected arrays "
                        f"{NPZ_KEYS_ARRAY!r} and {NPZ_FEATURES_ARRAY!r}",
                        path=path,
                    )
            file_keys = archive[NPZ_KEYS_ARRAY]
            features = archive[NPZ_FEATURES_ARRAY]
    except DataError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise DataError(f"cannot read as .npz of plain arrays: {exc}", path=path) from exc
    if file_keys.ndim != 1 or file_keys.dtype.kind != "U":
        raise DataError(
            f"array {NPZ_KEYS_ARRAY!r} must be 1-D str, got {file_keys.dtype} {file_keys.shape}", path=path
        )
    if features.ndim != 3 or features.shape[1] != NUM_VIEWS or features.shape[0] != file_keys.shape[0]:
        raise DataError(
            f"array {NPZ_FEATURES_ARRAY!r} must have shape ({file_keys.shape[0]}, {NUM_VIEWS}, D), "
            f"got {features.shape}",
            path=path,
        )
    check_stored_dtype(features.dtype, path, what=f"array {NPZ_FEATURES_ARRAY!r}")
    return file_keys, features
