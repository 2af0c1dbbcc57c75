"""Checkpoints and run-directory files, written atomically.

A checkpoint is one ``torch.save`` dict: the TrainConfig (as a dict), the resolved backbone
config, the seed, the package versions (coopvln, torch, numpy), the phase and step, the
module and optimizer states, the generator states (so a resumed run continues the same
random stream) and the metrics so far. It is written to a temp file in the same directory
and moved into place with ``os.replace``: an interruption leaves either the old file or the
new one, never half of one.
"""

from __future__ import annotations

import json
import logging
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.training.config import TrainConfig
from agents.training.errors import ConfigMismatchError, MissingCheckpointError, NotACheckpointError
from coopvln_env.io import atomic_write, atomic_write_text

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = 1

RESUME_NEUTRAL_FIELDS = frozenset({"device", "threads", "log_every", "checkpoint_every"})
"""Config fields that may change between an interrupted run and its resumption (they change
where and how fast it runs, not what it computes; another ``threads`` or ``device`` changes
only the rounding of sums, so the resumed run is then close to, not bit-identical with, an
uninterrupted one)."""


def atomic_write_json(path: Path, data: Any) -> Path:
    """``data`` as sorted, indented JSON, written atomically (numpy values become plain ones)."""
    return atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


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


def save_checkpoint(path: str | Path, payload: dict[str, Any], config: TrainConfig) -> Path:
    """Write ``payload`` plus the config, seed and versions to ``path`` atomically."""
    full = {
        "format": CHECKPOINT_FORMAT,
        "config": config.to_dict(),
        "seed": config.seed,
        "versions": package_versions(),
        **payload,
    }
    return atomic_write(Path(path), lambda f: torch.save(full, f), "wb")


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
    """
    path = Path(path)
    if not path.exists():
        raise MissingCheckpointError(f"checkpoint not found: {path}")
    data = torch.load(path, map_location=map_location, weights_only=False)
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


class MetricsLog:
    """Append-only JSON-lines metrics file (one JSON object per line, flushed per line).

    Appending (not rewriting) keeps the lines of an interrupted run; a resumed run goes on
    writing after them.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - kept open for the run

    def log(self, **record: Any) -> None:
        self._file.write(json.dumps(record, sort_keys=True, default=_json_default) + "\n")
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> MetricsLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
        saved = json.loads(path.read_text(encoding="utf-8"))
        diff = config_differences(saved, config)
        if diff:
            raise ConfigMismatchError(f"run directory {run_dir}", diff)
    config.save(path)
