"""Reader for the HAMT / DUET feature HDF5 (VLN-CONVENTIONS section 3).

Format: one dataset per viewpoint at the root, named ``"{scan}_{viewpoint}"``, shape
``(36, D_stored)`` in viewIndex order, written with ``dtype='float'`` (so float64) and gzip. With
``--out_image_logits`` the writer appends the 1000 ImageNet logits (D_stored = 768 + 1000), which
is why the readers slice ``[:, :dim]`` and cast rather than trust the stored width or dtype.

h5py is an optional dependency (``pip install coopvln[hdf5]``) and is imported only when an HDF5
file is actually read.
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import numpy as np

from coopvln_env.errors import DataError
from coopvln_env.features._checks import FeatureRequest, RowWriter, check_path, check_stored_dtype
from coopvln_env.features.table import ExpectedKeys, FeatureTable, describe_key, key_string
from coopvln_env.graph.geometry import NUM_VIEWS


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
    path: str | Path, expected_keys: ExpectedKeys, *, dim: int | None = None, dtype: object = "float32"
) -> FeatureTable:
    """Read the expected viewpoints of a HAMT/DUET feature HDF5.

    Args:
        path: the ``.h5`` / ``.hdf5`` file.
        expected_keys, dtype: as for `coopvln_env.features.load_features`; stored floats of any
            width are cast, integer datasets refused (quantised features are not raw ones).
        dim: keep the first ``dim`` columns of each dataset (768 drops the ImageNet logits);
            None keeps the stored width, which must then be the same for every dataset.

    Returns:
        A table whose row r is ``expected_keys[r]``. Root members that are not expected keys are
        skipped, counted in ``skipped_rows`` and logged at INFO.

    Raises:
        ImportError: when h5py is not installed.
        DataError: naming the file for an unreadable file, naming the file and the key for a
            dataset that is not ``(36, >= dim)`` float or holds NaN / inf, and listing the
            expected keys the file lacks.
    """
    h5py = import_h5py()
    path = check_path(path)
    writer = RowWriter(FeatureRequest.make(expected_keys, dim, dtype), path)
    try:
        handle = h5py.File(path, "r")
    except OSError as exc:
        raise DataError(f"cannot open as HDF5: {exc}", path=path) from exc
    with handle:
        members = len(handle)
        for r, key in enumerate(writer.request.keys):
            dataset = handle.get(key_string(*key))
            if dataset is not None:
                _read_dataset(h5py, dataset, r, writer)
    return writer.table(members - int(writer.filled.sum()))


def _read_dataset(h5py: ModuleType, dataset: object, r: int, writer: RowWriter) -> None:
    """Check one viewpoint's dataset and copy its first ``dim`` columns into row ``r``."""
    key, path = writer.request.keys[r], writer.path
    if not isinstance(dataset, h5py.Dataset):
        raise DataError(
            f"member for scan {key[0]!r} viewpoint {key[1]!r} is a group, not a dataset", path=path, item=key
        )
    shape = dataset.shape
    if len(shape) != 2 or shape[0] != NUM_VIEWS:
        raise DataError(
            f"{describe_key(key)} have shape {shape} dtype {dataset.dtype}, expected ({NUM_VIEWS}, D)",
            path=path,
            item=key,
        )
    check_stored_dtype(dataset.dtype, path, key)
    want = writer.take_width(r, shape[1], sliceable=True)
    # Slicing in h5py reads only this (36, want) block; the cast happens on a 36-row array,
    # so peak memory stays at the preallocated table plus one panorama.
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported by put
        block = np.asarray(dataset[:, :want], dtype=np.float32)
    writer.put(r, block, nonfinite="hold NaN or inf (or values beyond float32)")
