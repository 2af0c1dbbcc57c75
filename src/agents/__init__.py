"""agents: navigation backbone, gating policies and the three-phase hindsight training."""

from __future__ import annotations
