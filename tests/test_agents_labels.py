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
