"""Hindsight labels (the paper's Eq. 2) and the simulated remaining budget of phase 2.

``y_i(t) = [a_hat_i(t) != a*_i(t)] and [a_hat_j(t) == a*_j(t)]``: agent i was wrong while its
partner was right, so a message from the partner could have helped. For N > 2 the partner
clause is "any partner right" (the paper's Limitations paragraph).

Which steps carry a label:

* agent i must be active at t (a finished agent takes no decision);
* a partner counts as "right" only if it is active at t: a finished partner can no longer
  send (the environment ignores a finished agent's actions), so it cannot be the one who
  helps. With ``finished_partner="exclude"`` (default) steps where every partner has
  finished are dropped from the label set, as the paper labels "steps where both are
  active"; with ``"zero"`` they are kept with label 0.

``rule="sender"`` labels the agent that should *send* instead (the paper's rule trains agent
i's gate, which makes i broadcast, on steps where i needed to *receive*):
``y_j(t) = [a_hat_j(t) == a*_j(t)] and [a_hat_i(t+1) != a*_i(t+1)]`` for a partner i: j is right
now and a partner will be wrong when the message lands (one step of latency), all from
quantities of j's own rollout. A step of j belongs to the label set when j is active at t and
a partner is active at t+1 (``"exclude"``), or whenever j is active (``"zero"``); the last step
has no t+1, so no partner counts as active after it.
"""

from __future__ import annotations

import numpy as np

from agents.options import LABEL_RULES
from coopvln_env.errors import ConfigError, DataError


def hindsight_labels(
    predicted: np.ndarray,
    teacher: np.ndarray,
    active: np.ndarray,
    finished_partner: str = "exclude",
    rule: str = "paper",
) -> tuple[np.ndarray, np.ndarray]:
    """Labels of every (step, env, agent) of a no-message rollout.

    Args:
        predicted: (T, E, N) int, the policy's predicted move a_hat_i(t) (its argmax).
        teacher: (T, E, N) int, the oracle's move a*_i(t) at the state reached.
        active: (T, E, N) bool, whether agent i acted at step t.
        finished_partner: ``"exclude"`` or ``"zero"`` (see the module docstring).
        rule: ``"paper"`` (Eq. 2) or ``"sender"`` (see the module docstring).

    Returns:
        ``(labels, valid)``: (T, E, N) int8 in {0, 1} (0 where not valid) and (T, E, N) bool,
        the steps that belong to the label set.
    """
    predicted = np.asarray(predicted)
    teacher = np.asarray(teacher)
    active = np.asarray(active, dtype=bool)
    if predicted.shape != teacher.shape or predicted.shape != active.shape or predicted.ndim != 3:
        raise DataError(
            f"predicted, teacher and active must share one (T, E, N) shape; got {predicted.shape}, {teacher.shape}, {active.shape}"
        )
    if finished_partner not in ("exclude", "zero"):
        raise ConfigError(f"finished_partner must be 'exclude' or 'zero', got {finished_partner!r}")
    if rule not in LABEL_RULES:
        raise ConfigError(f"label rule must be one of {LABEL_RULES}, got {rule!r}")
    right = (predicted == teacher) & active
    wrong = (predicted != teacher) & active
    n = active.shape[-1]
    if rule == "sender":
        # The partner's side is read one step later, when a message sent at t lands.
        wrong_next, active_next = _next_step(wrong), _next_step(active)
        labels = right & (_partners(wrong_next) > 0)
        partners_active = _partners(active_next)
    else:
        labels = wrong & (_partners(right) > 0)
        partners_active = _partners(active)
    if finished_partner == "exclude":
        valid = active & (partners_active > 0)
    else:
        valid = active.copy()
    if n == 1:
        valid = np.zeros_like(active)
    labels &= valid
    return labels.astype(np.int8), valid


def _partners(x: np.ndarray) -> np.ndarray:
    """(T, E, N) count of partners with ``x`` set: the total over agents minus self."""
    return x.sum(axis=-1, keepdims=True) - x


def _next_step(x: np.ndarray) -> np.ndarray:
    """(T, E, N) ``x`` one step ahead: row t holds x(t+1), the last row False."""
    out = np.zeros_like(x)
    out[:-1] = x[1:]
    return out


def simulated_budget_left(labels: np.ndarray, valid: np.ndarray, budget: int | None) -> np.ndarray:
    """b_rem(t) as if the gate had sent at every label-1 step (phase 2 has no messages).

    Without this the gate would only ever see a full budget in training (no message is sent
    while labels are collected), and its budget input would carry no information. Counting
    the sends an ideal gate would have made gives it the budget trajectory it will meet.

    Args:
        labels: (T, E, N) {0, 1}.
        valid: (T, E, N) bool.
        budget: B (None = unlimited: always 1.0; 0: always 0.0).

    Returns:
        (T, E, N) float32 in [0, 1], the remaining share before each step's send.
    """
    labels = np.asarray(labels)
    if budget is None:
        return np.ones(labels.shape, dtype=np.float32)
    if budget == 0:
        return np.zeros(labels.shape, dtype=np.float32)
    sent = np.cumsum((labels > 0) & np.asarray(valid, dtype=bool), axis=0)
    sent_before = sent - ((labels > 0) & valid)
    return (np.maximum(budget - sent_before, 0) / budget).astype(np.float32)
