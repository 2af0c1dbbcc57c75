"""Hindsight labels on hand-built rollouts (exact expected labels) and the simulated budget."""

from __future__ import annotations

import numpy as np
import pytest

from agents.training.labels import hindsight_labels, simulated_budget_left

S = 15  # STOP


def arrays(rows: list[list[tuple[int, int, bool]]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """rows[t][i] = (predicted, teacher, active) for agent i at step t, one env."""
    pred = np.array([[[a for a, _, _ in r]] for r in rows])
    teach = np.array([[[b for _, b, _ in r]] for r in rows])
    act = np.array([[[c for _, _, c in r]] for r in rows])
    return pred, teach, act


def test_two_agents_exact_labels() -> None:
    rows = [
        # agent_0 (pred, teacher, active), agent_1
        [(1, 2, True), (3, 3, True)],  # 0 wrong, 1 right -> y0 = 1, y1 = 0
        [(2, 2, True), (4, 0, True)],  # 0 right, 1 wrong -> y0 = 0, y1 = 1
        [(5, 1, True), (0, 1, True)],  # both wrong -> 0, 0
        [(1, 1, True), (S, S, True)],  # both right -> 0, 0 (agent_1 stops correctly)
        [(0, 3, True), (S, S, False)],  # agent_1 finished: excluded for both
        [(S, S, False), (S, S, False)],  # nobody active
    ]
    y, valid = hindsight_labels(*arrays(rows))
    assert y[:, 0].tolist() == [[1, 0], [0, 1], [0, 0], [0, 0], [0, 0], [0, 0]]
    assert valid[:, 0].tolist() == [[True, True]] * 4 + [[False, False], [False, False]]


def test_finished_partner_zero_rule() -> None:
    rows = [
        [(1, 2, True), (S, S, False)],  # partner finished, agent_0 wrong: label 0, kept
        [(2, 2, True), (S, S, False)],
    ]
    y, valid = hindsight_labels(*arrays(rows), finished_partner="zero")
    assert y[:, 0].tolist() == [[0, 0], [0, 0]]
    assert valid[:, 0].tolist() == [[True, False], [True, False]]
    y, valid = hindsight_labels(*arrays(rows), finished_partner="exclude")
    assert not valid.any()


def test_three_agents_any_partner_right_and_finished_partners() -> None:
    rows = [
        [
            (1, 2, True),
            (3, 3, True),
            (0, 1, True),
        ],  # 0 wrong (1 right) -> 1; 1 right -> 0; 2 wrong (1 right) -> 1
        [(1, 2, True), (0, 1, True), (4, 5, True)],  # all wrong -> 0 0 0
        [(1, 2, True), (S, S, False), (4, 4, True)],  # 1 finished; 0 wrong, 2 right -> y0 = 1, y2 = 0
        [(1, 2, True), (S, S, False), (S, S, False)],  # both partners finished: 0 excluded
        [(2, 3, True), (1, 1, False), (3, 0, True)],  # a finished partner never counts as right: y0 = y2 = 0
    ]
    y, valid = hindsight_labels(*arrays(rows))
    assert y[:, 0].tolist() == [[1, 0, 1], [0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 0]]
    assert valid[:, 0].tolist() == [
        [True, True, True],
        [True, True, True],
        [True, False, True],
        [False, False, False],
        [True, False, True],
    ]


def test_single_agent_has_no_labels() -> None:
    y, valid = hindsight_labels(np.zeros((3, 2, 1)), np.ones((3, 2, 1)), np.ones((3, 2, 1), bool))
    assert not valid.any() and not y.any()


def test_shape_errors() -> None:
    with pytest.raises(ValueError, match="shape"):
        hindsight_labels(np.zeros((2, 1, 2)), np.zeros((2, 1, 3)), np.ones((2, 1, 2), bool))
    with pytest.raises(ValueError, match="finished_partner"):
        hindsight_labels(
            np.zeros((2, 1, 2)), np.zeros((2, 1, 2)), np.ones((2, 1, 2), bool), finished_partner="maybe"
        )


def test_simulated_budget_counts_ideal_sends() -> None:
    y = np.array([1, 0, 1, 1, 1, 0])[:, None, None]
    valid = np.ones_like(y, dtype=bool)
    assert simulated_budget_left(y, valid, 3).ravel().tolist() == pytest.approx(
        [1, 2 / 3, 2 / 3, 1 / 3, 0, 0]
    )
    assert simulated_budget_left(y, valid, None).ravel().tolist() == [1.0] * 6
    assert simulated_budget_left(y, valid, 0).ravel().tolist() == [0.0] * 6


# ------------------------------------------------------------------ the counterfactual rule
def counterfactual_rollout() -> dict[str, np.ndarray]:
    """A hand-built 2-agent rollout, one env, T = 5, with both passes of every receiver.

    ``heard[t, 0, j, i]`` is receiver i's move at t+1 with sender j's step-t message; ``pred`` is
    the rollout's own (no-message) move. Step by step, with the receiver's step t+1:
      t=0: agent_1 at 1 is wrong alone (3 vs 2), right with agent_0's message -> y_0(0) = 1;
           agent_0 at 1 is right alone and with agent_1's message -> y_1(0) = 0.
      t=1: agent_0 at 2 is right alone, wrong with agent_1's message (a harmful message):
           y_1(1) = 0 (swap the passes and it becomes 1); agent_1 at 2 wrong both ways -> y_0(1) = 0.
      t=2: agent_0 finishes (it STOPs at 2 and is inactive from 3); agent_1 at 3 gains from
           agent_0's message -> y_0(2) = 1; agent_0 at 3 is inactive -> y_1(2) = 0.
      t=3: agent_0 is finished: with senders (finished_can_send) it is a label row, and agent_1 at
           4 gains from its message -> y_0(3) = 1 (a scout that guides); else not a row.
      t=4: the last step: no t+1, no partner active after it -> nothing (exclude).
    """
    pred = np.array([[0, 5], [1, 3], [1, 7], [S, 6], [S, 2]])[:, None, :]
    teacher = np.array([[0, 5], [1, 2], [1, 4], [S, 1], [S, 0]])[:, None, :]
    active = np.array([[1, 1], [1, 1], [1, 1], [0, 1], [0, 1]], dtype=bool)[:, None, :]
    heard = np.full((5, 1, 2, 2), -1)
    # heard[t, 0, sender, receiver]
    heard[0, 0, 0, 1], heard[0, 0, 1, 0] = 2, 1  # t=0: agent_1 gains; agent_0 right both ways
    heard[1, 0, 1, 0], heard[1, 0, 0, 1] = 4, 9  # t=1: agent_0 loses (harmful), agent_1 wrong both
    heard[2, 0, 0, 1], heard[2, 0, 1, 0] = 1, S  # t=2: agent_1 gains; agent_0 inactive at 3
    heard[3, 0, 0, 1], heard[3, 0, 1, 0] = 0, S  # t=3: the finished scout's message helps agent_1
    return {"predicted": pred, "teacher": teacher, "active": active, "heard": heard}


def swapped(r: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The same rollout with the two passes of every receiver exchanged (N = 2)."""
    pred, heard = r["predicted"].copy(), r["heard"].copy()
    for t in range(len(pred) - 1):
        for i in (0, 1):
            pred[t + 1, 0, i], heard[t, 0, 1 - i, i] = r["heard"][t, 0, 1 - i, i], r["predicted"][t + 1, 0, i]
    return {**r, "predicted": pred, "heard": heard}


def counterfactual(r: dict[str, np.ndarray], **kw) -> tuple[np.ndarray, np.ndarray]:
    return hindsight_labels(
        r["predicted"], r["teacher"], r["active"], rule="counterfactual", heard=r["heard"], **kw
    )


def test_counterfactual_rule_exact_labels_on_a_hand_built_rollout() -> None:
    y, valid = counterfactual(counterfactual_rollout())
    assert y[:, 0].tolist() == [[1, 0], [0, 0], [1, 0], [0, 0], [0, 0]]
    assert valid[:, 0].tolist() == [[True, True], [True, True], [True, False], [False, False], [False, False]]


def test_counterfactual_rule_fails_if_the_two_passes_are_swapped() -> None:
    r = counterfactual_rollout()
    y_swapped, _ = counterfactual(swapped(r))
    # With the passes exchanged the harmful message of t=1 reads as a gain and t=0's gain as none.
    assert y_swapped[:, 0].tolist() == [[0, 0], [0, 1], [0, 0], [0, 0], [0, 0]]
    assert not np.array_equal(y_swapped, counterfactual(r)[0])


def test_counterfactual_rule_labels_a_finished_scout_only_with_senders() -> None:
    r = counterfactual_rollout()
    senders = np.repeat(r["active"].any(axis=-1, keepdims=True), 2, axis=-1)
    y, valid = counterfactual(r, senders=senders)
    assert y[:, 0].tolist() == [[1, 0], [0, 0], [1, 0], [1, 0], [0, 0]]
    assert valid[3, 0].tolist() == [True, False]
    # The paper and sender rules read the agent's own move: a finished agent's rows are 0.
    for rule in ("paper", "sender"):
        y, valid = hindsight_labels(r["predicted"], r["teacher"], r["active"], rule=rule, senders=senders)
        finished_rows = valid & ~r["active"]
        assert finished_rows.any() and not y[finished_rows].any()


def test_counterfactual_rule_three_agents_any_receiver_gains() -> None:
    pred = np.array([[0, 0, 0], [1, 1, 1]])[:, None, :]
    teacher = np.array([[0, 0, 0], [2, 2, 1]])[:, None, :]  # at t=1 receivers 0 and 1 are wrong alone
    active = np.ones((2, 1, 3), dtype=bool)
    heard = np.full((2, 1, 3, 3), 1)  # with any message everyone still plays 1 ...
    heard[0, 0, 2, 1] = 2  # ... except receiver 1 hearing sender 2: it gains
    heard[0, 0, 0, 0] = 2  # the diagonal is never read (a sender is not its own receiver)
    y, valid = hindsight_labels(pred, teacher, active, rule="counterfactual", heard=heard)
    assert y[0, 0].tolist() == [0, 0, 1] and valid[0, 0].all()
    assert not valid[1].any()  # the last step has no t+1


def test_counterfactual_rule_needs_the_heard_moves() -> None:
    r = counterfactual_rollout()
    with pytest.raises(ValueError, match="heard"):
        hindsight_labels(r["predicted"], r["teacher"], r["active"], rule="counterfactual")
    with pytest.raises(ValueError, match="heard"):
        hindsight_labels(
            r["predicted"], r["teacher"], r["active"], rule="counterfactual", heard=r["heard"][..., :1]
        )
    with pytest.raises(ValueError, match="senders"):
        hindsight_labels(r["predicted"], r["teacher"], r["active"], senders=np.zeros_like(r["active"]))


def test_heard_moves_puts_each_sender_receiver_pair_in_its_cell() -> None:
    """gate_phase.heard_moves with N = 3: cell [e, j, i] holds receiver i's move on j's message."""
    import torch

    from agents.training.gate_phase import heard_moves
    from agents.training.rollout import Step

    e, n = 2, 3

    class Recorder:
        """A stand-in agent: receiver b % n hearing message value v plays move v * n + b % n."""

        device = torch.device("cpu")

        def counterfactual(self, result, inbox, arrived):
            move = inbox[:, 0].long() * n + torch.arange(e * n) % n
            return type("Out", (), {"logits": torch.nn.functional.one_hot(move, n * n + n).float()})()

    sent = torch.arange(n, dtype=torch.float32).repeat(e)[:, None]  # agent j sends the value j
    zeros = torch.zeros(e * n, dtype=torch.long)
    step = Step(None, zeros, zeros, zeros, e, n)
    out = heard_moves(Recorder(), step, sent)
    for j in range(n):
        for i in range(n):
            assert (out[:, j, i] == (-1 if i == j else j * n + i)).all()
