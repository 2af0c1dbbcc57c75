"""The memory-mapped feature format: ``FEATS.npy`` plus its key index ``FEATS.keys.txt``.

``FEATS.npy`` is a plain ``.npy`` array of shape ``(R*36 + 1, D)``, float32 or float16: row
``r*36 + view`` is view ``view`` of key ``r`` and the last row is zero. That is exactly the flat
table the core gathers from (padded candidate slots read the zero row), so a world maps the file
with ``mmap_mode="r"`` and every core, ParallelEnv, evaluator and trainer of the process — and
every process on the machine, through the page cache — reads the same pages: no copy at all.
``FEATS.keys.txt`` holds one ``"{scan}_{viewpoint}"`` key per line, in row order.

Loading trusts the file's values (``convert_features`` checked them when it wrote the file, and
reading 2.5 GB to check again would defeat the point of mapping it); it checks shapes, dtype, the
key index and the zero padding row. Write one with ``coopvln data convert-features``.
"""

from __future__ import annotations

import csv
import logging
import os
from pathlib import Path

import numpy as np

from coopvln_env.errors import DataError
from coopvln_env.features._checks import FeatureRequest, check_path, check_width, raise_if_missing
from coopvln_env.features.table import ExpectedKeys, FeatureTable, Key, key_string, storage_dtype
from coopvln_env.graph.geometry import NUM_VIEWS
from coopvln_env.io import atomic_write_all, read_text

logger = logging.getLogger(__name__)

KEYS_SUFFIX = ".keys.txt"
"""The key index beside ``FEATS.npy`` is ``FEATS.keys.txt``."""


def keys_path(npy_path: str | Path) -> Path:
    """Where the key index of ``npy_path`` lives."""
    p = Path(npy_path)
    return p.with_name(p.stem + KEYS_SUFFIX)


def read_npy_features(
    path: str | Path, expected_keys: ExpectedKeys, *, dim: int | None = None, dtype: object = "float32"
) -> FeatureTable:
    """Map a converted ``.npy`` feature file; a view of the file, not a copy, when its dtype is ``dtype``.

    Unlike the other readers, the table keeps the file's rows and their order (rows of scans that
    are not loaded are mapped but never touched, so they cost no memory): a subset of rows could
    not be a view. Rows are looked up by key (`FeatureTable.index`), as the core does.

    Raises:
        DataError: naming the file for a missing or malformed array or key index, a wrong width,
            a non-zero padding row, and listing the expected keys the file lacks.
    """
    path = check_path(path)
    request = FeatureRequest.make(expected_keys, dim, dtype)
    names = _read_key_index(path)
    try:
        flat = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot map as .npy: {exc}", path=path) from exc
    if flat.ndim != 2 or flat.shape[0] != len(names) * NUM_VIEWS + 1:
        raise DataError(
            f"array must have shape ({len(names) * NUM_VIEWS + 1}, D) for the {len(names)} keys of "
            f"{keys_path(path).name}, got {flat.shape}",
            path=path,
        )
    if flat.dtype.kind != "f":
        raise DataError(f"features are stored as {flat.dtype}, expected a float dtype", path=path)
    keys = [_split_key(name, path) for name in names]
    name_set = set(names)
    filled = np.array([key_string(*k) in name_set for k in request.keys], dtype=bool)
    raise_if_missing(filled, request.keys, path)
    if request.keys:
        check_width(request.keys[0], int(flat.shape[1]), request.dim, path)
    if flat.dtype != request.dtype:
        logger.info("%s stores %s: casting to %s in memory (a copy)", path, flat.dtype, request.dtype)
        with np.errstate(over="ignore"):
            flat = np.asarray(flat, dtype=request.dtype)
    skipped = len(names) - len(request.keys)
    table = FeatureTable.from_flat(keys, flat, source=str(path), skipped_rows=skipped)
    if isinstance(flat, np.memmap) and flat.flags.c_contiguous:
        table.row_file = NpyRowFile(path, int(flat.offset), flat.shape, flat.dtype)
    return table


