"""Benchmarking the gating policies: a seeded, resumable grid with statistics, plots and a report.

``coopvln benchmark`` (:func:`run_benchmark`) and ``coopvln reproduce`` (:func:`reproduce`);
docs/benchmarking.md explains how to run, read and extend them.
"""

from __future__ import annotations

from agents.benchmark.aggregate import t_interval
from agents.benchmark.benchmark import run_benchmark
from agents.benchmark.execute import Execution
from agents.benchmark.report import reproduce
from agents.benchmark.spec import BenchmarkSpec, CellKey, parse_policy

__all__ = [
    "BenchmarkSpec",
    "CellKey",
    "Execution",
    "parse_policy",
    "reproduce",
    "run_benchmark",
    "t_interval",
]
