"""Benchmarking the gating policies: a seeded, resumable grid with statistics, plots and a report.

``coopvln benchmark`` (:func:`run_benchmark`) and ``coopvln reproduce`` (:func:`reproduce`);
docs/benchmarking.md explains how to run, read and extend them. The names below are imported
lazily, so that the CLI's ``import agents.benchmark.commands`` does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "BenchmarkSpec": "agents.benchmark.spec",
    "CellKey": "agents.benchmark.spec",
    "Execution": "agents.benchmark.execute",
    "parse_policy": "agents.benchmark.spec",
    "reproduce": "agents.benchmark.report",
    "run_benchmark": "agents.benchmark.benchmark",
    "t_interval": "agents.benchmark.aggregate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'agents.benchmark' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
