"""Running what is missing: in this process, in local processes, or as Ray tasks.

Work comes in three waves (phase-1 runs, forked runs, cells), each wave's items independent
of one another. Every item is a pure function of the spec, its key and the files the earlier
waves wrote, with torch seeded from the key, so the three execution modes give the same
cells. A finished cell is written by the parent process as soon as it comes back.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from agents.benchmark import cells as cells_mod
from agents.benchmark import runs as runs_mod
from agents.benchmark.spec import BenchmarkSpec, CellKey
from coopvln_env.errors import ConfigError

logger = logging.getLogger(__name__)

ProgressCallback = Callable[[int, int, str, float, float], None]
"""``(done, total, label, elapsed_s, remaining_s)`` after every finished item."""


@dataclass(frozen=True)
class Execution:
    """Where items run: ``workers`` local processes, or Ray tasks when ``ray`` is set.

    ``ray`` is None (local), ``"local"`` (a fresh local Ray instance) or an address
    (``"auto"`` for the cluster this machine belongs to, ``ray://host:port``).
    """

    workers: int = 1
    ray: str | None = None

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ConfigError("--workers must be >= 1")


def check_cores(workers: int, threads: int) -> None:
    """Workers x threads must not exceed the cores (oversubscription made a 90 s run take 20 min)."""
    cores = os.cpu_count() or 1
    if workers * threads > cores:
        raise ConfigError(
            f"--workers {workers} x --threads {threads} = {workers * threads} exceeds the {cores} cores; "
            f"use --threads {max(1, cores // workers)}"
        )


@lru_cache(maxsize=2)
def _world(world_json: str):
    """One loaded world per process (workers load it once, not once per cell)."""
    from coopvln_env.worlds import load_world

    w = json.loads(world_json)
    return load_world(
        w.get("world"),
        world_seed=int(w.get("world_seed", 0)),
        connectivity_dir=w.get("connectivity"),
        r2r_dir=w.get("r2r"),
        features=w.get("features"),
        feature_dtype=w.get("feature_dtype", "float32"),
    )


def world_of(spec: BenchmarkSpec):
    return _world(json.dumps(spec.world, sort_keys=True))


def run_item(spec: BenchmarkSpec, root: str, item: Any) -> Any:
    """Do one item (a RunKey: train it; a CellKey: evaluate it); picklable for workers."""
    import torch

    torch.set_num_threads(spec.threads)
    world = world_of(spec)
    if isinstance(item, CellKey):
        return cells_mod.evaluate_cell(world, spec, Path(root), item)
    runs_mod.train_one(world, spec, Path(root), item)
    return None


def _init_worker(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    torch.set_num_interop_threads(1)


def run_items(
    spec: BenchmarkSpec,
    root: Path,
    items: list,
    execution: Execution,
    on_result: Callable[[Any, Any], None],
) -> Iterable[str]:
    """Run ``items``; call ``on_result(item, result)`` in this process; yield a label per item."""
    if not items:
        return
    if execution.ray is not None:
        yield from _run_ray(spec, root, items, execution, on_result)
    elif execution.workers == 1:
        for item in items:
            on_result(item, run_item(spec, str(root), item))
            yield _label(item)
    else:
        yield from _run_pool(spec, root, items, execution, on_result)


def _run_pool(spec, root, items, execution, on_result) -> Iterable[str]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")  # fork after torch has started threads can deadlock
    with ProcessPoolExecutor(
        max_workers=min(execution.workers, len(items)),
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(spec.threads,),
    ) as pool:
        pending = {pool.submit(run_item, spec, str(root), it): it for it in items}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                item = pending.pop(fut)
                on_result(item, fut.result())
                yield _label(item)


def _run_ray(spec, root, items, execution, on_result) -> Iterable[str]:
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray needs the optional 'ray' package: pip install 'coopvln[ray]'") from None
    if not ray.is_initialized():
        if execution.ray in (None, "local"):
            ray.init(num_cpus=execution.workers * spec.threads, include_dashboard=False)
        else:
            ray.init(address=execution.ray)
    task = ray.remote(num_cpus=spec.threads)(run_item)
    pending = {task.remote(spec, str(root), it): it for it in items}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            item = pending.pop(ref)
            on_result(item, ray.get(ref))
            yield _label(item)


def _label(item: Any) -> str:
    if isinstance(item, CellKey):
        return f"cell {item.protocol} {item.split} {item.policy} B={item.budget} seed={item.seed}"
    return f"train seed={item.seed} {item.kind}" + ("" if item.kind == "phase1" else f" B={item.budget}")


def compute_missing(
    spec: BenchmarkSpec,
    root: Path,
    execution: Execution,
    progress: ProgressCallback | None = None,
    max_cells: int | None = None,
) -> dict[str, int]:
    """Train the missing runs and evaluate the missing cells; returns counts of what was done.

    ``max_cells`` stops after that many new cells (as if the process had been killed there);
    a later call finishes the rest.
    """
    phase1, forks = runs_mod.needed_runs(spec)
    todo_p1 = [k for k in phase1 if not runs_mod.run_finished(root, k)]
    todo_forks = [k for k in forks if not runs_mod.run_finished(root, k)]
    todo_cells = [k for k in spec.cells() if not cells_mod.cell_path(root, k).exists()]
    if max_cells is not None:
        todo_cells = todo_cells[:max_cells]
    total = len(todo_p1) + len(todo_forks) + len(todo_cells)
    t0 = time.perf_counter()
    done = 0
    counts = {"runs_trained": 0, "cells_evaluated": 0, "cells_reused": len(spec.cells()) - len(todo_cells)}

    def store(item, result) -> None:
        if isinstance(item, CellKey):
            cells_mod.save_cell(root, result)
            counts["cells_evaluated"] += 1
        else:
            counts["runs_trained"] += 1

    for wave in (todo_p1, todo_forks, todo_cells):
        for label in run_items(spec, root, wave, execution, store):
            done += 1
            elapsed = time.perf_counter() - t0
            remaining = elapsed / done * (total - done)
            logger.info(
                "[%d/%d] %s (elapsed %.0f s, about %.0f s left)", done, total, label, elapsed, remaining
            )
            if progress is not None:
                progress(done, total, label, elapsed, remaining)
    return counts
