"""The oracle: privileged knowledge for imitation learning and analysis, never observed.

It answers, for the current state of a vectorized core, which move leads along a shortest
(metre-weighted) path to the goal — valid anywhere, not only on the reference path, as
EnvDrop's teacher — and how far each agent is from the goal.
"""

from __future__ import annotations

from typing import Any, Protocol


class TeacherTables(Protocol):
    """The two flat tables the teacher reads (of :class:`~coopvln_env.core.tables.StepTables`)."""

    teacher_move: Any  # flat int8: the move index of the next hop toward the goal; K at the goal
    row_base: Any  # (G,) int64: start of the node's row in the flat square tables


class ArrayOps(Protocol):
    """The array operations the teacher uses (``core.xp``: numpy's or torch's, see core/xp.py)."""

    int64: Any

    def take(self, table: Any, rows: Any) -> Any: ...
    def where(self, cond: Any, a: Any, b: Any) -> Any: ...
    def astype(self, a: Any, dtype: Any) -> Any: ...
    def copy(self, a: Any) -> Any: ...


class CoreState(Protocol):
    """What the oracle reads of a :class:`~coopvln_env.core.VectorCoopVLN` (which sits above it).

    The arrays are the core's array library's (numpy, or torch tensors for the torch core).
    """

    xp: ArrayOps
    lut: TeacherTables
    num_envs: int
    num_agents: int
    STOP: int
    node: Any
    goal_local: Any
    acting: Any  # (B,) active and past the talk rounds: the agents whose next step is a move
    dist: Any


def teacher_moves(xp: ArrayOps, tables: TeacherTables, node, goal_local, active, stop: int):
    """(B,) int64 the teacher's move of each agent: the candidate index of the next hop along a
    shortest path from ``node`` to the goal (``goal_local``, its index in the scan); ``stop`` (K)
    at the goal and for agents not ``active`` (finished, or in a talk round: K is the only move
    their mask allows)."""
    move = xp.astype(xp.take(tables.teacher_move, xp.take(tables.row_base, node) + goal_local), xp.int64)
    return xp.where(active, move, stop)


class Oracle:
    """Teacher actions and distances for a :class:`~coopvln_env.core.VectorCoopVLN`, in its array
    library (numpy arrays; tensors on the device for the torch core)."""

    def __init__(self, core: CoreState) -> None:
        self._core = core

    def teacher_moves(self):
        """(E, N) int64: the candidate index of the next hop toward the goal; STOP (K) at the goal.

        Finished agents get STOP, the only move their mask allows; so do agents in a talk round,
        where K is the no-op "stay".
        """
        c = self._core
        move = teacher_moves(c.xp, c.lut, c.node, c.goal_local, c.acting, c.STOP)
        return move.reshape(c.num_envs, c.num_agents)

    def distance_to_goal(self):
        """(E, N) float64 geodesic distance (metres) from each agent to the goal (a copy)."""
        c = self._core
        return c.xp.copy(c.dist.reshape(c.num_envs, c.num_agents))
