"""Write a new communication gate and benchmark it against the learned and random gates.

    python examples/custom_gate.py [--run RUN_DIR] [--budget 3] [--smoke]

A gate is one class (decide, per agent and step, whether to broadcast) plus one registry
line; after ``register_gate`` the name works everywhere a policy name does:
``evaluate_run``, ``coopvln eval --policy``, and ``coopvln benchmark --policies`` (for a
benchmark, import the module that registers it first, e.g. in a small launcher script).
The env and :class:`~agents.gating.Gate` enforce the budget: a gate can ask, never overspend.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from agents.evaluation import evaluate_run
from agents.gating import Gate, GateInputs, register_gate
from agents.training import TrainConfig, train
from coopvln_env import load_world


class ConfidentEarlyGate(Gate):
    """Send in the first ``early_steps`` steps, and only when the move distribution is peaked.

    The paper's finding is that trained gates fire early and when confident; this hand-made
    rule tests that description directly.
    """

    name = "confident-early"

    def __init__(self, early_steps: int = 3, min_confidence: float = 0.5):
        self.early_steps = early_steps
        self.min_confidence = min_confidence

    def _decide(self, x: GateInputs) -> torch.Tensor:
        confidence = torch.softmax(x.logits, dim=-1).max(dim=-1).values  # logits are masked already
        return ((x.step < self.early_steps) & (confidence >= self.min_confidence)).long()


register_gate("confident-early")(lambda ctx: ConfidentEarlyGate())  # the one registry line


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", default="runs/custom_gate", help="run directory (trained if missing)")
    p.add_argument("--budget", type=int, default=3)
    p.add_argument("--smoke", action="store_true", help="a tiny run (a test runs this)")
    args = p.parse_args()

    world = load_world()
    config = TrainConfig.quick(budget=args.budget, threads=1)
    if args.smoke:
        config = config.replace(
            phase1_updates=4, phase2_episodes=64, gate_epochs=2, phase3_updates=2, calibration_episodes=32
        )
    run_dir = Path(args.run)
    if not (run_dir / "summary.json").exists():
        train(world, config, run_dir)

    rows = {}
    for policy in ("confident-early", "learned", "random", "none"):
        r = evaluate_run(
            world,
            run_dir,
            policy=policy,
            budget=args.budget,
            split="val_unseen",
            max_episodes=64 if args.smoke else None,
            include_steps=False,
        )
        sent = r["messages"]["per_episode"]["team"]
        rows[policy] = {
            "SR_agent_0": round(r["metrics"]["agent_0"]["SR"], 3),
            "messages_per_episode_team": round(sent, 2),
        }
        print(f"{policy:<16} SR(agent_0) {rows[policy]['SR_agent_0']:.3f}  team msg/ep {sent:.2f}")
    print(json.dumps({"run": str(run_dir), "budget": args.budget, "policies": rows}))


if __name__ == "__main__":
    main()
