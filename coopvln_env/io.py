"""File reading and writing shared by every data file of the package.

Reads (`read_text`, `read_json`) map every way a file can be wrong (missing, a directory,
unreadable, not UTF-8, malformed JSON, the wrong top-level type) to one `DataError` naming the
file, so that graphs, splits, vocabularies and submissions all fail the same way.

Writes are atomic: a temp file in the same directory, fsync, then ``os.replace``. An interrupted
run leaves either the old file or the new one, never half a file, which is what vocabularies,
trajectory files, metrics and checkpoints all need.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from coopvln_env.errors import DataError

_JSON_TYPE_NAMES = {list: "a JSON list", dict: "a JSON object"}


def read_text(path: str | os.PathLike[str], what: str = "file") -> str:
    """The UTF-8 text of ``path``; a `DataError` naming the file (and ``what`` it is) otherwise.

    Args:
        path: the file.
        what: what the file is, for the message (``"R2R split file"``, ``"vocabulary file"``).
    """
    path = Path(path)
    if path.is_dir():
        raise DataError(f"{what} is a directory, not a file", path=path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(f"{what} not found", path=path) from None
    except UnicodeDecodeError as exc:
        raise DataError(f"{what} is not UTF-8 text: {exc}", path=path) from None
    except OSError as exc:
        raise DataError(f"cannot read {what}: {exc.strerror or exc}", path=path) from None


def read_json(path: str | os.PathLike[str], what: str = "JSON file", expect: type | None = None) -> Any:
    """Parse the JSON file ``path``; every failure is a `DataError` naming the file.

    Args:
        path: the file.
        what: what the file is, for the message.
        expect: ``list`` or ``dict``: the required top-level type; None accepts any.
    """
    path = Path(path)
    text = read_text(path, what)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(
            f"malformed JSON at line {exc.lineno} column {exc.colno} ({what}): {exc.msg}", path=path
        ) from None
    if expect is not None and not isinstance(data, expect):
        wanted = _JSON_TYPE_NAMES.get(expect, expect.__name__)
        raise DataError(f"{what} must hold {wanted}, got {type(data).__name__}", path=path)
    return data


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[Any]], None], mode: str = "wb") -> Path:
    """Call ``write(f)`` on a temp file beside ``path`` and move it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))
