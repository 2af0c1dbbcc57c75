"""Train the hindsight-gating pipeline once, then compare the gating policies on it.

    python examples/compare_gates.py [--run RUN_DIR] [--budget 3] [--smoke]

Every policy shares the same trained backbone and differs only in *when* it spends the
B transmissions; evaluation is closed loop (each agent observes where its own moves lead).
One training seed gives one number per policy: for confidence intervals over seeds use
``coopvln benchmark`` (docs/benchmarking.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from agents.evaluation import evaluate_run
from agents.training import TrainConfig, train
from coopvln_env import load_world

POLICIES = ("none", "random", "entropy", "always", "learned")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--run", default="runs/compare_gates", help="run directory (trained if missing, resumed if partial)"
    )
    p.add_argument("--budget", type=int, default=3)
    p.add_argument("--smoke", action="store_true", help="a tiny run (a test runs this)")
    args = p.parse_args()

    world = load_world()  # the embedded procedural default
    config = TrainConfig.quick(budget=args.budget, threads=1)
    if args.smoke:  # a few updates: the numbers mean nothing, the plumbing is exercised
        config = config.replace(
            phase1_updates=4, phase2_episodes=64, gate_epochs=2, phase3_updates=2, calibration_episodes=32
        )
    run_dir = Path(args.run)
    if not (run_dir / "summary.json").exists():
        train(world, config, run_dir)

    rows = {}
    for policy in POLICIES:
        result = evaluate_run(
            world,
            run_dir,
            policy=policy,
            budget=args.budget,
            split="val_unseen",
            max_episodes=64 if args.smoke else None,
            include_steps=False,
        )
        agent_0 = result["metrics"]["agent_0"]
        rows[policy] = {
            "SR": round(agent_0["SR"], 3),
            "SPL": round(agent_0["SPL"], 3),
            "messages_per_episode": round(result["messages"]["per_episode"]["agent_0"], 2),
        }
        print(
            f"{policy:<8} SR {agent_0['SR']:.3f}  SPL {agent_0['SPL']:.3f}  msg/ep {rows[policy]['messages_per_episode']:.2f}"
        )
    print(json.dumps({"run": str(run_dir), "budget": args.budget, "agent_0": rows}))


if __name__ == "__main__":
    main()
