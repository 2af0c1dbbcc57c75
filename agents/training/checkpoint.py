"""Checkpoints and run-directory files, written atomically.

A checkpoint is one ``torch.save`` dict: the TrainConfig (as a dict), the resolved backbone
config, the seed, the package versions (coopvln, torch, numpy), the phase and step, the
module and optimizer states, the generator states (so a resumed run continues the same
random stream) and the metrics so far. It is written to a temp file in the same directory
and moved into place with ``os.replace``: an interruption leaves either the old file or the
new one, never half of one.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
from importlib import metadata
from pathlib import Path
from typing import IO, Any

import numpy as np
import torch

from agents.training.config import TrainConfig
from agents.training.errors import (
    ConfigMismatchError,
    CorruptCheckpointError,
    MissingCheckpointError,
    NotACheckpointError,
    RunLockedError,
    WorldMismatchError,
)
from coopvln_env.errors import ConfigError, DataError
from coopvln_env.io import atomic_write, atomic_write_text, json_default, output_error, read_json

try:
    import fcntl
except ImportError:  # Windows: no flock, no lock
    fcntl = None  # type: ignore[assignment]

logger = logging.getLogger(__name__)

LOCK_NAME = ".lock"
WORLD_RECORD = "world.json"
"""The run's world fingerprint and feature dtype, read before any world is generated on resume."""

CHECKPOINT_FORMAT = 1
ENVELOPE = "coopvln-checkpoint/sha256"
"""Outer dict of a checkpoint file: the ``torch.save`` bytes of the checkpoint and their SHA-256."""

RESUME_NEUTRAL_FIELDS = frozenset({"device", "env_backend", "threads", "log_every", "checkpoint_every"})
"""Config fields that may change between an interrupted run and its resumption (they change
where and how fast it runs, not what it computes (both env backends step the same dynamics,
bit for bit); another ``threads`` or ``device`` changes
only the rounding of sums, so the resumed run is then close to, not bit-identical with, an
uninterrupted one)."""


def atomic_write_json(path: Path, data: Any) -> Path:
    """``data`` as sorted, indented JSON, written atomically (numpy values become plain ones)."""
    return atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True, default=json_default) + "\n")


