"""Reader for the HAMT / DUET feature HDF5 (VLN-CONVENTIONS section 3).

Format: one dataset per viewpoint at the root, named ``"{scan}_{viewpoint}"``, shape
``(36, D_stored)`` in viewIndex order, written with ``dtype='float'`` (so float64) and gzip. With
``--out_image_logits`` the writer appends the 1000 ImageNet logits (D_stored = 768 + 1000), which
is why the readers slice ``[:, :dim]`` and cast rather than trust the stored width or dtype.

h5py is an optional dependency (``pip install coopvln[hdf5]``) and is imported only when an HDF5
file is actually read.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from types import ModuleType

import numpy as np

from coopvln_env.errors import DataError
from coopvln_env.features.table import (
    NUM_VIEWS,
    FeatureTable,
    check_dim,
    check_path,
    key_string,
    log_skipped,
    normalize_keys,
    raise_if_missing,
    storage_dtype,
)


def import_h5py() -> ModuleType:
    """Import h5py, or explain which extra to install.

    Raises:
        ImportError: naming ``pip install coopvln[hdf5]`` when h5py is absent.
    """
    try:
        import h5py  # type: ignore[import-untyped]  # h5py ships no type stubs
    except ImportError as exc:  # pragma: no cover - h5py is installed in the test environment
        raise ImportError("reading HAMT/DUET .hdf5 features needs h5py: pip install coopvln[hdf5]") from exc
    module: ModuleType = h5py
    return module


def read_hdf5_features(
    path: str | Path,
    expected_keys: Iterable[Sequence[str]],
    *,
    dim: int | None = None,
    dtype: object = "float32",
) -> FeatureTable:
    """Read the expected viewpoints of a HAMT/DUET feature HDF5.

    Args:
        path: the ``.h5`` / ``.hdf5`` file.
        expected_keys: ``(scan, viewpoint)`` of each wanted row, in row order.
        dim: keep the first ``dim`` columns of each dataset (768 drops the ImageNet logits);
            None keeps the stored width, which must then be the same for every dataset.
        dtype: storage dtype, ``"float32"`` or ``"float16"``; stored values of any numeric dtype
            are cast.

    Returns:
        A table whose row r is ``expected_keys[r]``. Root members that are not expected keys are
        skipped, counted in ``skipped_rows`` and logged at INFO.

    Raises:
        ImportError: when h5py is not installed.
        DataError: naming the file for an unreadable file, naming the file and the key for a
            dataset that is not ``(36, >= dim)`` numeric or holds NaN / inf, and listing the
            expected keys the file lacks.
    """
    h5py = import_h5py()
    path = check_path(path)
    keys = normalize_keys(expected_keys)
    target = storage_dtype(dtype)
    width = check_dim(dim)
    filled = np.zeros(len(keys), dtype=bool)
    data: np.ndarray | None = None
    if width is not None:
        data = np.empty((len(keys), NUM_VIEWS, width), dtype=target)

    try:
        handle = h5py.File(path, "r")
    except OSError as exc:
        raise DataError(f"cannot open as HDF5: {exc}", path=path) from exc
    with handle:
        members = len(handle)
        for r, key in enumerate(keys):
            dataset = handle.get(key_string(*key))
            if dataset is None:
                continue
            if not isinstance(dataset, h5py.Dataset):
                raise DataError(
                    f"member for scan {key[0]!r} viewpoint {key[1]!r} is a group, not a dataset",
                    path=path,
                    item=key,
                )
            shape = dataset.shape
            if len(shape) != 2 or shape[0] != NUM_VIEWS or dataset.dtype.kind not in "fiu":
                raise DataError(
                    f"features of scan {key[0]!r} viewpoint {key[1]!r} have shape {shape} dtype "
                    f"{dataset.dtype}, expected numeric ({NUM_VIEWS}, D)",
                    path=path,
                    item=key,
                )
            if data is None:
                data = np.empty((len(keys), NUM_VIEWS, shape[1]), dtype=target)
            want = data.shape[2]
            if shape[1] < want or (width is None and shape[1] != want):
                source = f"dim={want} was requested" if width is not None else f"the first dataset has {want}"
                raise DataError(
                    f"features of scan {key[0]!r} viewpoint {key[1]!r} have stored width {shape[1]}, "
                    f"but {source}",
                    path=path,
                    item=key,
                )
            # Slicing in h5py reads only this (36, want) block; the cast happens on a 36-row array,
            # so peak memory stays at the preallocated table plus one panorama.
            with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported below
                block = np.asarray(dataset[:, :want], dtype=np.float32)
            if not np.isfinite(block).all():
                raise DataError(
                    f"features of scan {key[0]!r} viewpoint {key[1]!r} hold NaN or inf "
                    "(or values beyond float32)",
                    path=path,
                    item=key,
                )
            with np.errstate(over="ignore"):
                data[r] = block
            if target != np.float32 and not np.isfinite(data[r]).all():
                raise DataError(
                    f"features of scan {key[0]!r} viewpoint {key[1]!r} overflow {target.name}",
                    path=path,
                    item=key,
                )
            filled[r] = True

    raise_if_missing(filled, keys, path)
    if data is None:
        data = np.empty((0, NUM_VIEWS, 0), dtype=target)
    skipped = members - int(filled.sum())
    log_skipped(path, skipped, len(keys))
    return FeatureTable(keys, data, source=str(path), skipped_rows=skipped)
