"""Supervised training of the hindsight gate on (h_i(t), b_rem(t), y_i(t)) tuples.

Two losses (``TrainConfig.gate_loss``). ``"balanced"`` (default): positives are rare (an
agent wrong while its partner is right), so an unweighted loss is minimised by never
sending; ``pos_weight = #neg / #pos`` gives both classes the same total weight. ``"plain"``:
the paper's unweighted BCE, kept for the ablation, since the weighting decides the firing
rate. The held-out set is split by *episode* (all steps of one episode on the same side),
since steps of one episode share most of their hidden state.

With ``finished`` (runs with ``finished_can_send``) the MLP is built with its finished input
(:class:`~agents.gating.learned.GateMLP`) and every sample carries the flag; without it the
samples, the MLP and every number are the paper's.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from agents.gating.learned import GateMLP
from agents.training.config import GATE_LOSSES
from coopvln_env.errors import ConfigError, DataError

logger = logging.getLogger(__name__)


@dataclass
class GateReport:
    """Outcome of gate training (JSON-ready through :meth:`to_dict`).

    Attributes:
        train_loss: mean weighted BCE per epoch on the training part.
        val_loss: the same on the held-out part after each epoch.
        dev_loss: the same on a dev part of the training episodes. The kept weights are those
            of the epoch with the best dev *balanced accuracy* at tau (early stopping on the
            quantity reported; the weighted BCE bottoms out within a few epochs while the
            ranking keeps improving). The held-out part plays no role in the choice.
        best_epoch: the kept epoch (1-based).
        val: held-out metrics at the threshold tau: accuracy, balanced accuracy, precision,
            recall, firing rate (share of steps with p > tau), and the chance levels
            (majority-class accuracy, balanced accuracy 0.5).
        counts: sizes and positive rates of both parts.
        pos_weight: the BCE positive weight used (1.0 for the plain loss).
    """

    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    dev_loss: list[float] = field(default_factory=list)
    best_epoch: int = 0
    val: dict[str, float] = field(default_factory=dict)
    counts: dict[str, float] = field(default_factory=dict)
    pos_weight: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "train_loss": self.train_loss,
            "val_loss": self.val_loss,
            "dev_loss": self.dev_loss,
            "best_epoch": self.best_epoch,
            "val": self.val,
            "counts": self.counts,
            "pos_weight": self.pos_weight,
        }


def split_by_group(groups: np.ndarray, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (train, val) that keep every group (episode) on one side."""
    uniq = np.unique(groups)
    rng = np.random.default_rng([seed, 7])
    perm = rng.permutation(uniq)
    n_val = max(1, int(round(val_fraction * len(uniq)))) if len(uniq) > 1 else 0
    val_groups = perm[:n_val]
    val = np.isin(groups, val_groups)
    return ~val, val


def gate_loss_fn(labels: np.ndarray, loss: str, device: torch.device) -> tuple[nn.Module, float]:
    """The BCE of ``loss`` for training labels ``labels`` (S,), and its positive weight."""
    if loss == "plain":
        return nn.BCEWithLogitsLoss(), 1.0
    if loss != "balanced":
        raise ConfigError(f"gate loss must be one of {GATE_LOSSES}, got {loss!r}")
    n_pos = float(labels.sum())
    n_neg = float(len(labels)) - n_pos
    pos_weight = n_neg / n_pos if n_pos > 0 else 1.0
    return nn.BCEWithLogitsLoss(pos_weight=torch.tensor(pos_weight, device=device)), pos_weight


def classification_metrics(prob: np.ndarray, y: np.ndarray, tau: float) -> dict[str, float]:
    """Accuracy, balanced accuracy, precision, recall and firing rate at threshold ``tau``."""
    pred = prob > tau
    y = y.astype(bool)
    tp = float((pred & y).sum())
    tn = float((~pred & ~y).sum())
    fp = float((pred & ~y).sum())
    fn = float((~pred & y).sum())
    pos, neg = tp + fn, tn + fp
    tpr = tp / pos if pos else float("nan")
    tnr = tn / neg if neg else float("nan")
    n = max(len(y), 1)
    return {
        "accuracy": (tp + tn) / n,
        "balanced_accuracy": float(np.nanmean([tpr, tnr])) if pos or neg else float("nan"),
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "recall": tpr,
        "firing_rate": float(pred.mean()) if len(pred) else float("nan"),
        "positive_rate": pos / n,
        "chance_accuracy": max(pos, neg) / n,
        "chance_balanced_accuracy": 0.5,
    }


