"""The oracle: privileged knowledge for imitation learning and analysis, never observed.

It answers, for the current state of a vectorized core, which move leads along a shortest
(metre-weighted) path to the goal — valid anywhere, not only on the reference path, as
EnvDrop's teacher — and how far each agent is from the goal.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class TeacherTables(Protocol):
    """The two flat tables of :class:`~coopvln_env.core.tables.GraphTables` the teacher reads."""

    teacher_move: np.ndarray
    row_base: np.ndarray


class CoreState(Protocol):
    """What the oracle reads of a :class:`~coopvln_env.core.VectorCoopVLN` (which sits above it)."""

    tables: TeacherTables
    num_envs: int
    num_agents: int
    STOP: int
    node: np.ndarray
    goal_local: np.ndarray
    active: np.ndarray
    dist: np.ndarray


class Oracle:
    """Teacher actions and distances for a :class:`~coopvln_env.core.VectorCoopVLN`."""

    def __init__(self, core: CoreState) -> None:
        self._core = core

    def teacher_moves(self) -> np.ndarray:
        """(E, N) int64: the candidate index of the next hop toward the goal; STOP (K) at the goal.

        Finished agents get STOP, the only move their mask allows.
        """
        c, t = self._core, self._core.tables
        move = t.teacher_move[t.row_base[c.node] + c.goal_local].astype(np.int64)
        return np.where(c.active, move, c.STOP).reshape(c.num_envs, c.num_agents)

    def distance_to_goal(self) -> np.ndarray:
        """(E, N) float64 geodesic distance (metres) from each agent to the goal."""
        c = self._core
        return c.dist.reshape(c.num_envs, c.num_agents).copy()
