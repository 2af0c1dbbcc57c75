"""Reader for the procedural world's own feature file (``.npz``).

Format (written by `coopvln_env.procedural`): arrays ``keys`` (R,) str ``"{scan}_{viewpoint}"``
and ``features`` (R, 36, D) float32. The file is small (the embedded world), so it is loaded
whole; when its rows are already the expected keys in order and in the storage dtype, the loaded
array becomes the table without a copy.
"""

from __future__ import annotations

import zipfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from coopvln_env.errors import DataError
from coopvln_env.features.table import (
    NUM_VIEWS,
    FeatureTable,
    check_dim,
    check_finite_rows,
    check_path,
    key_string,
    log_skipped,
    normalize_keys,
    raise_if_missing,
    storage_dtype,
)

NPZ_KEYS_ARRAY = "keys"
NPZ_FEATURES_ARRAY = "features"


def read_npz_features(
    path: str | Path,
    expected_keys: Iterable[Sequence[str]],
    *,
    dim: int | None = None,
    dtype: object = "float32",
) -> FeatureTable:
    """Read the expected rows of a procedural-world ``.npz`` feature file.

    Args:
        path: the ``.npz`` file.
        expected_keys: ``(scan, viewpoint)`` of each wanted row, in row order.
        dim: required feature width (checked, not sliced: this is our own format, so a mismatch
            means the world and the features were generated with different settings).
        dtype: storage dtype, ``"float32"`` or ``"float16"``.

    Returns:
        A table whose row r is ``expected_keys[r]``; unexpected rows are skipped, counted and
        logged at INFO.

    Raises:
        DataError: naming the file for a missing / malformed array, naming the file and the key
            for a duplicate key, a wrong width or NaN / inf, and listing the missing keys.
    """
    path = check_path(path)
    keys = normalize_keys(expected_keys)
    target = storage_dtype(dtype)
    want = check_dim(dim)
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
    if features.dtype.kind not in "fiu":
        raise DataError(f"array {NPZ_FEATURES_ARRAY!r} must be numeric, got {features.dtype}", path=path)

    row_of = {key_string(*key): r for r, key in enumerate(keys)}
    take = np.full(len(keys), -1, dtype=np.int64)
    for i, name in enumerate(file_keys.tolist()):
        r = row_of.get(name)
        if r is None:
            continue
        if take[r] >= 0:
            raise DataError(f"key {name!r} appears twice", path=path, item=keys[r])
        take[r] = i
    filled = take >= 0
    raise_if_missing(filled, keys, path)
    if want is not None and features.shape[2] != want and keys:
        raise DataError(
            f"features of scan {keys[0][0]!r} viewpoint {keys[0][1]!r} have width {features.shape[2]}, "
            f"but dim={want} was requested",
            path=path,
            item=keys[0],
        )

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
