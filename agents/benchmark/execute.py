"""Running what is missing: in this process, in local processes, or as Ray tasks.

Work is one queue of items (phase-1 runs, forked runs, cells), each started once the run it
reads is trained; several grids and directories share the queue (``reproduce`` and the suites).
Every item is a pure function of the spec, its key and the files its run wrote, with torch
seeded from the key, so the three execution modes and every worker count give the same cells.
A finished cell is written by the parent process as soon as it comes back.
"""

from __future__ import annotations

import dataclasses
import heapq
import json
import logging
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from agents.benchmark import cells as cells_mod
from agents.benchmark import runs as runs_mod
from agents.benchmark.spec import BenchmarkSpec, CellKey, parse_policy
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


def run_item(spec: BenchmarkSpec, root: str, item: Any, source: str | None = None) -> Any:
    """Do one item (a RunKey: train it, or copy its phase 1 from ``source``; a CellKey: evaluate
    it); picklable for workers."""
    import torch

    torch.set_num_threads(spec.threads)
    if source is not None:
        runs_mod.copy_phase1(spec, Path(source), Path(root), item)
        return None
    world = world_of(spec)
    if isinstance(item, CellKey):
        return cells_mod.evaluate_cell(world, spec, Path(root), item)
    runs_mod.train_one(world, spec, Path(root), item)
    return None


def _init_worker(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    torch.set_num_interop_threads(1)


@dataclass(frozen=True)
class Task:
    """One item of work (a :class:`RunKey` to train or a :class:`CellKey` to evaluate) of one
    benchmark directory ``root``, with the spec it is computed under."""

    spec: BenchmarkSpec
    root: Path
    item: Any
    source: Path | None = None
    """A phase 1 copied from this directory's run of the same signature, not trained."""

    @property
    def ident(self) -> tuple[str, Any]:
        return (str(self.root), self.item)

    @property
    def rank(self) -> int:
        """Longest work first: phase-1 runs, then forked runs (and phase-1 copies), then cells."""
        if isinstance(self.item, CellKey):
            return 2
        return 0 if self.item.kind == "phase1" and self.source is None else 1

    @property
    def needs(self) -> tuple[str, Any] | None:
        """The run this item reads (a fork its seed's phase 1, a cell its run, a copy its source), if any."""
        if isinstance(self.item, CellKey):
            k = self.item
            return (str(self.root), runs_mod.RunKey(k.seed, parse_policy(k.policy).run_kind, k.budget))
        if self.item.kind == "phase1":
            return None if self.source is None else (str(self.source), self.item)
        return (str(self.root), runs_mod.RunKey(self.item.seed, "phase1"))


def run_tasks(
    tasks: list[Task], execution: Execution, on_result: Callable[[Task, Any], None]
) -> Iterable[str]:
    """Run ``tasks``, each once what it reads is done; call ``on_result`` here; yield a label each.

    One queue for every grid and directory: an item starts as soon as its run is trained, so
    workers do not idle in one grid's tail while the next grid waits. A free worker takes the
    ready item of lowest :attr:`Task.rank` (then the earliest), so the long phase-1 runs start
    first. What is computed does not depend on this order (every item is a pure function of its
    key and the files its run wrote), which is why the worker count leaves results unchanged.
    """
    if not tasks:
        return
    order = {t.ident: i for i, t in enumerate(tasks)}
    todo = set(order)
    blocked: dict[tuple[str, Any], list[Task]] = {}
    ready: list[tuple[int, int, Task]] = []
    for t in tasks:
        dep = t.needs
        if dep is not None and dep in todo:
            blocked.setdefault(dep, []).append(t)
        else:
            heapq.heappush(ready, (t.rank, order[t.ident], t))

    def finished(t: Task) -> None:
        for waiting in blocked.pop(t.ident, []):
            heapq.heappush(ready, (waiting.rank, order[waiting.ident], waiting))

    if execution.ray is not None:
        yield from _run_ray(tasks, ready, finished, execution, on_result)
    elif execution.workers == 1:
        while ready:
            t = heapq.heappop(ready)[2]
            on_result(t, run_item(t.spec, str(t.root), t.item, _source(t)))
            finished(t)
            yield _label(t.item)
    else:
        yield from _run_pool(tasks, ready, finished, execution, on_result)


def _run_pool(tasks, ready, finished, execution, on_result) -> Iterable[str]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")  # fork after torch has started threads can deadlock
    workers = min(execution.workers, len(tasks))
    with ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(tasks[0].spec.threads,),
    ) as pool:
        pending: dict[Any, Task] = {}
        while ready or pending:
            # At most one item per worker in flight, so a free worker takes the best ready item
            # (and a failure waits for the running items only, not for a queued backlog).
            while ready and len(pending) < workers:
                t = heapq.heappop(ready)[2]
                pending[pool.submit(run_item, t.spec, str(t.root), t.item, _source(t))] = t
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                t = pending.pop(fut)
                on_result(t, fut.result())
                finished(t)
                yield _label(t.item)


