"""Supervised training of the hindsight gate on (h_i(t), b_rem(t), y_i(t)) tuples.

Class-balanced BCE: positives are rare (an agent wrong while its partner is right), so an
unweighted loss is minimised by never sending; ``pos_weight = #neg / #pos`` gives both classes
the same total weight. The held-out set is split by *episode* (all steps of one episode on
the same side), since steps of one episode share most of their hidden state.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from agents.gating.learned import GateMLP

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
        pos_weight: the BCE positive weight used.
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
) -> tuple[GateMLP, GateReport]:
    """Train a GateMLP with class-balanced BCE and measure it on held-out episodes.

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

    Returns:
        ``(mlp, report)``.
    """
    hidden = np.asarray(hidden, dtype=np.float32)
    budget_left = np.asarray(budget_left, dtype=np.float32).reshape(-1)
    labels = np.asarray(labels, dtype=np.float32).reshape(-1)
    groups = np.asarray(groups).reshape(-1)
    if not (len(hidden) == len(budget_left) == len(labels) == len(groups)):
        raise ValueError("hidden, budget_left, labels and groups must hold the same number of samples")
    if len(labels) == 0:
        raise ValueError("no gate training samples (did every rollout end before a partner acted?)")
    tr, va = split_by_group(groups, val_fraction, seed)
    if not va.any():
        va = tr.copy()
    # Early stopping reads a dev part of the training episodes, so that the held-out numbers
    # reported below stay untouched by model selection.
    fit, hold = tr.copy(), tr.copy()
    if len(np.unique(groups[tr])) > 4:
        inner_fit, inner_dev = split_by_group(groups[tr], 0.15, seed + 1)
        fit[tr], hold[tr] = inner_fit, inner_dev
    dev = torch.device(device)
    if mlp is None:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            mlp = GateMLP(hidden.shape[1], width)
    mlp = mlp.to(dev)
    n_pos = float(labels[fit].sum())
    n_neg = float(fit.sum()) - n_pos
    pos_weight = n_neg / n_pos if n_pos > 0 else 1.0
    loss_fn = nn.BCEWithLogitsLoss(pos_weight=torch.tensor(pos_weight, device=dev))
    opt = torch.optim.Adam(mlp.parameters(), lr=lr)
    x_tr = torch.as_tensor(hidden[fit], device=dev)
    b_tr = torch.as_tensor(budget_left[fit], device=dev)
    y_tr = torch.as_tensor(labels[fit], device=dev)
    x_dv = torch.as_tensor(hidden[hold], device=dev)
    b_dv = torch.as_tensor(budget_left[hold], device=dev)
    y_dv = torch.as_tensor(labels[hold], device=dev)
    x_va = torch.as_tensor(hidden[va], device=dev)
    b_va = torch.as_tensor(budget_left[va], device=dev)
    y_va = torch.as_tensor(labels[va], device=dev)
    report = GateReport(pos_weight=pos_weight)
    rng = np.random.default_rng([seed, 11])
    best = (-float("inf"), -1, None)
    for epoch in range(epochs):
        mlp.train()
        order = torch.as_tensor(rng.permutation(len(y_tr)), device=dev)
        total, seen = 0.0, 0
        for start in range(0, len(order), batch_size):
            idx = order[start : start + batch_size]
            loss = loss_fn(mlp(x_tr[idx], b_tr[idx]), y_tr[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            seen += len(idx)
        mlp.eval()
        with torch.no_grad():
            val_loss = float(loss_fn(mlp(x_va, b_va), y_va))
            dev_logit = mlp(x_dv, b_dv)
            dev_loss = float(loss_fn(dev_logit, y_dv))
            dev_bacc = classification_metrics(torch.sigmoid(dev_logit).cpu().numpy(), labels[hold], tau)[
                "balanced_accuracy"
            ]
        score = dev_bacc if np.isfinite(dev_bacc) else -dev_loss
        if score > best[0]:
            best = (score, epoch, {k: v.detach().clone() for k, v in mlp.state_dict().items()})
        report.train_loss.append(total / max(seen, 1))
        report.val_loss.append(val_loss)
        report.dev_loss.append(dev_loss)
        if progress is not None:
            progress(epoch, report.train_loss[-1], val_loss)
    if best[2] is not None:
        mlp.load_state_dict(best[2])
    report.best_epoch = best[1] + 1
    mlp.eval()
    with torch.no_grad():
        p_va = torch.sigmoid(mlp(x_va, b_va)).cpu().numpy()
        p_tr = torch.sigmoid(mlp(x_tr, b_tr)).cpu().numpy()
    report.val = classification_metrics(p_va, labels[va], tau)
    report.val["train_balanced_accuracy"] = classification_metrics(p_tr, labels[fit], tau)[
        "balanced_accuracy"
    ]
    report.counts = {
        "train_samples": int(fit.sum()),
        "dev_samples": int(hold.sum()),
        "val_samples": int(va.sum()),
        "train_positive_rate": float(labels[fit].mean()),
        "val_positive_rate": float(labels[va].mean()),
        "episodes": int(len(np.unique(groups))),
    }
    return mlp, report