def package_versions() -> dict[str, str]:
    """Versions of the packages a checkpoint's numbers depend on."""
    out = {}
    for name in ("coopvln", "torch", "numpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "unknown"
    out["torch"] = torch.__version__
    out["numpy"] = np.__version__
    return out


def save_checkpoint(
    path: str | Path, payload: dict[str, Any], config: TrainConfig, *, keep_previous: bool = False
) -> Path:
    """Write ``payload`` plus the config, seed and versions to ``path`` atomically, with a checksum.

    The file is read back and its checksum verified before it replaces the old one; with
    ``keep_previous`` the old one stays as :func:`previous_path` (the fallback of a resume).
    """
    full = {
        "format": CHECKPOINT_FORMAT,
        "config": config.to_dict(),
        "seed": config.seed,
        "versions": package_versions(),
        **payload,
    }
    buffer = io.BytesIO()
    torch.save(full, buffer)
    blob = buffer.getvalue()
    envelope = {"envelope": ENVELOPE, "sha256": hashlib.sha256(blob).hexdigest(), "checkpoint": blob}
    # Serialised in memory, then written as plain bytes: torch's own writer turns a failed write
    # (a full disk) into "unexpected pos 64 vs 0"; a plain write keeps the OSError, which
    # atomic_write names (DiskFullError, OutputError) after removing its temp file.
    outer = io.BytesIO()
    torch.save(envelope, outer)
    path = Path(path)
    return atomic_write(
        path,
        lambda f: f.write(outer.getbuffer()),
        "wb",
        verify=lambda tmp: _read_verified(tmp, "cpu", shown=path),
        previous=previous_path(path) if keep_previous else None,
        what="checkpoint",
    )


def previous_path(path: Path) -> Path:
    """Where :func:`save_checkpoint` keeps the checkpoint ``path`` replaced (``x.pt`` -> ``x.prev.pt``)."""
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def _read_verified(path: Path, map_location: Any, shown: Path | None = None) -> Any:
    """The checkpoint dict in ``path``, its checksum verified; CorruptCheckpointError naming it."""
    shown = shown or path
    try:
        outer = torch.load(path, map_location="cpu", weights_only=True)
    except IsADirectoryError:
        raise CorruptCheckpointError(f"checkpoint {shown} is a directory, not a file") from None
    except Exception:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for bad bytes
        # A checkpoint from before the envelope holds globals the safe loader refuses (e.g. torch's
        # TorchVersion): the full loader reads it, and names the file if it is truly broken.
        return _load_legacy(path, shown, map_location)
    if not (isinstance(outer, dict) and outer.get("envelope") == ENVELOPE):
        return _load_legacy(path, shown, map_location)
    blob = outer.get("checkpoint")
    if not isinstance(blob, bytes) or hashlib.sha256(blob).hexdigest() != outer.get("sha256"):
        raise CorruptCheckpointError(f"checkpoint {shown} fails its checksum (corrupted)")
    try:
        return torch.load(io.BytesIO(blob), map_location=map_location, weights_only=False)
    except Exception as exc:
        raise CorruptCheckpointError(f"checkpoint {shown} cannot be unpickled ({exc})") from None


def _load_legacy(path: Path, shown: Path, map_location: Any) -> Any:
    """A checkpoint written before checksums (no envelope): loaded as it is."""
    try:
        return torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:
        raise CorruptCheckpointError(f"checkpoint {shown} is unreadable or truncated ({exc})") from None


def config_differences(saved: dict[str, Any], config: TrainConfig) -> dict[str, tuple[Any, Any]]:
    """Differences between a saved config dict and ``config``, resume-neutral fields excepted."""
    diff = TrainConfig.from_dict(saved).differences(config)
    return {k: v for k, v in diff.items() if k not in RESUME_NEUTRAL_FIELDS}


def load_checkpoint(
    path: str | Path, config: TrainConfig | None = None, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Load a checkpoint; with ``config``, check that it was made with the same config.

    Raises:
        MissingCheckpointError: no such file (a FileNotFoundError too).
        ConfigMismatchError: the saved config differs (the message names the fields).
        NotACheckpointError: not a checkpoint of this package.
        CorruptCheckpointError: a directory, unreadable, truncated, or failing its checksum.
    """
    path = Path(path)
    if not path.exists():
        raise MissingCheckpointError(f"checkpoint not found: {path}")
    data = _read_verified(path, map_location)
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT or "config" not in data:
        raise NotACheckpointError(f"{path} is not a coopvln agents checkpoint (format {CHECKPOINT_FORMAT})")
    if config is not None:
        diff = config_differences(data["config"], config)
        if diff:
            raise ConfigMismatchError(f"checkpoint {path}", diff)
    saved = data.get("versions", {})
    now = package_versions()
    changed = {k: (saved.get(k), v) for k, v in now.items() if saved.get(k) not in (None, v)}
    if changed:
        logger.warning("checkpoint %s was written with other package versions: %s", path, changed)
    return data


RECORD_KEY_FIELDS = ("phase", "event", "update", "epoch")
"""What identifies a metrics record: a resumed run re-does updates after its checkpoint, and
(being bit-identical) would log the same records again."""


def record_key(record: dict[str, Any]) -> tuple:
    return tuple(json.dumps(record.get(k)) for k in RECORD_KEY_FIELDS)


class MetricsLog:
    """Append-only JSON-lines metrics file (one JSON object per line, flushed per line).

    Appending (not rewriting) keeps the lines of an interrupted run; a resumed run goes on
    writing after them. A torn last line (a kill inside a write) is cut off first, so the next
    record starts on its own line, and a record whose key (:data:`RECORD_KEY_FIELDS`) is
    already in the file is not written again.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            _cut_torn_line(self.path)
            self._seen = {record_key(r) for r in read_metrics(self.path)} if self.path.exists() else set()
            self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - kept open for the run
        except OSError as exc:
            raise output_error(exc, self.path, "metrics log") from exc

    def log(self, **record: Any) -> None:
        key = record_key(record)
        if key in self._seen:
            return
        self._seen.add(key)
        try:
            self._file.write(json.dumps(record, sort_keys=True, default=json_default) + "\n")
            self._file.flush()
        except OSError as exc:  # a full disk: the torn line is cut when the log is next opened
            raise output_error(exc, self.path, "metrics log") from exc

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> MetricsLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _cut_torn_line(path: Path) -> None:
    """Truncate ``path`` after its last newline (what follows is half a record)."""
    if not path.is_file():
        return
    with open(path, "rb+") as f:
        data = f.read()
        if data and not data.endswith(b"\n"):
            logger.warning("cutting a torn last line of %s (an interrupted write)", path)
            f.truncate(data.rfind(b"\n") + 1)


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """All records of a metrics.jsonl (a torn last line from a crash is skipped)."""
    out = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            logger.warning("skipping a malformed line of %s", path)
    return out


def check_run_dir(run_dir: Path, config: TrainConfig) -> None:
    """Create ``run_dir`` with ``config.json``, or check that an existing one matches ``config``."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "config.json"
    if path.exists():
        saved = read_json(path, "run config file", expect=dict)
        try:
            diff = config_differences(saved, config)
        except (ConfigError, TypeError) as exc:
            raise DataError(f"run config file does not hold a TrainConfig: {exc}", path=path) from None
        if diff:
            raise ConfigMismatchError(f"run directory {run_dir}", diff)
    config.save(path)


class RunLock:
    """An exclusive lock on a run directory (``flock`` on ``.lock``): one trainer at a time.

    The operating system drops an ``flock`` when its process dies, so a killed run never
    leaves the directory locked. Without ``fcntl`` (Windows) nothing is locked.
    """

    def __init__(self, run_dir: str | Path):
        self.path = Path(run_dir) / LOCK_NAME
        self._file: IO[str] | None = None

    def __enter__(self) -> RunLock:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if fcntl is None:
                return self
            f = open(self.path, "a+", encoding="utf-8")  # noqa: SIM115 - held until __exit__
        except OSError as exc:  # a read-only or unwritable run directory, named before any work
            raise output_error(exc, self.path, "run directory lock") from exc
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            holder = f.read().strip() or "?"
            f.close()
            raise RunLockedError(
                f"run directory {self.path.parent} is in use by another process (pid {holder}); "
                "wait for it to finish or use another --out"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._file = f
        return self

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            self._file.close()  # closing releases the flock
            self._file = None


def check_run_world(run_dir: Path, record: dict[str, Any]) -> None:
    """Write ``world.json`` (what the run is trained on), or check an existing one against ``record``."""
    path = run_dir / WORLD_RECORD
    saved = {}
    if path.exists():
        check_run_world_subset(path, record)
        saved = read_json(path, "run world file", expect=dict)
    atomic_write_json(path, {**saved, **record})


def check_world_flags(run_dir: str | Path, name: str | None, feature_dtype: str) -> None:
    """What the world flags say, checked against ``world.json`` before a world is loaded or generated.

    ``name`` is the world's name when the flags tell it (``procedural(seed=N)``), else None.
    """
    path = Path(run_dir) / WORLD_RECORD
    if path.exists():
        check_run_world_subset(path, {"feature_dtype": feature_dtype, **({"name": name} if name else {})})


def check_run_world_subset(path: Path, record: dict[str, Any]) -> None:
    saved = read_json(path, "run world file", expect=dict)
    diff = {k: (saved[k], v) for k, v in record.items() if k in saved and saved[k] != v}
    if diff:
        raise WorldMismatchError(
            f"run directory {path.parent} was trained on another world or feature dtype ({path.name}: "
            + ", ".join(f"{k}: saved {a!r} != requested {b!r}" for k, (a, b) in diff.items())
            + "); use the run's world flags or another --out"
        )
