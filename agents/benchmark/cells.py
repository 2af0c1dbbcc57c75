"""One cell: evaluate it, store it as one file, read it back.

A cell file ``cells/{protocol}__{split}__{policy}__B{budget}__s{seed}.npz`` holds the cell's
summary (``meta``, JSON: metrics per agent, messages, firing statistics) and the per-episode
and per-step arrays the analyses need. It is written atomically once the evaluation is
finished, so a benchmark killed at any moment leaves only whole cells; a re-run skips them.
"""

from __future__ import annotations

import io
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.spec import BenchmarkSpec, CellKey, parse_policy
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


def cell_path(root: Path, key: CellKey) -> Path:
    return root / "cells" / key.file_name


def save_cell(root: Path, cell: CellResult) -> Path:
    """Write one cell atomically (temp file, fsync, rename)."""
    from coopvln_env.io import atomic_write

    buf = io.BytesIO()
    meta = json.dumps({"key": cell.key.to_dict(), **cell.meta}, sort_keys=True)
    np.savez_compressed(buf, meta=np.array(meta), **cell.arrays)
    return atomic_write(cell_path(root, cell.key), lambda f: f.write(buf.getvalue()))


def load_cell(path: Path) -> CellResult:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in z.files if k != "meta"}
    except (OSError, ValueError, KeyError) as e:
        raise RunDirectoryError(f"cell file {path} is unreadable ({e}); delete it to recompute") from e
    key = CellKey.from_dict(meta.pop("key"))
    return CellResult(key, meta, arrays)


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
    return _to_cell(key, res, time.perf_counter() - t0)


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
