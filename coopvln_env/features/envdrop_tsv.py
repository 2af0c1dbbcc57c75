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
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

from coopvln_env.errors import DataError
from coopvln_env.features._checks import FeatureRequest, RowWriter, check_path, repeated_key
from coopvln_env.features.table import ExpectedKeys, FeatureTable, Key, describe_key
from coopvln_env.graph.geometry import NUM_VIEWS

TSV_FIELDS: tuple[str, ...] = ("scanId", "viewpointId", "image_w", "image_h", "vfov", "features")
"""Column order of the EnvDrop TSV (it has no header row)."""

_FLOAT_BYTES = 4
MAX_FEATURE_DIM = 1 << 16
"""Widest feature row accepted (65,536 per view; real ones are 512 to 2,048)."""
MAX_LINE_CHARS = 4 * (NUM_VIEWS * MAX_FEATURE_DIM * _FLOAT_BYTES) // 3 + 4096
"""Longest line read: base64 of the widest row, plus the other fields."""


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
        DataError: if the byte count is not a whole number of float32 values.
    """
    raw = base64.b64decode(encoded, validate=True)
    if len(raw) % _FLOAT_BYTES:
        raise DataError(f"{len(raw)} bytes is not a whole number of float32 values")
    return np.frombuffer(raw, dtype="<f4")


def read_envdrop_tsv(
    path: str | Path, expected_keys: ExpectedKeys, *, dim: int | None = None, dtype: object = "float32"
) -> FeatureTable:
    """Read the expected rows of an EnvDrop-format feature TSV.

    Args:
        path: the ``.tsv`` file.
        expected_keys, dtype: as for `coopvln_env.features.load_features`.
        dim: required feature width D; None infers it from the first expected row and then
            requires every row to match.

    Returns:
        A table whose row r is ``expected_keys[r]``. Lines of other keys are skipped, counted in
        ``skipped_rows`` and logged at INFO; their features are not decoded.

    Raises:
        DataError: naming the file and the line for a malformed line (field count, base64), naming
            the file and the key for a wrong width / a row not divisible into 36 views / NaN or
            inf / a key given twice, and listing the expected keys the file lacks.
    """
    path = check_path(path)
    writer = RowWriter(FeatureRequest.make(expected_keys, dim, dtype), path)
    row_of = {key: r for r, key in enumerate(writer.request.keys)}
    skipped = 0
    _raise_csv_field_limit()
    try:
        handle = path.open("r", newline="", encoding="ascii", errors="strict")
    except OSError as exc:
        raise DataError(f"cannot read feature file: {exc.strerror or exc}", path=path) from None
    with handle:
        reader = csv.reader(_bounded_lines(handle, path), delimiter="\t")
        try:
            for fields in reader:  # a blank line (e.g. a trailing newline pair) has no fields
                if fields and not _read_line(fields, reader.line_num, row_of, writer):
                    skipped += 1
        except csv.Error as exc:
            raise DataError(f"line {reader.line_num} is not valid TSV: {exc}", path=path) from exc
        except UnicodeDecodeError as exc:
            raise DataError(
                f"non-ASCII bytes after line {reader.line_num}; not an EnvDrop feature TSV", path=path
            ) from exc
        except OSError as exc:
            raise DataError(f"cannot read feature file: {exc.strerror or exc}", path=path) from None
    return writer.table(skipped)


def _bounded_lines(handle: IO[str], path: Path) -> Iterator[str]:
    """The file's lines, refusing one longer than :data:`MAX_LINE_CHARS` before it is read whole.

    A file iterator reads a line whatever its length: a 1 GiB file without newlines would cost
    several GB before its single "line" is found to be no feature row.
    """
    line_no = 0
    while True:
        line = handle.readline(MAX_LINE_CHARS + 1)
        if not line:
            return
        line_no += 1
        if len(line) > MAX_LINE_CHARS:
            raise DataError(
                f"line {line_no} is longer than {MAX_LINE_CHARS} characters; not an EnvDrop feature TSV",
                path=path,
                item=f"line {line_no}",
            )
        yield line


def _read_line(fields: list[str], line: int, row_of: dict[Key, int], writer: RowWriter) -> bool:
    """Decode one TSV line into its row; False when its key is not expected (left undecoded)."""
    path = writer.path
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
        return False
    where = f"line {line}: "
    if writer.filled[r]:
        raise repeated_key(key, path, where)
    try:
        flat = decode_features(fields[5])
    except (binascii.Error, ValueError) as exc:
        raise DataError(
            f"{where}{describe_key(key)}: features field is not base64 of float32 values: {exc}",
            path=path,
            item=key,
        ) from exc
    if flat.size == 0 or flat.size % NUM_VIEWS:
        raise DataError(
            f"{where}{describe_key(key)} hold {flat.size} floats, not divisible into {NUM_VIEWS} views",
            path=path,
            item=key,
        )
    width = writer.take_width(r, flat.size // NUM_VIEWS, where=where)
    writer.put(r, flat.reshape(NUM_VIEWS, width), where=where)
    return True