class NpyRowFile:
    """Rows of a ``.npy`` table read with ``pread`` into the caller's memory, never mapped.

    Why: a page of a mapped file counts in the process's RSS once touched, and Linux maps the
    page cache in large folios (up to megabytes), so gathering a few thousand scattered 8 KB rows
    of a mapped 2.5 GB table made nearly all of it resident in the trainer (measured: 2,000
    random rows mapped 1.7 GB; ``madvise(MADV_RANDOM)`` changed nothing). Read with ``pread``,
    the file stays in the page cache (shared by every process of the machine, reclaimable) and
    the process holds only the rows it gathered. The trainer's agent reads its rows this way
    (``obs_mode="indices"``); the core's own gathers (features mode) read the mapping.

    Attributes:
        path: the ``.npy`` file; ``offset``: its data offset; ``shape``, ``dtype``: the array's.
    """

    def __init__(self, path: str | Path, offset: int, shape: tuple[int, ...], dtype: np.dtype):
        self.path = Path(path)
        self.offset = int(offset)
        self.shape = (int(shape[0]), int(shape[1]))
        self.dtype = np.dtype(dtype)
        self.row_bytes = self.shape[1] * self.dtype.itemsize
        self._fd: int | None = None
        self._open()  # now: the file the table was mapped from, even if it is replaced later

    def _open(self) -> int:
        if self._fd is None:
            self._fd = os.open(self.path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
        return self._fd

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_fd"] = None  # a descriptor does not travel; the copy opens the file again
        return state

    def __del__(self) -> None:
        fd, self._fd = getattr(self, "_fd", None), None
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass

    def __len__(self) -> int:
        return self.shape[0]

    def array(self) -> np.ndarray:
        """The whole table, mapped (for a copy to another device)."""
        return np.load(self.path, mmap_mode="r", allow_pickle=False)

    def take(self, rows: np.ndarray) -> np.ndarray:
        """``table[rows]`` as a new ``(*rows.shape, D)`` array of the file's dtype (the same bytes).

        Each distinct row is read from the file once, straight into its first place in the
        output; repeats (the padding row, agents at the same node) are copied from there.

        Raises:
            IndexError: a row outside the table (negative rows count from the end, as in numpy).
            DataError: the file is shorter than its header says.
        """
        rows = np.asarray(rows)
        flat = rows.reshape(-1).astype(np.int64, copy=True)
        n, width = self.shape
        flat[flat < 0] += n
        if flat.size and (flat.min() < 0 or flat.max() >= n):
            raise IndexError(f"row out of range for a table of {n} rows")
        out = np.empty((flat.size, width), dtype=self.dtype)
        if flat.size:
            uniq, first, inverse = np.unique(flat, return_index=True, return_inverse=True)
            self._read_rows(uniq, first, out)
            source = first[inverse.reshape(-1)]
            repeat = np.flatnonzero(source != np.arange(flat.size))
            if repeat.size:
                out[repeat] = out[source[repeat]]
        return out.reshape(rows.shape + (width,))

    def _read_rows(self, rows: np.ndarray, at: np.ndarray, out: np.ndarray) -> None:
        """File rows ``rows`` into ``out[at]``, one ``pread`` each."""
        fd, rb = self._open(), self.row_bytes
        view = memoryview(out).cast("B")
        for row, dst in zip(rows.tolist(), at.tolist()):
            pos, lo, hi = self.offset + row * rb, dst * rb, (dst + 1) * rb
            while lo < hi:
                got = os.preadv(fd, [view[lo:hi]], pos)
                if got <= 0:
                    raise DataError("file is shorter than its .npy header says", path=self.path)
                lo, pos = lo + got, pos + got


def _read_key_index(path: Path) -> list[str]:
    kpath = keys_path(path)
    if not kpath.is_file():
        raise DataError(f"key index {kpath.name} not found beside the .npy", path=path)
    names = read_text(kpath, "feature key index").splitlines()
    if len(set(names)) != len(names):
        raise DataError("key index lists a key twice", path=kpath)
    return names


def _split_key(name: str, path: Path) -> Key:
    """``"{scan}_{viewpoint}"`` back into its pair (Matterport scan ids hold no underscore)."""
    scan, sep, viewpoint = name.partition("_")
    if not sep or not scan or not viewpoint:
        raise DataError(f"key {name!r} is not '{{scan}}_{{viewpoint}}'", path=keys_path(path))
    return scan, viewpoint


def source_keys(path: str | Path, kind: str) -> list[Key]:
    """Every ``(scan, viewpoint)`` a feature file holds, in file order, without decoding features."""
    path = check_path(path)
    if kind == "tsv":
        from coopvln_env.features.envdrop_tsv import _raise_csv_field_limit

        _raise_csv_field_limit()
        with path.open("r", newline="", encoding="ascii", errors="replace") as handle:
            return [(f[0], f[1]) for f in csv.reader(handle, delimiter="\t") if len(f) >= 2]
    if kind == "hdf5":
        from coopvln_env.features.hdf5 import import_h5py

        try:
            with import_h5py().File(path, "r") as f:
                names = list(f.keys())
        except OSError as exc:
            raise DataError(f"cannot read as HDF5: {exc}", path=path) from exc
    elif kind == "npz":
        from coopvln_env.features.procedural_npz import NPZ_KEYS_ARRAY

        try:
            with np.load(path, allow_pickle=False) as archive:
                names = archive[NPZ_KEYS_ARRAY].tolist()
        except (OSError, ValueError, KeyError) as exc:
            raise DataError(f"cannot read the keys of the .npz: {exc}", path=path) from exc
    else:
        raise DataError(f"cannot convert a {kind} source", path=path)
    return [_split_key(str(n), path) for n in names]


def write_npy_features(table: FeatureTable, out: str | Path) -> Path:
    """Write ``table`` as ``out`` (``.npy``, the padded flat layout) and its key index."""
    out = Path(out)
    if out.suffix.lower() != ".npy":
        raise DataError("the output of convert-features must end in .npy", path=out)
    storage_dtype(table.dtype)
    flat = table.flat_rows()
    index = "".join(key_string(*k) + "\n" for k in table.keys).encode("utf-8")
    # Both files are written in full before either replaces an old one: a full disk leaves the
    # old pair (or nothing) and no temp file; never an .npy without its key index.
    atomic_write_all(
        [
            (out, lambda f: np.save(f, flat, allow_pickle=False), "feature file"),
            (keys_path(out), lambda f: f.write(index), "feature key index"),
        ]
    )
    return out