@dataclass
class GateSamples:
    """One part (fit, dev or held-out) of the gate's training tuples, as tensors on the device."""

    hidden: torch.Tensor
    budget_left: torch.Tensor
    labels: torch.Tensor
    finished: torch.Tensor | None = None

    @classmethod
    def take(
        cls, mask: np.ndarray, hidden, budget_left, labels, device: torch.device, finished=None
    ) -> GateSamples:
        arrays = (hidden, budget_left, labels) + (() if finished is None else (finished,))
        return cls(*(torch.as_tensor(a[mask], device=device) for a in arrays))

    def logits(self, mlp: GateMLP, rows: torch.Tensor | None = None) -> torch.Tensor:
        """The MLP's send logits of every sample, or of ``rows``."""
        if rows is None:
            return mlp(self.hidden, self.budget_left, self.finished)
        finished = None if self.finished is None else self.finished[rows]
        return mlp(self.hidden[rows], self.budget_left[rows], finished)


def split_parts(groups: np.ndarray, val_fraction: float, seed: int) -> tuple[np.ndarray, ...]:
    """Masks ``(fit, dev, held_out)`` over the samples; every episode lies in one part.

    Early stopping reads the dev part (taken from the training episodes), so that the held-out
    numbers stay untouched by model selection. With one episode, everything is all three.
    """
    train, held_out = split_by_group(groups, val_fraction, seed)
    if not held_out.any():
        held_out = train.copy()
    fit, dev = train.copy(), train.copy()
    if len(np.unique(groups[train])) > 4:
        inner_fit, inner_dev = split_by_group(groups[train], 0.15, seed + 1)
        fit[train], dev[train] = inner_fit, inner_dev
    return fit, dev, held_out


def checked_samples(hidden, budget_left, labels, groups) -> tuple[np.ndarray, ...]:
    """The four sample arrays as float32 / flat arrays, checked to hold the same samples."""
    hidden = np.asarray(hidden, dtype=np.float32)
    budget_left = np.asarray(budget_left, dtype=np.float32).reshape(-1)
    labels = np.asarray(labels, dtype=np.float32).reshape(-1)
    groups = np.asarray(groups).reshape(-1)
    if not (len(hidden) == len(budget_left) == len(labels) == len(groups)):
        raise DataError("hidden, budget_left, labels and groups must hold the same number of samples")
    if len(labels) == 0:
        raise DataError("no gate training samples (did every rollout end before a partner acted?)")
    return hidden, budget_left, labels, groups


def part_counts(labels: np.ndarray, groups: np.ndarray, fit, dev, held_out) -> dict[str, float]:
    """Sizes and positive rates of the parts (the report's ``counts``)."""
    return {
        "train_samples": int(fit.sum()),
        "dev_samples": int(dev.sum()),
        "val_samples": int(held_out.sum()),
        "train_positive_rate": float(labels[fit].mean()),
        "val_positive_rate": float(labels[held_out].mean()),
        "episodes": int(len(np.unique(groups))),
    }


def fit_epoch(
    mlp: GateMLP,
    opt: torch.optim.Optimizer,
    loss_fn: nn.Module,
    part: GateSamples,
    order: torch.Tensor,
    batch_size: int,
) -> float:
    """One pass over ``part`` in minibatches of ``order``; the mean training loss per sample."""
    mlp.train()
    total, seen = 0.0, 0
    for start in range(0, len(order), batch_size):
        idx = order[start : start + batch_size]
        batch_loss = loss_fn(part.logits(mlp, idx), part.labels[idx])
        opt.zero_grad(set_to_none=True)
        batch_loss.backward()
        opt.step()
        total += float(batch_loss.detach()) * len(idx)
        seen += len(idx)
    return total / max(seen, 1)