def _run_ray(tasks, ready, finished, execution, on_result) -> Iterable[str]:
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray needs the optional 'ray' package: pip install 'coopvln[ray]'") from None
    threads = tasks[0].spec.threads
    if not ray.is_initialized():
        if execution.ray in (None, "local"):
            ray.init(num_cpus=execution.workers * threads, include_dashboard=False)
        else:
            ray.init(address=execution.ray)
    remote = ray.remote(num_cpus=threads)(run_item)
    pending: dict[Any, Task] = {}
    while ready or pending:
        while ready:  # Ray's scheduler places what the cluster can hold
            t = heapq.heappop(ready)[2]
            pending[remote.remote(t.spec, str(t.root), t.item, _source(t))] = t
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            t = pending.pop(ref)
            on_result(t, ray.get(ref))
            finished(t)
            yield _label(t.item)


def _source(t: Task) -> str | None:
    return None if t.source is None else str(t.source)


def _label(item: Any) -> str:
    if isinstance(item, CellKey):
        return f"cell {item.protocol} {item.split} {item.policy} B={item.budget} seed={item.seed}"
    return f"train seed={item.seed} {item.kind}" + ("" if item.kind == "phase1" else f" B={item.budget}")


def missing_tasks(
    spec: BenchmarkSpec, root: Path, max_cells: int | None = None
) -> tuple[list[Task], tuple[CellKey, ...]]:
    """(what is left to compute for ``spec`` in ``root``, the cells of it already there).

    ``max_cells`` keeps only the first that many missing cells (as if the process had been
    killed there); a later call finishes the rest.
    """
    phase1, forks = runs_mod.needed_runs(spec)
    runs = [k for k in (*phase1, *forks) if not runs_mod.run_finished(root, k)]
    there = {k: cells_mod.cell_path(root, k).exists() for k in spec.cells()}
    cells = [k for k, done in there.items() if not done]
    if max_cells is not None:
        cells = cells[:max_cells]
    return [Task(spec, root, k) for k in (*runs, *cells)], tuple(k for k, done in there.items() if done)


def share_phase1(jobs: Sequence[tuple[BenchmarkSpec, Path]], tasks: list[Task]) -> list[Task]:
    """Phase-1 tasks whose phase 1 another directory of the queue has (or trains) become copies.

    The source of a signature (:func:`agents.benchmark.runs.phase1_signature`) is the first
    directory, in job order, whose run is finished, else the first that trains it; what is
    computed is the same either way (phase 1 is a pure function of its signature).
    """
    pending = {t.ident for t in tasks}
    finished: dict[str, Path] = {}
    first: dict[str, Path] = {}
    for spec, root in jobs:
        root = Path(root)
        for key in runs_mod.needed_runs(spec)[0]:
            sig = runs_mod.phase1_signature(spec, key)
            first.setdefault(sig, root)
            if (str(root), key) not in pending and runs_mod.run_finished(root, key):
                finished.setdefault(sig, root)
    out = []
    for t in tasks:
        if isinstance(t.item, runs_mod.RunKey) and t.item.kind == "phase1":
            sig = runs_mod.phase1_signature(t.spec, t.item)
            source = finished.get(sig, first[sig])
            if source != t.root:
                t = dataclasses.replace(t, source=source)
        out.append(t)
    return out


def compute_all(
    jobs: Sequence[tuple[BenchmarkSpec, Path]],
    execution: Execution,
    progress: ProgressCallback | None = None,
    max_cells: int | None = None,
) -> dict[str, int]:
    """What is missing in every ``(spec, directory)`` of ``jobs``, as one queue (:func:`run_tasks`).

    An item that two grids of one directory share (a phase 1, a cell) is computed once, under
    the first grid that names it, and a phase 1 that several directories share is trained once
    (:func:`share_phase1`). Returns counts of the runs trained and the cells evaluated and
    reused.
    """
    tasks: list[Task] = []
    seen: set[tuple[str, Any]] = set()
    reused: set[tuple[str, Any]] = set()
    for spec, root in jobs:
        todo, there = missing_tasks(spec, Path(root), max_cells)
        for t in todo:
            if t.ident not in seen:
                seen.add(t.ident)
                tasks.append(t)
        reused |= {(str(root), k) for k in there}
    tasks = share_phase1(jobs, tasks)
    total = len(tasks)
    t0 = time.perf_counter()
    done = 0
    counts = {"runs_trained": 0, "cells_evaluated": 0, "cells_reused": len(reused)}

    def store(task: Task, result) -> None:
        if isinstance(task.item, CellKey):
            cells_mod.save_cell(task.root, result)
            counts["cells_evaluated"] += 1
        else:
            counts["runs_trained"] += 1

    for label in run_tasks(tasks, execution, store):
        done += 1
        elapsed = time.perf_counter() - t0
        remaining = elapsed / done * (total - done)
        logger.info("[%d/%d] %s (elapsed %.0f s, about %.0f s left)", done, total, label, elapsed, remaining)
        if progress is not None:
            progress(done, total, label, elapsed, remaining)
    return counts
