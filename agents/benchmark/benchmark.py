"""The benchmark driver: check the directory, compute what is missing, rebuild the outputs.

Everything that can be checked is checked before any work: ``--out`` itself (a file, a path
under a file, a symlink loop), the directory's layout (``cells`` and ``runs`` directories, the
outputs files), ``benchmark.json``, and the settings record of every cell and run that would be
reused. Only when something is to be computed is the directory probed for writing (a read-only
or full target is then a named error before any training); a finished benchmark writes nothing
that is unchanged, so it can be reported again from a read-only mount.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.benchmark import cells as cells_mod
from agents.benchmark import runs as runs_mod
from agents.benchmark.execute import Execution, ProgressCallback, check_cores, compute_all, world_of
from agents.benchmark.outputs import OUTPUT_FILES, write_outputs
from agents.benchmark.spec import (
    SETTINGS_FILE,
    BenchmarkSpec,
    check_settings,
    settings_record,
    write_settings,
)
from coopvln_env.errors import RunDirectoryError

logger = logging.getLogger(__name__)

SUBDIRECTORIES = ("cells", "runs", "plots")
"""Directories of a benchmark directory (a file in their place is refused before any work)."""


def check_out(out_dir: Path, flag: str = "--out") -> None:
    """``out_dir`` names a directory or nothing yet, and its parts are what they should be.

    Raises:
        CoopVLNError: ``out_dir`` is a file, lies under a file, or is a symlink loop.
        RunDirectoryError: ``cells``, ``runs`` or ``plots`` is a file, or an output file
            (``results.csv`` ...) or ``benchmark.json`` is a directory.
    """
    from agents.flags import check_out_dir
    from coopvln_env.errors import CoopVLNError

    check_out_dir(str(out_dir), flag)
    parent = out_dir.parent
    while not os.path.lexists(parent) and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():  # lexists(out_dir) is False under a file: find the file
        raise CoopVLNError(f"{flag} {out_dir}: {parent} is a file, not a directory")
    if not out_dir.is_dir():
        return
    for name in SUBDIRECTORIES:
        if os.path.lexists(out_dir / name) and not (out_dir / name).is_dir():
            raise RunDirectoryError(
                f"{out_dir / name} is not a directory; remove it (it is rebuilt) or use another {flag}"
            )
    for name in (*OUTPUT_FILES, SETTINGS_FILE, "report.md"):
        if (out_dir / name).is_dir():
            raise RunDirectoryError(
                f"{out_dir / name} is a directory where a file belongs; remove it (it is rebuilt) "
                f"or use another {flag}"
            )


def _check_reused(spec: BenchmarkSpec, out_dir: Path) -> bool:
    """Check the settings record of every cell and run that would be reused; True if work is left."""
    settings = settings_record(spec)
    work = False
    for key in spec.cells():
        path = cells_mod.cell_path(out_dir, key)
        if os.path.lexists(path):
            cells_mod.check_cell(path, key, settings)
        else:
            work = True
    phase1, forks = runs_mod.needed_runs(spec)
    for key in (*phase1, *forks):
        runs_mod.check_run(out_dir, key, spec)
        work = work or not runs_mod.run_finished(out_dir, key)
    return work


def run_benchmark(
    spec: BenchmarkSpec,
    out_dir: str | Path,
    execution: Execution | None = None,
    *,
    progress: ProgressCallback | None = None,
    max_cells: int | None = None,
    plots: bool = True,
) -> dict[str, Any]:
    """Train what is missing, evaluate the missing cells, write results and plots.

    Args:
        spec: the grid and its settings.
        out_dir: the benchmark directory (created; an existing one must have the same settings).
        execution: local processes or Ray.
        progress: called after every finished run or cell (the CLI's bar or log lines).
        max_cells: stop after that many new cells (tests simulate an interruption with it).
        plots: also draw ``plots/`` (matplotlib).

    Returns:
        ``counts`` (runs trained, cells evaluated and reused) and the outputs of
        :func:`agents.benchmark.outputs.write_outputs`.

    Raises:
        CoopVLNError: ``out_dir`` is a file, under a file or a symlink loop.
        RunDirectoryError: ``out_dir`` holds a benchmark, a cell or a run made with other settings,
            or a damaged one (each message names the file and says how to proceed).
        OutputError: ``out_dir`` cannot be written (read-only, permission) while work is left;
            ``DiskFullError`` when the disk fills.
        ConfigError: a bad grid, or more workers x threads than cores.
    """
    out_dir = Path(out_dir)
    outputs = run_benchmarks([(spec, out_dir)], execution, progress=progress, max_cells=max_cells)[out_dir]
    if plots and max_cells is None:
        from agents.benchmark.plots import draw_all

        outputs["plots"] = draw_all(out_dir, spec, outputs, world_of(spec))
    return outputs


def run_benchmarks(
    jobs: Sequence[tuple[BenchmarkSpec, str | Path]],
    execution: Execution | None = None,
    *,
    progress: ProgressCallback | None = None,
    max_cells: int | None = None,
) -> dict[Path, dict[str, Any]]:
    """Several grids, into one directory or several, as one queue of work.

    Every ``(spec, directory)`` is checked first (as :func:`run_benchmark` describes), then what
    is missing anywhere runs in one queue (:func:`agents.benchmark.execute.compute_all`), and each
    directory's outputs are written once, from all its cells, with the last grid that names it.
    Returns each directory's outputs (with the ``counts`` of the whole queue).
    """
    from coopvln_env.io import check_writable_dir

    execution = execution or Execution()
    jobs = [(spec, Path(out)) for spec, out in jobs]
    for spec, out_dir in jobs:
        if execution.ray in (None, "local"):  # a remote cluster has its own cores
            check_cores(execution.workers, spec.threads)
        check_out(out_dir)
        settings_missing = check_settings(out_dir, spec)
        work = _check_reused(spec, out_dir)
        if work:
            check_writable_dir(out_dir, "benchmark directory")
        if work or settings_missing:
            _check_run_worlds(spec, out_dir, world_of(spec))
            write_settings(out_dir, spec)
    counts = compute_all(jobs, execution, progress=progress, max_cells=max_cells)
    last = {out_dir: spec for spec, out_dir in jobs}
    results = {}
    for out_dir, spec in last.items():
        results[out_dir] = {"counts": counts, **write_outputs(out_dir, spec, world_of(spec).name)}
        logger.info("benchmark %s: %s", out_dir, counts)
    return results


def _check_run_worlds(spec: BenchmarkSpec, out_dir: Path, world) -> None:
    """Every existing run's ``world.json`` against the benchmark's world (before any training)."""
    from agents.training.run import world_record

    record = world_record(world)
    phase1, forks = runs_mod.needed_runs(spec)
    for key in (*phase1, *forks):
        if key.path(out_dir).is_dir():
            runs_mod.check_run(out_dir, key, spec, record)
