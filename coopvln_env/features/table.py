"""`FeatureTable`: the one in-memory form of every per-view feature source.

Every reader (EnvDrop TSV, HAMT/DUET HDF5, procedural ``.npz``, geometric) returns a
`FeatureTable` whose row ``r`` is the ``r``-th expected key, so the layers above can address
features by row number (the vectorised core gathers ``data[rows, views]``) without caring where
the features came from. The checks all readers share live in `coopvln_env.features._checks`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from coopvln_env.errors import ConfigError, DataError
from coopvln_env.graph.geometry import NUM_VIEWS

__all__ = [
    "NUM_VIEWS",
    "STORAGE_DTYPES",
    "FeatureTable",
    "ExpectedKeys",
    "Key",
    "check_finite_rows",
    "describe_key",
    "key_string",
    "normalize_keys",
    "storage_dtype",
]

STORAGE_DTYPES: tuple[str, ...] = ("float32", "float16")
"""Dtypes a table may store; float16 halves memory for large features (e.g. 2048-d ResNet)."""

Key = tuple[str, str]
"""A feature key: (scan id, viewpoint id)."""

ExpectedKeys = Iterable[Sequence[str]]
"""What every reader is asked for: ``(scan, viewpoint)`` of each wanted row, in row order (the graph
nodes of the loaded scans, in world order)."""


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


def describe_key(key: Key) -> str:
    """How error messages name one row."""
    return f"features of scan {key[0]!r} viewpoint {key[1]!r}"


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
        row_file: for a table mapped from a ``.npy`` file, a reader of `flat_rows` rows from the
            file that does not map it (`coopvln_env.features.npy.NpyRowFile`); else None.
    """

    __slots__ = ("_flat", "data", "index", "keys", "row_file", "skipped_rows", "source")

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
        self._flat: np.ndarray | None = None
        self.row_file = None

    @classmethod
    def from_flat(
        cls, keys: Sequence[Key], flat: np.ndarray, *, source: str = "", skipped_rows: int = 0
    ) -> FeatureTable:
        """A table over a ``(R*36 + 1, D)`` array whose last row is zero, without a copy.

        That is the layout the core gathers from (padded candidate slots read the zero row), so
        readers that fill such a buffer, or memory-map one from disk, hand it over as it is.

        Raises:
            DataError: on a shape that does not fit the keys, or a non-zero padding row.
        """
        rows = len(keys) * NUM_VIEWS + 1
        if flat.ndim != 2 or flat.shape[0] != rows:
            raise DataError(
                f"flat feature array must have shape ({rows}, D) for {len(keys)} keys, got {flat.shape}",
                path=source or None,
            )
        if np.any(flat[-1]):
            raise DataError(
                "the padding row (the last row) of a flat feature array must be zero", path=source
            )
        table = cls(
            keys,
            flat[:-1].reshape(len(keys), NUM_VIEWS, flat.shape[1]),
            source=source,
            skipped_rows=skipped_rows,
        )
        table._flat = flat
        return table

    def flat_rows(self) -> np.ndarray:
        """The features as ``(R*36 + 1, D)``: row ``r*36 + view``, then a zero padding row.

        The same memory as `data` (a view) for tables read into or mapped from that layout; any
        other table is moved into it once, and `data` becomes a view of it, so one copy stays.
        """
        if self._flat is None:
            r, _, d = self.data.shape
            flat = np.empty((r * NUM_VIEWS + 1, d), dtype=self.data.dtype)
            flat[:-1] = self.data.reshape(-1, d)
            flat[-1] = 0
            self._flat = flat
            self.data = flat[:-1].reshape(self.data.shape)
        return self._flat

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
# The row check the table itself needs; the readers' other checks are in `_checks`.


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
            f"{describe_key(keys[bad])} {reason} ({int((~finite).sum())} such rows)",
            path=source,
            item=keys[bad],
        )
