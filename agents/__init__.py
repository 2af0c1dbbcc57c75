"""agents: navigation backbone, gating policies and the three-phase hindsight training.

Subpackages: :mod:`agents.models` (the backbone), :mod:`agents.gating` (the gates),
:mod:`agents.agent` (:class:`CoopAgent`), :mod:`agents.training` (phases 1-3, checkpoints),
:mod:`agents.evaluation` (closed-loop evaluation) and :mod:`agents.analysis` (alignment,
firing patterns, t-tests). The names below are imported lazily, so that ``import agents``
(e.g. by the CLI for a model-free command) does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CoopAgent": "agents.agent",
    "BackboneConfig": "agents.models",
    "NavBackbone": "agents.models",
    "make_gate": "agents.gating",
    "GATE_NAMES": "agents.gating",
    "TrainConfig": "agents.training",
    "train": "agents.training",
    "fork_run": "agents.training",
    "evaluate_run": "agents.evaluation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