# Over 80 lines only for its signature and docstring; the body is ~45 lines.
def train_gate(
    hidden: np.ndarray,
    budget_left: np.ndarray,
    labels: np.ndarray,
    groups: np.ndarray,
    *,
    width: int = 128,
    epochs: int = 30,
    lr: float = 1e-3,
    batch_size: int = 512,
    val_fraction: float = 0.2,
    tau: float = 0.4,
    seed: int = 0,
    device: str | torch.device = "cpu",
    mlp: GateMLP | None = None,
    progress: Any = None,
    loss: str = "balanced",
    finished: np.ndarray | None = None,
) -> tuple[GateMLP, GateReport]:
    """Train a GateMLP with (class-balanced) BCE and measure it on held-out episodes.

    Args:
        hidden: (S, H) hidden states h_i(t).
        budget_left: (S,) b_rem(t).
        labels: (S,) {0, 1} hindsight labels.
        groups: (S,) episode id of each sample (the held-out split keeps episodes whole).
        width: the MLP's hidden width (ignored when ``mlp`` is given).
        epochs, lr, batch_size: optimisation.
        val_fraction: share of episodes held out.
        tau: decision threshold for the held-out metrics.
        seed: seeds the split, the initialisation (a local generator) and the batch order.
        device: where to train.
        mlp: an existing MLP to continue training.
        progress: an optional callable(epoch, train_loss, val_loss) for logging.
        loss: ``"balanced"`` (pos_weight = #neg / #pos) or ``"plain"`` (unweighted BCE).
        finished: (S,) bool, samples of a finished agent (``finished_can_send``): the MLP gets
            its finished input; None (default) keeps the paper's ``[h, b_rem]``.

    Returns:
        ``(mlp, report)``.

    Raises:
        DataError: the arrays disagree in length, or there is no sample.
        ConfigError: an unknown ``loss``.
    """
    hidden, budget_left, labels, groups = checked_samples(hidden, budget_left, labels, groups)
    if finished is not None:
        finished = np.asarray(finished, dtype=bool).reshape(-1)
        if len(finished) != len(labels):
            raise DataError("finished must hold one flag per sample")
    fit, hold, va = split_parts(groups, val_fraction, seed)
    dev = torch.device(device)
    if mlp is None:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            mlp = GateMLP(hidden.shape[1], width, finished_input=finished is not None)
    mlp = mlp.to(dev)
    loss_fn, pos_weight = gate_loss_fn(labels[fit], loss, dev)
    opt = torch.optim.Adam(mlp.parameters(), lr=lr)
    train_part, dev_part, val_part = (
        GateSamples.take(mask, hidden, budget_left, labels, dev, finished) for mask in (fit, hold, va)
    )
    report = GateReport(pos_weight=pos_weight)
    rng = np.random.default_rng([seed, 11])
    best = (-float("inf"), -1, None)
    for epoch in range(epochs):
        order = torch.as_tensor(rng.permutation(len(train_part.labels)), device=dev)
        report.train_loss.append(fit_epoch(mlp, opt, loss_fn, train_part, order, batch_size))
        mlp.eval()
        with torch.no_grad():
            report.val_loss.append(float(loss_fn(val_part.logits(mlp), val_part.labels)))
            dev_logit = dev_part.logits(mlp)
            report.dev_loss.append(float(loss_fn(dev_logit, dev_part.labels)))
            dev_prob = torch.sigmoid(dev_logit).cpu().numpy()
        dev_bacc = classification_metrics(dev_prob, labels[hold], tau)["balanced_accuracy"]
        score = dev_bacc if np.isfinite(dev_bacc) else -report.dev_loss[-1]
        if score > best[0]:
            best = (score, epoch, {k: v.detach().clone() for k, v in mlp.state_dict().items()})
        if progress is not None:
            progress(epoch, report.train_loss[-1], report.val_loss[-1])
    if best[2] is not None:
        mlp.load_state_dict(best[2])
    report.best_epoch = best[1] + 1
    mlp.eval()
    with torch.no_grad():
        p_va = torch.sigmoid(val_part.logits(mlp)).cpu().numpy()
        p_tr = torch.sigmoid(train_part.logits(mlp)).cpu().numpy()
    report.val = classification_metrics(p_va, labels[va], tau)
    report.val["train_balanced_accuracy"] = classification_metrics(p_tr, labels[fit], tau)[
        "balanced_accuracy"
    ]
    report.counts = part_counts(labels, groups, fit, hold, va)
    return mlp, report
