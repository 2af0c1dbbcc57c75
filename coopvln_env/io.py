"""File reading and writing shared by every data file of the package.

Reads (`read_text`, `read_json`) map every way a file can be wrong (missing, a directory,
unreadable, not UTF-8, malformed JSON, the wrong top-level type) to one `DataError` naming the
file, so that graphs, splits, vocabularies and submissions all fail the same way.

Writes are atomic: a temp file in the same directory, fsync, then ``os.replace``. An interrupted
run leaves either the old file or the new one, never half a file, which is what vocabularies,
trajectory files, metrics and checkpoints all need. A write that fails (a full disk, a read-only
filesystem, no permission, a file where a directory is wanted) is a `DiskFullError` or an
`OutputError` naming the file, with its temp file removed and the old file untouched.
"""

from __future__ import annotations

import errno
import json
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from coopvln_env.errors import DataError, DiskFullError, OutputError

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


DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)})
"""A write failing with one of these is a `DiskFullError`."""
_OUTPUT_REASONS = {
    errno.EROFS: "the filesystem is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.ENOTDIR: "a parent of it is a file, not a directory",
    errno.EEXIST: "a parent of it is a file, not a directory",
    errno.EISDIR: "it is a directory; remove it or choose another path",
    errno.ELOOP: "a symlink loop is on its path",
    errno.ENAMETOOLONG: "the name is too long",
}


def output_error(exc: OSError, path: str | os.PathLike[str], what: str = "file") -> OutputError:
    """The named error of a failed write of ``path``: `DiskFullError` for ENOSPC and EDQUOT, else
    an `OutputError` saying why (read-only, permission, not a directory); one already named is kept."""
    if isinstance(exc, OutputError):
        return exc
    code = exc.errno
    if code in DISK_FULL_ERRNOS or (code is None and _nearly_full(Path(path).parent)):
        return DiskFullError(
            f"no space left on the device to write the {what}; nothing was replaced: free space "
            "and run the same command again",
            path=path,
            errno=code,
        )
    reason = _OUTPUT_REASONS.get(code) if code is not None else None
    return OutputError(f"cannot write the {what}: {reason or exc.strerror or exc}", path=path, errno=code)


def _nearly_full(directory: Path) -> bool:
    """Whether the filesystem of ``directory`` has (almost) no space left: C-level writers such as
    ``ndarray.tofile`` report a short write as an OSError without errno ("N requested and M
    written"). Asked while the failed temp file still holds its bytes."""
    try:
        st = os.statvfs(directory)
    except (OSError, AttributeError):  # no statvfs on Windows
        return False
    return st.f_bavail * st.f_frsize < NEARLY_FULL_BYTES


NEARLY_FULL_BYTES = 64 * 1024
"""Free space below which a write failing without errno is taken for a full disk."""


def atomic_write(
    path: str | os.PathLike[str],
    write: Callable[[IO[Any]], None],
    mode: str = "wb",
    *,
    verify: Callable[[Path], None] | None = None,
    previous: str | os.PathLike[str] | None = None,
    what: str = "file",
) -> Path:
    """Call ``write(f)`` on a temp file beside ``path`` and move it into place.

    Args:
        path: the file to write.
        write: writes the content into the open temp file.
        mode: the temp file's open mode.
        verify: called on the finished temp file before it replaces ``path`` (raise to keep the old).
        previous: where the old ``path`` goes before the new one takes its place (kept until the
            new file is verified; a crash in between leaves ``previous`` and no ``path``).
        what: what the file is, for the error message.

    Raises:
        DiskFullError: the disk or the quota is full (ENOSPC, EDQUOT).
        OutputError: ``path`` cannot be written (read-only, permission, a parent that is a file,
            a directory in its place). In both cases no temp file is left and ``path`` is untouched.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMP_SUFFIX)
    except OSError as exc:
        raise output_error(exc, path, what) from exc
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
    except OSError as exc:
        error = output_error(exc, path, what)  # before the unlink: a full disk is still full
        Path(tmp).unlink(missing_ok=True)
        raise error from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_all(
    files: list[tuple[str | os.PathLike[str], Callable[[IO[Any]], None], str]],
) -> list[Path]:
    """Write files that belong together (a table and its index): ``(path, write, what)`` each.

    Every temp file is written and synced first; a failure there (a full disk) removes them all
    and leaves every old file as it was. Then the old versions of all files but the first are
    removed and the temps moved into place in order, so a kill between two renames leaves a
    missing file (a named error when read), never a new file beside an old partner.

    Raises:
        DiskFullError, OutputError: as :func:`atomic_write`.
    """
    staged: list[tuple[Path, str]] = []
    try:
        for path, write, what in files:
            path = Path(path)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMP_SUFFIX)
            except OSError as exc:
                raise output_error(exc, path, what) from exc
            staged.append((path, tmp))
            try:
                os.fchmod(fd, 0o666 & ~current_umask())
                with os.fdopen(fd, "wb") as f:
                    write(f)
                    f.flush()
                    os.fsync(f.fileno())
            except OSError as exc:
                raise output_error(exc, path, what) from exc
        try:
            for path, _ in staged[1:]:
                path.unlink(missing_ok=True)
            for path, tmp in staged:
                os.replace(tmp, path)
        except OSError as exc:
            raise output_error(exc, path, "file") from exc
    except BaseException:
        for _, tmp in staged:
            Path(tmp).unlink(missing_ok=True)
        raise
    return [path for path, _ in staged]


def same_content(path: str | os.PathLike[str], data: bytes) -> bool:
    """Whether ``path`` is a regular file holding exactly ``data`` (False when it cannot be read)."""
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size != len(data):
            return False
        with open(path, "rb") as f:
            return f.read() == data
    except OSError:
        return False


def atomic_write_bytes(
    path: str | os.PathLike[str], data: bytes, *, skip_unchanged: bool = False, what: str = "file"
) -> Path:
    """Write ``data`` to ``path`` atomically; with ``skip_unchanged``, not at all when the file
    already holds exactly ``data`` (so a finished output directory on a read-only mount can be
    reported again without writing)."""
    if skip_unchanged and same_content(path, data):
        return Path(path)
    return atomic_write(path, lambda f: f.write(data), what=what)


def check_writable_dir(directory: str | os.PathLike[str], what: str = "output directory") -> Path:
    """Create ``directory`` (and its parents) and probe it with a temp file, before any work.

    Raises:
        DiskFullError, OutputError: it cannot be created or written (read-only, permission, a
            file on its path, a full disk), naming it.
    """
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".write-probe.", suffix=TEMP_SUFFIX)
    except OSError as exc:
        raise output_error(exc, directory, what) from exc
    os.close(fd)
    os.unlink(probe)
    return directory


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


def atomic_write_text(
    path: str | os.PathLike[str], text: str, *, skip_unchanged: bool = False, what: str = "file"
) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode("utf-8"), skip_unchanged=skip_unchanged, what=what)
