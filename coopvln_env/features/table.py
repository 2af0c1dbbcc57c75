"""`FeatureTable`: the one in-memory form of every per-view feature source.

Every reader (EnvDrop TSV, HAMT/DUET HDF5, procedural ``.npz``, geometric) returns a
`FeatureTable` whose row ``r`` is the ``r``-th expected key, so the layers above can address
features by row number (the vectorised core gathers ``data[rows, views]``) without caring where
the features came from. The helpers at the bottom hold the checks that all readers share, so
that each error reads the same whatever the file format.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from coopvln_env.errors import ConfigError, DataError

logger = logging.getLogger(__name__)

NUM_VIEWS = 36
"""Discretised views per panorama: 12 headings x 3 elevations (VLN-CONVENTIONS section 2)."""

STORAGE_DTYPES: tuple[str, ...] = ("float32", "float16")
"""Dtypes a table may store; float16 halves memory for large features (e.g. 2048-d ResNet)."""

MISSING_KEYS_SHOWN = 5
"""How many missing keys an error message lists before giving only the count."""

Key = tuple[str, str]
"""A feature key: (scan id, viewpoint id)."""


def storage_dtype(dtype: object) -> np.dtype:
    """Normalise a storage dtype argument.

    Args:
        dtype: ``"float32"``, ``"float16"`` or the matching numpy dtype / type.

    Returns:
        The numpy dtype.

    Raises:
        ConfigError: for any other dtype; integer or float64 storage would either lose the
            features or double memory for no gain, so we refuse it early.
    """
    try:
        resolved: np.dtype = np.dtype(dtype)  # type: ignore[call-overload]
    except TypeError as exc:
        raise ConfigError(f"feature dtype must be one of {STORAGE_DTYPES}, got {dtype!r}") from exc
    if resolved.name not in STORAGE_DTYPES:
        raise ConfigError(f"feature dtype must be one of {STORAGE_DTYPES}, got {dtype!r}")
    return resolved


def check_dim(dim: int | None) -> int | None:
    """Validate a requested feature width.

    Raises:
        ConfigError: unless ``dim`` is None or a positive integer.
    """
    if dim is None:
        return None
    if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim <= 0:
        raise ConfigError(f"feature dim must be a positive integer or None, got {dim!r}")
    return int(dim)


def key_string(scan: str, viewpoint: str) -> str:
    """The ``"{scan}_{viewpoint}"`` key used by the TSV, HDF5 and ``.npz`` files."""
    return f"{scan}_{viewpoint}"


def normalize_keys(expected_keys: Iterable[Sequence[str]]) -> list[Key]:
    """Copy the caller's expected keys into a list of ``(scan, viewpoint)`` str tuples.

    Args:
        expected_keys: ``(scan, viewpoint)`` pairs, one per wanted row, in row order.

    Returns:
        The keys as a new list of tuples.

    Raises:
        DataError: if a key is not a pair of non-empty strings or appears twice; a duplicate
            would make ``row()`` ambiguous.
    """
    keys: list[Key] = []
    seen: set[Key] = set()
    for item in expected_keys:
        if (
            len(item) != 2
            or not isinstance(item[0], str)
            or not isinstance(item[1], str)
            or not item[0]
            or not item[1]
        ):
            raise DataError("an expected feature key must be a (scan, viewpoint) pair of strings", item=item)
        key = (item[0], item[1])
        if key in seen:
            raise DataError("expected feature key listed twice", item=key)
        seen.add(key)
        keys.append(key)
    return keys


class FeatureTable:
    """Per-view features of a set of viewpoints, one row per (scan, viewpoint).

    Attributes:
        keys: ``(scan, viewpoint)`` of each row, in the caller's order.
        data: ``(R, 36, D)`` C-contiguous float32 or float16 array; ``data[r, ix]`` is view ``ix``
            (heading ``(ix % 12) * 30`` deg, elevation ``(ix // 12 - 1) * 30`` deg) of key ``r``.
        index: key -> row.
        source: where the features came from (file path or ``"geometric"``), for messages.
        skipped_rows: rows of the source that were not expected (other scans, excluded
            viewpoints) and were therefore left out; kept so that callers and tests can see
            that nothing was dropped silently.
    """

    __slots__ = ("data", "index", "keys", "skipped_rows", "source")

    def __init__(
        self,
        keys: Sequence[Key],
        data: np.ndarray,
        *,
        source: str = "",
        skipped_rows: int = 0,
    ) -> None:
        """Wrap an array; checks the invariants the fast paths rely on.

        Args:
            keys: one ``(scan, viewpoint)`` per row of ``data``.
            data: ``(R, 36, D)`` float32 or float16 array; made C-contiguous if it is not.
            source: file path or source name, used in error messages.
            skipped_rows: number of source rows that were not expected.

        Raises:
            DataError: on a shape mismatch or a duplicate key.
            ConfigError: on an unsupported dtype.
        """
        keys = normalize_keys(keys)
        storage_dtype(data.dtype)
        if data.ndim != 3 or data.shape[0] != len(keys) or data.shape[1] != NUM_VIEWS:
            raise DataError(
                f"feature array must have shape ({len(keys)}, {NUM_VIEWS}, D), got {data.shape}",
                path=source or None,
            )
        self.keys: list[Key] = keys
        self.data: np.ndarray = np.ascontiguousarray(data)
        self.index: dict[Key, int] = {key: r for r, key in enumerate(keys)}
        self.source: str = source
        self.skipped_rows: int = int(skipped_rows)

    @property
    def dim(self) -> int:
        """Feature width D of one view."""
        return int(self.data.shape[2])

    @property
    def dtype(self) -> np.dtype:
        """Storage dtype (float32 or float16); `get` always returns float32."""
        return self.data.dtype

    @property
    def nbytes(self) -> int:
        """Bytes held by the feature array (the keys and index are not counted)."""
        return int(self.data.nbytes)

    def __len__(self) -> int:
        return len(self.keys)

    def __contains__(self, key: object) -> bool:
        return key in self.index

    def __repr__(self) -> str:
        return (
            f"FeatureTable(rows={len(self.keys)}, dim={self.dim}, dtype={self.dtype.name}, "
            f"source={self.source!r}, skipped_rows={self.skipped_rows})"
        )

    def row(self, scan: str, viewpoint: str) -> int:
        """Row of ``(scan, viewpoint)`` in `data`.

        Raises:
            DataError: naming the scan and viewpoint when the key is not in the table, which
                usually means the world and the feature file disagree on the scans loaded.
        """
        try:
            return self.index[(scan, viewpoint)]
        except KeyError:
            raise DataError(
                f"no features for scan {scan!r} viewpoint {viewpoint!r} in the table read from "
                f"{self.source or 'an array'} ({len(self.keys)} rows); is the scan loaded?",
                item=(scan, viewpoint),
            ) from None

    def get(self, scan: str, viewpoint: str) -> np.ndarray:
        """The ``(36, D)`` float32 features of one viewpoint.

        For float32 storage this is a read-only view (no copy, and a caller cannot corrupt the
        table by writing into it); for float16 storage it is a new float32 array.

        Raises:
            DataError: naming the scan and viewpoint when the key is unknown.
        """
        block: np.ndarray = self.data[self.row(scan, viewpoint)]
        if block.dtype == np.float32:
            view: np.ndarray = block.view()
            view.flags.writeable = False
            return view
        converted: np.ndarray = block.astype(np.float32)
        return converted

    def astype(self, dtype: object) -> FeatureTable:
        """The same table stored as ``dtype`` (float32 or float16); ``self`` if already so.

        Raises:
            ConfigError: for an unsupported dtype.
            DataError: if a value overflows float16 (|x| > 65504), naming the first such key.
        """
        target = storage_dtype(dtype)
        if target == self.data.dtype:
            return self
        with np.errstate(over="ignore"):  # overflow is reported by the check below, not warned
            data = self.data.astype(target)
        check_finite_rows(data, self.keys, self.source, reason="overflows float16")
        return FeatureTable(self.keys, data, source=self.source, skipped_rows=self.skipped_rows)


# ---------------------------------------------------------------------------------------------
# Checks shared by the readers.


def check_finite_rows(data: np.ndarray, keys: Sequence[Key], source: object, *, reason: str) -> None:
    """Raise a `DataError` naming the first row of ``data`` holding a NaN or an infinity.

    Args:
        data: ``(R, 36, D)`` features.
        keys: key of each row.
        source: file path for the message.
        reason: what a non-finite value means here (e.g. "holds NaN or inf").
    """
    if data.size == 0:
        return
    finite = np.isfinite(data).reshape(data.shape[0], -1).all(axis=1)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise DataError(
            f"features of scan {keys[bad][0]!r} viewpoint {keys[bad][1]!r} {reason} "
            f"({int((~finite).sum())} such rows)",
            path=source,
            item=keys[bad],
        )


def raise_if_missing(filled: np.ndarray, keys: Sequence[Key], source: object) -> None:
    """Raise a `DataError` listing the expected keys the source did not provide.

    Args:
        filled: ``(R,)`` bool, True where row r was found.
        keys: the expected keys.
        source: file path (or directory) for the message.
    """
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


def check_path(path: str | Path) -> Path:
    """Return ``path`` as a Path, raising a `DataError` naming it when it is not a file."""
    path = Path(path)
    if not path.is_file():
        raise DataError("feature file not found", path=path)
    return path
