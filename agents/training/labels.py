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

``rule="counterfactual"`` asks whether j's message *changes* a partner's move for the better:
``y_j(t) = OR_{i != j} [a_hat_i^{+j}(t+1) == a*_i(t+1)] and [a_hat_i(t+1) != a*_i(t+1)]``, where
``a_hat_i^{+j}(t+1)`` is receiver i's argmax at t+1 with j's step-t message in its inbox and
``a_hat_i(t+1)`` its argmax with the inbox of the rollout (phase 2: empty): two forward passes of
i's policy from the same state and observation (messages land one step later). For N > 2 each
receiver hears j alone and the label is "any receiver gains". It needs those extra passes
(``heard``); its label set is the sender rule's.

With ``senders`` (``finished_can_send``: a finished agent of a running episode may send) the
finished agents' steps join the label set as well. The paper and sender rules read the agent's
own move, which a finished agent does not take, so its rows are labelled 0 there (a scout stays
silent); only the counterfactual rule, which reads the partner alone, can make it talk.

Talk rounds (``talk``: the env's ``talk_rounds``, the first R rows of every episode) have no own
move to be right or wrong about (the move is the no-op K, predicted and taught alike). Under the
paper and sender rules, every talk-round step of agent j is labelled by the sender rule on the
first move: ``y_j(r) = [a_hat_j(R) == a*_j(R)] and [a_hat_i(R) != a*_i(R)]`` for a partner i (j
will be right at its first move, a partner wrong at its own, and what j says in a talk round is
heard before that move); it belongs to the label set when a partner is active at the first move
(``"exclude"``), or always (``"zero"``). The counterfactual rule needs no exception: a message
sent in the last talk round lands at the receivers' first move, which is what it compares (earlier
rounds land in a talk round, where no move can gain, so they are labelled 0). Move steps keep
their labels; the first move is row R.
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
    heard: np.ndarray | None = None,
    senders: np.ndarray | None = None,
    talk: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Labels of every (step, env, agent) of a no-message rollout.

    Args:
        predicted: (T, E, N) int, the policy's predicted move a_hat_i(t) (its argmax).
        teacher: (T, E, N) int, the oracle's move a*_i(t) at the state reached.
        active: (T, E, N) bool, whether agent i acted at step t.
        finished_partner: ``"exclude"`` or ``"zero"`` (see the module docstring).
        rule: one of :data:`~agents.options.LABEL_RULES` (see the module docstring).
        heard: (T, E, N, N) int, ``rule="counterfactual"`` only: ``heard[t, e, j, i]`` is receiver
            i's argmax at step t+1 with sender j's step-t message in its inbox (the diagonal and
            the last row are never read).
        senders: (T, E, N) bool, the agents that may send at t (None: the active ones); a
            superset of ``active`` (``finished_can_send`` adds finished agents).
        talk: (T, E, N) bool, the talk-round steps (None: no talk rounds; see the module
            docstring for their labels).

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
    if senders is None:
        senders = active
    else:
        senders = np.asarray(senders, dtype=bool)
        if senders.shape != active.shape or (active & ~senders).any():
            raise DataError(
                f"senders must be a (T, E, N) superset of active {active.shape}; got {senders.shape}"
            )
    right = (predicted == teacher) & active
    wrong = (predicted != teacher) & active
    n = active.shape[-1]
    if rule == "counterfactual":
        labels = _receiver_gains(predicted, teacher, active, heard)
        partners_active = _partners(_next_step(active))
    elif rule == "sender":
        # The partner's side is read one step later, when a message sent at t lands.
        wrong_next, active_next = _next_step(wrong), _next_step(active)
        labels = right & (_partners(wrong_next) > 0)
        partners_active = _partners(active_next)
    else:
        labels = wrong & (_partners(right) > 0)
        partners_active = _partners(active)
    if finished_partner == "exclude":
        valid = senders & (partners_active > 0)
    else:
        valid = senders.copy()
    if talk is not None and rule != "counterfactual":
        talk = np.asarray(talk, dtype=bool)
        if talk.shape != active.shape:
            raise DataError(f"talk must have the (T, E, N) shape {active.shape}; got {talk.shape}")
        if talk.any():
            labels, valid = _talk_round_labels(
                labels, valid, right, wrong, active, senders, talk, finished_partner
            )
    if n == 1:
        valid = np.zeros_like(active)
    labels &= valid
    return labels.astype(np.int8), valid


def _talk_round_labels(
    labels: np.ndarray,
    valid: np.ndarray,
    right: np.ndarray,
    wrong: np.ndarray,
    active: np.ndarray,
    senders: np.ndarray,
    talk: np.ndarray,
    finished_partner: str,
) -> tuple[np.ndarray, np.ndarray]:
    """``labels`` and ``valid`` with every talk-round row relabelled by the sender rule on the
    first move (row R of each env, R its number of talk rounds; the module docstring)."""
    t, e, _ = active.shape
    first = np.minimum(talk.any(axis=-1).sum(axis=0), t - 1)  # (E,) the first move's row
    envs = np.arange(e)
    right_first, wrong_first, active_first = right[first, envs], wrong[first, envs], active[first, envs]
    first_label = right_first & (_partners(wrong_first) > 0)  # (E, N)
    first_valid = _partners(active_first) > 0 if finished_partner == "exclude" else np.ones_like(first_label)
    labels = np.where(talk, first_label[None], labels)
    valid = np.where(talk, senders & first_valid[None], valid)
    return labels, valid


def _receiver_gains(
    predicted: np.ndarray, teacher: np.ndarray, active: np.ndarray, heard: np.ndarray | None
) -> np.ndarray:
    """(T, E, N) bool: some receiver i != j is right at t+1 with j's step-t message, wrong without."""
    t, e, n = active.shape
    if heard is None:
        raise DataError("label_rule='counterfactual' needs the receivers' moves with the message (heard)")
    heard = np.asarray(heard)
    if heard.shape != (t, e, n, n):
        raise DataError(f"heard must be (T, E, N, N) = {(t, e, n, n)}; got {heard.shape}")
    teacher_next = _next_step(teacher)[:, :, None, :]  # (T, E, 1, receiver)
    active_next = _next_step(active)[:, :, None, :]
    right_without = (_next_step(predicted) == _next_step(teacher))[:, :, None, :]
    gains = (heard == teacher_next) & ~right_without & active_next  # (T, E, sender, receiver)
    gains &= ~np.eye(n, dtype=bool)  # a sender is not its own receiver
    return gains.any(axis=-1)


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
