"""One cell: evaluate it, store it as one file, read it back.

A cell file ``cells/{protocol}__{split}__{policy}__B{budget}__s{seed}.npz`` holds the cell's
summary (``meta``, JSON: its key, the settings it was computed with, metrics per agent,
messages, firing statistics) and the per-episode and per-step arrays the analyses need. It is
written atomically once the evaluation is finished, so a benchmark killed at any moment leaves
only whole cells; a re-run skips them.

A cell is keyed twice, by its file name and by the key in its meta, and carries the settings
record of its benchmark (:func:`agents.benchmark.spec.settings_record`): a file whose content
is another cell's, or that was made with other settings (another ``--max-episodes``, the
``--quick`` training), or that cannot be read, is a `RunDirectoryError` naming it and saying
how to proceed; it is never silently reused or dropped.
"""

from __future__ import annotations

import io
import json
import logging
import time
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.spec import (
    SETTINGS_KEY,
    BenchmarkSpec,
    CellKey,
    parse_policy,
    settings_differences,
    settings_record,
)
from coopvln_env.errors import RunDirectoryError
from coopvln_env.io import json_default

logger = logging.getLogger(__name__)

STEP_KEYS = (
    "episode_index",
    "cosine",
    "running",
    "active",
    "send",
    "confidence",
    "entropy",
    "eligible",
    "gate_probability",
)


@dataclass
class CellResult:
    """What one cell produced: JSON summary plus named numpy arrays."""

    key: CellKey
    meta: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    def steps(self) -> dict[str, np.ndarray]:
        """The per-step records in the layout of :mod:`agents.analysis`."""
        return {k[5:]: v for k, v in self.arrays.items() if k.startswith("step_")}

    def episodes(self) -> dict[str, np.ndarray]:
        """Per-episode arrays: ``episode_index`` (P,) and each metric (P, N)."""
        return {k[3:]: v for k, v in self.arrays.items() if k.startswith("ep_")}


UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error)
"""What numpy's ``.npz`` reader raises for a truncated, empty, bit-flipped or foreign file."""


def cell_path(root: Path, key: CellKey) -> Path:
    return root / "cells" / key.file_name


def save_cell(root: Path, cell: CellResult) -> Path:
    """Write one cell atomically (temp file, fsync, rename)."""
    from coopvln_env.io import atomic_write_bytes

    buf = io.BytesIO()
    meta = json.dumps({"key": cell.key.to_dict(), **cell.meta}, sort_keys=True)
    np.savez_compressed(buf, meta=np.array(meta), **cell.arrays)
    return atomic_write_bytes(cell_path(root, cell.key), buf.getvalue(), what="cell file")


def _recompute(path: Path) -> str:
    return f"delete {path} to recompute it"


def _read_meta(path: Path, z) -> dict[str, Any]:
    meta = json.loads(str(z["meta"]))
    if not isinstance(meta, dict):
        raise ValueError(f"its meta is a JSON {type(meta).__name__}, not an object")
    return meta


def _key_of(path: Path, meta: dict[str, Any]) -> CellKey:
    """The key a cell's meta names; the file name must be that key's (keyed by name and content)."""
    try:
        key = CellKey.from_dict(meta["key"])
        name = key.file_name
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise RunDirectoryError(
            f"cell file {path} holds no valid cell key ({type(e).__name__}: {e}); {_recompute(path)}"
        ) from None
    if name != path.name:
        raise RunDirectoryError(
            f"cell file {path} holds the cell {name} (its name and its content disagree: a copied or "
            f"renamed file); {_recompute(path)}"
        )
    return key


def _check_settings(path: Path, meta: dict[str, Any], settings: dict[str, Any] | None) -> None:
    if settings is None:
        return
    if SETTINGS_KEY not in meta:
        raise RunDirectoryError(
            f"cell file {path} records no settings (written before cells recorded them); delete "
            f"{path.parent} to recompute every cell, or use another --out"
        )
    detail = settings_differences(meta[SETTINGS_KEY], settings)
    if detail:
        raise RunDirectoryError(
            f"cell file {path} was computed with other settings ({detail}); {_recompute(path)} "
            "with these settings, or use another --out"
        )


