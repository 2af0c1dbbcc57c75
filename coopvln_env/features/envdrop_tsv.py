"""Reader for the R2R / EnvDrop / CLIP-ViL feature TSV (VLN-CONVENTIONS section 3).

Format: tab separated, no header, one line per viewpoint with the fields
``scanId, viewpointId, image_w, image_h, vfov, features``, where ``features`` is the standard
base64 of a little-endian float32 C-order ``(36, D)`` array (D = 2048 for ResNet-152, 512 / 640 /
1024 for the CLIP TSVs). A full file holds every included viewpoint of all 90 scans (~10.5k lines,
~4 GB for ResNet), so the reader streams it once, decodes only the expected rows and writes them
straight into a preallocated ``(R, 36, D)`` array.
"""

from __future__ import annotations

import base64
import binascii
import csv
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from coopvln_env.errors import DataError
from coopvln_env.features.table import (
    NUM_VIEWS,
    FeatureTable,
    check_dim,
    check_path,
    log_skipped,
    normalize_keys,
    raise_if_missing,
    storage_dtype,
)

TSV_FIELDS: tuple[str, ...] = ("scanId", "viewpointId", "image_w", "image_h", "vfov", "features")
"""Column order of the EnvDrop TSV (it has no header row)."""

_FLOAT_BYTES = 4


def _raise_csv_field_limit() -> None:
    """Lift the csv field limit: one 2048-d row is ~393k base64 chars, above the 131,072 default.

    ``sys.maxsize`` overflows the C long on some platforms (Windows), hence the halving loop.
    """
    limit = sys.maxsize
    while True:
        try:
            csv.field_size_limit(limit)
            return
        except OverflowError:
            limit //= 2


def decode_features(encoded: str) -> np.ndarray:
    """Decode one ``features`` field into a flat little-endian float32 array.

    Raises:
        binascii.Error: on characters outside the standard base64 alphabet or bad padding.
        ValueError: if the byte count is not a whole number of float32 values.
    """
    raw = base64.b64decode(encoded, validate=True)
    if len(raw) % _FLOAT_BYTES:
        raise ValueError(f"{len(raw)} bytes is not a whole number of float32 values")
    return np.frombuffer(raw, dtype="<f4")


def read_envdrop_tsv(
    path: str | Path,
    expected_keys: Iterable[Sequence[str]],
    *,
    dim: int | None = None,
    dtype: object = "float32",
) -> FeatureTable:
    """Read the expected rows of an EnvDrop-format feature TSV.

    Args:
        path: the ``.tsv`` file.
        expected_keys: ``(scan, viewpoint)`` of each wanted row, in row order (the graph nodes of
            the loaded scans, in world order).
        dim: required feature width D; None infers it from the first expected row and then
            requires every row to match.
        dtype: storage dtype, ``"float32"`` or ``"float16"``.

    Returns:
        A table whose row r is ``expected_keys[r]``. Lines of other keys are skipped, counted in
        ``skipped_rows`` and logged at INFO; their features are not decoded.

    Raises:
        DataError: naming the file and the line for a malformed line (field count, base64), naming
            the file and the key for a wrong width / a row not divisible into 36 views / NaN or
            inf / a key given twice, and listing the expected keys the file lacks.
    """
    path = check_path(path)
    keys = normalize_keys(expected_keys)
    target = storage_dtype(dtype)
    row_of = {key: r for r, key in enumerate(keys)}
    filled = np.zeros(len(keys), dtype=bool)
    dim = check_dim(dim)
    data: np.ndarray | None = None
    if dim is not None:
        data = np.empty((len(keys), NUM_VIEWS, dim), dtype=target)
    skipped = 0

    _raise_csv_field_limit()
    with path.open("r", newline="", encoding="ascii", errors="strict") as handle:
        reader = csv.reader(handle, delimiter="\t")
        try:
            for fields in reader:
                line = reader.line_num
                if not fields:
                    continue  # a blank line (e.g. a trailing newline pair) carries no row
                if len(fields) != len(TSV_FIELDS):
                    raise DataError(
                        f"line {line} has {len(fields)} tab-separated fields, expected {len(TSV_FIELDS)} "
                        f"({', '.join(TSV_FIELDS)}); is this an EnvDrop feature TSV?",
                        path=path,
                        item=f"line {line}",
                    )
                key = (fields[0], fields[1])
                r = row_of.get(key)
                if r is None:
                    skipped += 1
                    continue
                if filled[r]:
                    raise DataError(
                        f"line {line} repeats scan {key[0]!r} viewpoint {key[1]!r}", path=path, item=key
                    )
                try:
                    flat = decode_features(fields[5])
                except (binascii.Error, ValueError) as exc:
                    raise DataError(
                        f"line {line} (scan {key[0]!r} viewpoint {key[1]!r}): features field is not "
                        f"base64 of float32 values: {exc}",
                        path=path,
                        item=key,
                    ) from exc
                if flat.size == 0 or flat.size % NUM_VIEWS:
                    raise DataError(
                        f"line {line}: features of scan {key[0]!r} viewpoint {key[1]!r} hold {flat.size} "
                        f"floats, not divisible into {NUM_VIEWS} views",
                        path=path,
                        item=key,
                    )
                width = flat.size // NUM_VIEWS
                if data is None:
                    data = np.empty((len(keys), NUM_VIEWS, width), dtype=target)
                if width != data.shape[2]:
                    source = "the requested dim" if dim is not None else "the first row read"
                    raise DataError(
                        f"line {line}: features of scan {key[0]!r} viewpoint {key[1]!r} have width {width}, "
                        f"but {source} has width {data.shape[2]}",
                        path=path,
                        item=key,
                    )
                block = flat.reshape(NUM_VIEWS, width)
                if not np.isfinite(block).all():
                    raise DataError(
                        f"line {line}: features of scan {key[0]!r} viewpoint {key[1]!r} hold NaN or inf",
                        path=path,
                        item=key,
                    )
                with np.errstate(over="ignore"):  # overflow is reported below, not warned
                    data[r] = block
                if target != np.float32 and not np.isfinite(data[r]).all():
                    raise DataError(
                        f"line {line}: features of scan {key[0]!r} viewpoint {key[1]!r} overflow {target.name}",
                        path=path,
                        item=key,
                    )
                filled[r] = True
        except csv.Error as exc:
            raise DataError(f"line {reader.line_num} is not valid TSV: {exc}", path=path) from exc
        except UnicodeDecodeError as exc:
            raise DataError(
                f"non-ASCII bytes after line {reader.line_num}; not an EnvDrop feature TSV", path=path
            ) from exc

    raise_if_missing(filled, keys, path)
    if data is None:  # no expected keys and no dim: an empty table
        data = np.empty((0, NUM_VIEWS, 0), dtype=target)
    log_skipped(path, skipped, len(keys))
    return FeatureTable(keys, data, source=str(path), skipped_rows=skipped)
