"""Run-directory errors of the training: each names the directory or file and what does not fit.

All are :class:`coopvln_env.errors.RunDirectoryError`, so the CLI reports them in one line
with exit 2, and a caller can catch every "this run directory does not fit" case at once.
"""

from __future__ import annotations

from typing import Any

from coopvln_env.errors import RunDirectoryError


class ConfigMismatchError(RunDirectoryError):
    """A run directory or checkpoint was made with another config; names the differing fields."""

    def __init__(self, where: str, differences: dict[str, tuple[Any, Any]]):
        self.differences = differences
        lines = ", ".join(
            f"{k}: saved {a!r} != requested {b!r}" for k, a, b in ((k, *v) for k, v in differences.items())
        )
        super().__init__(
            f"{where} was made with a different config ({len(differences)} field(s) differ: {lines}); "
            "use another output directory, or the saved config"
        )


class MissingCheckpointError(RunDirectoryError, FileNotFoundError):
    """A phase or a fork needs a checkpoint the run directory does not hold.

    Also a FileNotFoundError, which is what callers caught before this class existed.
    """


class NotACheckpointError(RunDirectoryError):
    """A file in a run directory is not a checkpoint of this package (or of another format)."""


class CorruptCheckpointError(NotACheckpointError):
    """A checkpoint file is truncated, unreadable, a directory, or fails its checksum."""


class RunLockedError(RunDirectoryError):
    """Another live process is training into the run directory."""


class TrainingInterrupted(KeyboardInterrupt):
    """SIGTERM or SIGINT stopped the training after a checkpoint was saved; names the signal."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


class WorldMismatchError(RunDirectoryError):
    """A checkpoint was trained on another world (features, vocabulary or episodes differ)."""
