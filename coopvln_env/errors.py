"""Errors raised for bad input.

Every message names what is wrong and where (the file, the scan, the viewpoint, the agent or
the field), so that a user can fix the input without reading our code.
"""

from __future__ import annotations


class CoopVLNError(Exception):
    """Base class of every error this package raises on purpose."""


class DataError(CoopVLNError, ValueError):
    """A data file (graph, episodes, features, world) is missing or malformed."""

    def __init__(self, message: str, *, path: object | None = None, item: object | None = None):
        where = []
        if path is not None:
            where.append(f"file {path}")
        if item is not None:
            where.append(f"item {item}")
        super().__init__(f"{message} ({', '.join(where)})" if where else message)
        self.path = path
        self.item = item


class ConfigError(CoopVLNError, ValueError):
    """An environment or run configuration is invalid (unknown key, bad value)."""


class ActionError(CoopVLNError, ValueError):
    """An action lies outside the action space; the message names the agent and the field."""


class UnknownAgentError(CoopVLNError, KeyError):
    """An agent id the environment does not have (a KeyError, as for a missing dict key)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""  # KeyError would quote the whole message


class RunDirectoryError(CoopVLNError, ValueError):
    """A run or benchmark directory does not fit the request (other config, missing files, locked)."""


class MetricsInputError(CoopVLNError, ValueError):
    """Inputs to a metric or a statistic are malformed (wrong lengths, NaN, unknown viewpoints)."""


class OutputError(CoopVLNError, OSError):
    """An output file or directory cannot be written: a read-only filesystem, no permission, a file
    where a directory is wanted. Names the file; also an OSError (``errno`` kept), which is what
    callers caught before this class existed."""

    def __init__(self, message: str, *, path: object | None = None, errno: int | None = None):
        super().__init__(f"{message} (file {path})" if path is not None else message)
        self.path = path
        self.filename = None if path is None else str(path)
        self.errno = errno

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""  # OSError would prefix "[Errno N]"


class DiskFullError(OutputError):
    """A write failed because the disk (or the quota) is full (ENOSPC, EDQUOT); names the file.
    Nothing is left behind: the temp file is removed and the file it was to replace is untouched."""