def check_cell(path: Path, key: CellKey, settings: dict[str, Any]) -> None:
    """Check a cell file before it is reused: readable, holding ``key``, made with ``settings``.

    Reads only the meta (the arrays are read, and their checksums checked, when the outputs are
    built by :func:`load_cell`).

    Raises:
        RunDirectoryError: naming the file and what to do.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = _read_meta(path, z)
    except UNREADABLE as e:
        raise RunDirectoryError(
            f"cell file {path} is unreadable ({_reason(e)}); {_recompute(path)}"
        ) from None
    if _key_of(path, meta) != key:  # the file name is the key's: equal names, equal keys
        raise RunDirectoryError(f"cell file {path} does not hold the cell {key}; {_recompute(path)}")
    _check_settings(path, meta, settings)


def load_cell(path: Path, settings: dict[str, Any] | None = None) -> CellResult:
    """Read a cell file whole; with ``settings``, check that it was computed with them.

    Raises:
        RunDirectoryError: the file is unreadable (truncated, empty, bit-flipped, not a cell), its
            content is another cell's, or it records other settings; the message says what to do.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = _read_meta(path, z)
            arrays = {k: z[k] for k in z.files if k != "meta"}
    except UNREADABLE as e:
        raise RunDirectoryError(
            f"cell file {path} is unreadable ({_reason(e)}); {_recompute(path)}"
        ) from None
    key = _key_of(path, meta)
    _check_settings(path, meta, settings)
    meta.pop("key")
    return CellResult(key, meta, arrays)


def _reason(e: BaseException) -> str:
    name = "zlib.error" if isinstance(e, zlib.error) else type(e).__name__
    text = str(e).strip()
    return f"{name}: {text}" if text else name


def evaluate_cell(world, spec: BenchmarkSpec, root: Path, key: CellKey) -> CellResult:
    """Evaluate one cell with :func:`agents.evaluation.evaluate_run` and keep what the analyses read."""
    from agents.benchmark.runs import run_for_cell
    from agents.evaluation import evaluate_run

    pol = parse_policy(key.policy)
    kwargs: dict[str, Any] = {"include_steps": True, "max_episodes": spec.max_episodes}
    kwargs.update(message_control=pol.message_control, protocol=key.protocol)
    t0 = time.perf_counter()
    res = evaluate_run(
        world,
        run_for_cell(root, key.seed, key.policy, key.budget),
        policy=pol.gate,
        budget=0 if pol.env_budget_zero else key.budget,
        split=key.split,
        num_envs=spec.num_envs,
        seed=key.seed,
        **kwargs,
    )
    cell = _to_cell(key, res, time.perf_counter() - t0)
    cell.meta[SETTINGS_KEY] = settings_record(spec)
    return cell


STEP_DTYPES = {"episode_index": np.int64, "running": bool, "active": bool, "send": bool, "eligible": bool}


def _to_cell(key: CellKey, res: dict[str, Any], seconds: float) -> CellResult:
    arrays: dict[str, np.ndarray] = {}
    steps = res.get("steps") or {}
    for k in STEP_KEYS:
        if k in steps:
            # evaluate_run writes NaN as None; float() of the nested lists brings NaN back.
            arrays[f"step_{k}"] = np.asarray(steps[k], dtype=STEP_DTYPES.get(k, np.float32))
    agents = list(res.get("agents") or res["metrics"])
    arrays.update(_episode_arrays(res.get("per_episode") or [], agents))
    meta = {
        "agents": agents,
        "episodes": int(res["episodes"]),
        "metrics": res["metrics"],
        "messages": res["messages"],
        "gate": res.get("gate", {}),
        "per_episode": res.get("per_episode") or [],
        "seconds": seconds,
    }
    return CellResult(key, json.loads(json.dumps(meta, default=json_default)), arrays)


def _episode_arrays(per_episode: list[dict[str, Any]], agents: list[str]) -> dict[str, np.ndarray]:
    """Per-episode metrics of ``evaluate_run``'s ``per_episode`` as (P, N) arrays."""
    if not per_episode:
        return {}
    out = {"ep_episode_index": np.asarray([int(r["episode_index"]) for r in per_episode], dtype=np.int64)}
    for name, src in (
        ("success", "SR"),
        ("SPL", "SPL"),
        ("nDTW", "nDTW"),
        ("NE", "NE"),
        ("messages", "messages"),
    ):
        try:
            vals = [[float(r["agents"][a][src]) for a in agents] for r in per_episode]
        except (KeyError, TypeError):
            continue  # open loop has other per-episode fields
        out[f"ep_{name}"] = np.asarray(vals, dtype=np.float64)
    return out
