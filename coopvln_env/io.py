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
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from coopvln_env.errors import DataError

_JSON_TYPE_NAMES = {list: "a JSON list", dict: "a JSON object"}
TEMP_SUFFIX = ".tmp"
"""Suffix of :func:`atomic_write`'s temp files (``.{name}.{random}.tmp``), for :func:`remove_stale_temps`."""
MAX_TEXT_BYTES = 1 << 30
"""Text files above this size are refused unread (the largest R2R split is ~10 MB); reading a huge
wrong file whole would cost several times its size in memory."""


def check_file(path: str | os.PathLike[str], what: str = "file") -> Path:
    """``path`` as a Path if it is an existing regular file; else a `DataError` saying what it is.

    Tells a missing file, a directory, a symlink loop and a special file apart, so that every
    reader of the package names the same problem the same way before it opens anything.
    """
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise DataError(f"{what} not found", path=path) from None
    except OSError as exc:  # ELOOP (a symlink loop), EACCES on a parent, ENAMETOOLONG, ...
        raise DataError(f"cannot open {what}: {exc.strerror or exc}", path=path) from None
    if stat.S_ISDIR(st.st_mode):
        raise DataError(f"{what} is a directory, not a file", path=path)
    if not stat.S_ISREG(st.st_mode):
        raise DataError(f"{what} is not a regular file", path=path)
    return path


def read_text(path: str | os.PathLike[str], what: str = "file") -> str:
    """The UTF-8 text of ``path``; a `DataError` naming the file (and ``what`` it is) otherwise.

    Args:
        path: the file.
        what: what the file is, for the message (``"R2R split file"``, ``"vocabulary file"``).
    """
    path = check_file(path, what)
    if path.stat().st_size > MAX_TEXT_BYTES:
        raise DataError(f"{what} is larger than {MAX_TEXT_BYTES >> 20} MiB; not read", path=path)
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


def atomic_write(
    path: str | os.PathLike[str],
    write: Callable[[IO[Any]], None],
    mode: str = "wb",
    *,
    verify: Callable[[Path], None] | None = None,
    previous: str | os.PathLike[str] | None = None,
) -> Path:
    """Call ``write(f)`` on a temp file beside ``path`` and move it into place.

    Args:
        path: the file to write.
        write: writes the content into the open temp file.
        mode: the temp file's open mode.
        verify: called on the finished temp file before it replaces ``path`` (raise to keep the old).
        previous: where the old ``path`` goes before the new one takes its place (kept until the
            new file is verified; a crash in between leaves ``previous`` and no ``path``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMP_SUFFIX)
    try:
        os.fchmod(fd, 0o666 & ~current_umask())  # mkstemp makes 0600; results get the user's mode
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if verify is not None:
            verify(Path(tmp))
        if previous is not None and path.exists():
            os.replace(path, previous)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def current_umask() -> int:
    """The process umask (read by setting and restoring it: POSIX has no read-only call)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def remove_stale_temps(directory: str | os.PathLike[str]) -> list[Path]:
    """Delete the temp files :func:`atomic_write` leaves when its process is killed; returns them.

    Only call it on a directory no other process writes into (a locked run directory).
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    stale = [p for p in directory.glob(f".*{TEMP_SUFFIX}") if p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` for what our records hold besides JSON types: numpy scalars and
    arrays become plain numbers and lists, paths strings; anything else is a TypeError."""
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))
