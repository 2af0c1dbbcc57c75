"""Evaluation of a trained run with any gate, through the environment: the analyses' input.

:func:`evaluate_run` loads a run directory (:mod:`agents.evaluation.runs`: its last checkpoint
and ``gate_stats.json`` as a :class:`LoadedRun`), builds the CoopAgent with the asked gate
(:func:`build_gate`) and runs every episode of a split once, under one of two protocols:

* ``"closed-loop"`` (the default, and the one this project stands for): each agent observes
  what its own moves lead to, via ``coopvln_env.closed_loop.evaluate_policy``; metrics are the
  VLN suite per agent against its own reference sub-path.
* ``"open-loop"``, the seed paper's protocol, for comparison only
  (:mod:`agents.evaluation.open_loop`).

``random`` is matched per agent on the evaluated split (:mod:`agents.evaluation.matching`);
``random@team`` is the paper's team rate measured on training episodes.

Records are labelled at the source (:mod:`agents.evaluation.records`): the agent receives the
env's infos after every reset and step (``CoopAgent.observe``), so each per-step record carries
the env's own ``infos["episode_index"]`` and ``infos["transmitted"]``. Nothing is re-joined by
batch order.

The returned dict is JSON-ready (NaN written as None) and is what :mod:`agents.analysis` and
``agents.benchmark`` read.
"""

from __future__ import annotations

from agents.evaluation.evaluate import evaluate_run
from agents.evaluation.matching import Matching, match_rates
from agents.evaluation.open_loop import OPEN_LOOP_RANDOM_RATE, evaluate_open_loop
from agents.evaluation.records import firing_statistics, message_summary, per_episode_table, step_table
from agents.evaluation.runs import (
    MODEL_FREE,
    LoadedRun,
    build_gate,
    latest_checkpoint,
    load_run,
    policy_names,
)
from agents.options import PROTOCOLS

__all__ = [
    "MODEL_FREE",
    "OPEN_LOOP_RANDOM_RATE",
    "PROTOCOLS",
    "LoadedRun",
    "Matching",
    "build_gate",
    "evaluate_open_loop",
    "evaluate_run",
    "firing_statistics",
    "latest_checkpoint",
    "load_run",
    "match_rates",
    "message_summary",
    "per_episode_table",
    "policy_names",
    "step_table",
]
