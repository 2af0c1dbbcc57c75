"""What every feature reader checks, written once so that each error reads the same in every format.

A reader starts with `FeatureRequest.make` (expected keys, storage dtype, width), checks each
source row with `check_stored_dtype` and a `RowWriter` (missing viewpoint, wrong width, NaN / inf,
overflow on the cast, a key given twice), and ends with `RowWriter.table`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coopvln_env.errors import ConfigError, DataError
from coopvln_env.features.table import (
    ExpectedKeys,
    FeatureTable,
    Key,
    describe_key,
    normalize_keys,
    storage_dtype,
)
from coopvln_env.graph.geometry import NUM_VIEWS
from coopvln_env.io import check_file

logger = logging.getLogger(__name__)

MISSING_KEYS_SHOWN = 5
"""How many missing keys an error message lists before giving only the count."""


def check_dim(dim: int | None) -> int | None:
    """Validate a requested feature width: None or a positive integer, else a ConfigError."""
    if dim is None:
        return None
    if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim <= 0:
        raise ConfigError(f"feature dim must be a positive integer or None, got {dim!r}")
    return int(dim)


def check_path(path: str | Path) -> Path:
    """Return ``path`` as a Path, raising a `DataError` naming it when it is not a file."""
    return check_file(path, "feature file")


@dataclass(frozen=True)
class FeatureRequest:
    """The preamble every reader shares: which rows, stored how, how wide."""

    keys: list[Key]
    dtype: np.dtype
    dim: int | None

    @classmethod
    def make(cls, expected_keys: ExpectedKeys, dim: int | None, dtype: object) -> FeatureRequest:
        """Check the caller's arguments (DataError for bad keys, ConfigError for dim / dtype)."""
        return cls(normalize_keys(expected_keys), storage_dtype(dtype), check_dim(dim))


def check_stored_dtype(dtype: np.dtype, path: Path, key: Key | None = None, what: str = "") -> None:
    """Features must be stored as floats: an integer array is a quantised or mislabelled file,
    and casting it would silently change the values."""
    if dtype.kind != "f":
        subject = what or (describe_key(key) if key is not None else "features")
        raise DataError(f"{subject} are stored as {dtype}, expected a float dtype", path=path, item=key)


def check_width(
    key: Key,
    width: int,
    want: int | None,
    path: Path,
    *,
    where: str = "",
    sliceable: bool = False,
    first: bool = False,
) -> None:
    """Raise unless a row of ``width`` stored columns gives the ``want`` the table holds.

    Args:
        key: the row, for the message.
        width: columns the source holds.
        want: the requested ``dim`` or, with ``first``, the width of the first row read.
        path: the file.
        where: prefix naming the place in the file (``"line 7: "``).
        sliceable: extra columns may be cut off (the HDF5 ImageNet logits), when ``dim`` asked so.
        first: ``want`` comes from the first row rather than from ``dim``.
    """
    if want is None:
        return
    ok = width >= want if sliceable and not first else width == want
    if not ok:
        stored = "stored " if sliceable else ""
        source = f"the first row read has width {want}" if first else f"dim={want} was requested"
        raise DataError(
            f"{where}{describe_key(key)} have {stored}width {width}, but {source}", path=path, item=key
        )


def repeated_key(key: Key, path: Path, where: str = "") -> DataError:
    """The error for a source that gives one expected key twice (which row would be meant?)."""
    return DataError(
        f"{where}scan {key[0]!r} viewpoint {key[1]!r} repeats an earlier row (a key given twice)",
        path=path,
        item=key,
    )


def raise_if_missing(filled: np.ndarray, keys: Sequence[Key], source: object) -> None:
    """Raise a `DataError` listing the expected keys (``filled`` False) the source did not provide."""
    missing = np.flatnonzero(~filled)
    if missing.size == 0:
        return
    shown = [keys[int(r)] for r in missing[:MISSING_KEYS_SHOWN]]
    more = f" and {missing.size - len(shown)} more" if missing.size > len(shown) else ""
    raise DataError(
        f"{missing.size} of {len(keys)} expected (scan, viewpoint) keys have no features: "
        f"{', '.join(f'({s}, {v})' for s, v in shown)}{more}; the feature file does not cover the "
        "scans being loaded",
        path=source,
        item=shown[0],
    )


def log_skipped(source: object, skipped: int, found: int) -> None:
    """Log at INFO how many source rows were not expected, so nothing is dropped silently."""
    if skipped:
        logger.info(
            "%s: skipped %d rows whose (scan, viewpoint) is not expected (other scans or viewpoints "
            "outside the graph); kept %d",
            source,
            skipped,
            found,
        )
    else:
        logger.debug("%s: read %d rows, none skipped", source, found)


class RowWriter:
    """Fills the preallocated ``(R, 36, D)`` table one row at a time, with the shared row checks.

    The width is the requested ``dim`` or, without one, that of the first row written.
    """

    def __init__(self, request: FeatureRequest, path: Path) -> None:
        self.request = request
        self.path = path
        self.filled = np.zeros(len(request.keys), dtype=bool)
        self.data: np.ndarray | None = None
        self.flat: np.ndarray | None = None
        if request.dim is not None:
            self._allocate(request.dim)

    def _allocate(self, width: int) -> np.ndarray:
        """Rows go straight into the core's padded layout (see `FeatureTable.from_flat`): no copy later."""
        r = len(self.request.keys)
        self.flat = np.empty((r * NUM_VIEWS + 1, width), dtype=self.request.dtype)
        self.flat[-1] = 0
        self.data = self.flat[:-1].reshape(r, NUM_VIEWS, width)
        return self.data

    def take_width(self, r: int, width: int, *, where: str = "", sliceable: bool = False) -> int:
        """Check a row of ``width`` stored columns; return how many of them to keep."""
        if self.data is None:
            self._allocate(width)
            return width
        want = int(self.data.shape[2])
        first = self.request.dim is None
        check_width(
            self.request.keys[r], width, want, self.path, where=where, sliceable=sliceable, first=first
        )
        return want

    def put(self, r: int, block: np.ndarray, *, where: str = "", nonfinite: str = "hold NaN or inf") -> None:
        """Store the float32 ``(36, D)`` block of row ``r``: it must be new, finite and fit the dtype."""
        key = self.request.keys[r]
        if self.filled[r]:
            raise repeated_key(key, self.path, where)
        if not np.isfinite(block).all():
            raise DataError(f"{where}{describe_key(key)} {nonfinite}", path=self.path, item=key)
        data = self.data if self.data is not None else self._allocate(block.shape[1])
        with np.errstate(over="ignore"):  # overflow is reported below, not warned
            data[r] = block
        target = self.request.dtype
        if target != np.float32 and not np.isfinite(data[r]).all():
            raise DataError(f"{where}{describe_key(key)} overflow {target.name}", path=self.path, item=key)
        self.filled[r] = True

    def table(self, skipped: int) -> FeatureTable:
        """The finished table; a DataError listing the expected keys the file lacks."""
        raise_if_missing(self.filled, self.request.keys, self.path)
        log_skipped(self.path, skipped, len(self.request.keys))
        if self.flat is None:  # no expected keys and no dim: an empty table
            data = np.empty((0, NUM_VIEWS, 0), dtype=self.request.dtype)
            return FeatureTable(self.request.keys, data, source=str(self.path), skipped_rows=skipped)
        return FeatureTable.from_flat(
            self.request.keys, self.flat, source=str(self.path), skipped_rows=skipped
        )
