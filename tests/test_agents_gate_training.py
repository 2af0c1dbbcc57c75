"""The gate learns: loss falls and held-out balanced accuracy beats chance on separable data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.training.gate_training import classification_metrics, split_by_group, train_gate


def synthetic(seed: int, n: int = 3000, h: int = 16, pos_rate: float = 0.15):
    """Rare positives, linearly separable along a direction of h (plus budget-dependence)."""
    rng = np.random.default_rng(seed)
    hidden = rng.normal(size=(n, h)).astype(np.float32)
    direction = rng.normal(size=h)
    direction /= np.linalg.norm(direction)
    score = hidden @ direction
    threshold = np.quantile(score, 1 - pos_rate)
    budget = rng.random(n).astype(np.float32)
    labels = ((score > threshold) & (budget > 0.1)).astype(np.int8)
    groups = np.repeat(np.arange(n // 10), 10)
    return hidden, budget, labels, groups


def test_gate_learns_separable_labels() -> None:
    hidden, budget, labels, groups = synthetic(0)
    mlp, report = train_gate(
        hidden, budget, labels, groups, width=32, epochs=25, lr=3e-3, batch_size=256, seed=0
    )
    assert report.train_loss[-1] < 0.5 * report.train_loss[0]
    assert report.val_loss[-1] < report.val_loss[0]
    val = report.val
    assert val["balanced_accuracy"] > 0.85 > val["chance_balanced_accuracy"]
    assert report.pos_weight > 3  # class balance: many more negatives
    assert 0.05 < val["firing_rate"] < 0.4
    # A trivial "never send" scores the chance accuracy and a balanced accuracy of one half.
    y = (labels > 0.5).astype(np.float64)
    never = classification_metrics(np.zeros(len(y)), y, tau=0.4)
    assert never["accuracy"] == pytest.approx(never["chance_accuracy"]) and never["balanced_accuracy"] == 0.5
    assert val["balanced_accuracy"] > never["balanced_accuracy"]


def test_gate_training_is_seeded() -> None:
    data = synthetic(1, n=600)
    _, r1 = train_gate(*data, width=8, epochs=3, seed=4)
    _, r2 = train_gate(*data, width=8, epochs=3, seed=4)
    assert r1.train_loss == r2.train_loss
    state = torch.get_rng_state()
    train_gate(*data, width=8, epochs=1, seed=4)
    assert torch.equal(state, torch.get_rng_state())  # the global RNG is left alone


def test_split_keeps_episodes_whole() -> None:
    groups = np.repeat(np.arange(50), 7)
    tr, va = split_by_group(groups, 0.2, seed=0)
    assert not (tr & va).any() and (tr | va).all()
    assert set(groups[tr]).isdisjoint(set(groups[va]))
    assert len(set(groups[va])) == 10


def test_classification_metrics() -> None:
    m = classification_metrics(np.array([0.9, 0.1, 0.6, 0.2]), np.array([1, 0, 0, 1]), tau=0.5)
    assert m["accuracy"] == 0.5 and m["balanced_accuracy"] == 0.5 and m["firing_rate"] == 0.5
    assert m["precision"] == 0.5 and m["recall"] == 0.5


def test_plain_bce_fires_less_than_the_balanced_one() -> None:
    """The ablation's loss: unweighted BCE on rare, weakly predictable positives rarely clears tau."""
    rng = np.random.default_rng(2)
    hidden = rng.normal(size=(2000, 8)).astype(np.float32)
    labels = (rng.random(2000) < 0.1 + 0.1 * (hidden[:, 0] > 0)).astype(np.int8)
    budget = np.ones(2000, np.float32)
    groups = np.repeat(np.arange(200), 10)
    kw = dict(width=16, epochs=8, lr=3e-3, batch_size=128, seed=0)
    _, plain = train_gate(hidden, budget, labels, groups, loss="plain", **kw)
    _, balanced = train_gate(hidden, budget, labels, groups, loss="balanced", **kw)
    assert plain.pos_weight == 1.0 and balanced.pos_weight > 4
    assert plain.val["firing_rate"] < 0.05 < 0.3 < balanced.val["firing_rate"]
    import pytest

    from coopvln_env.errors import ConfigError

    with pytest.raises(ConfigError, match="gate loss"):
        train_gate(hidden, budget, labels, groups, loss="focal", epochs=1)
