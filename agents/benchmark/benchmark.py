"""The benchmark driver: check the directory, compute what is missing, rebuild the outputs."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from agents.benchmark.execute import Execution, ProgressCallback, check_cores, compute_missing, world_of
from agents.benchmark.outputs import write_outputs
from agents.benchmark.spec import BenchmarkSpec, check_settings

logger = logging.getLogger(__name__)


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
        RunDirectoryError: ``out_dir`` holds a benchmark made with other settings.
        ConfigError: a bad grid, or more workers x threads than cores.
    """
    out_dir = Path(out_dir)
    execution = execution or Execution()
    if execution.ray in (None, "local"):  # a remote cluster has its own cores
        check_cores(execution.workers, spec.threads)
    check_settings(out_dir, spec)
    counts = compute_missing(spec, out_dir, execution, progress=progress, max_cells=max_cells)
    world = world_of(spec)
    outputs = write_outputs(out_dir, spec, world.name)
    if plots and max_cells is None:
        from agents.benchmark.plots import draw_all

        outputs["plots"] = draw_all(out_dir, spec, outputs, world)
    logger.info("benchmark %s: %s", out_dir, counts)
    return {"counts": counts, **outputs}
