"""``coopvln eval``: a model-free baseline, or a trained run with one gate (or every gate)."""

from __future__ import annotations

import json
from pathlib import Path

from agents.flags import (
    add_world_flags,
    budget_arg,
    check_device,
    check_out_dir,
    emit,
    load_world_from_flags,
    positive_int_arg,
)
from agents.options import MESSAGE_CONTROLS, PROTOCOLS
from coopvln_env.errors import CoopVLNError


def _format_eval(result: dict) -> str:
    from coopvln_env.metrics import METRIC_KEYS

    control = result.get("message_control")
    lines = [
        f"split {result['split']}  episodes {result['episodes']}  budget {result['budget']}"
        + (f"  messages {control}" if control else "")
    ]
    keys = [k for k in METRIC_KEYS if k in next(iter(result["metrics"].values()))] or list(
        next(iter(result["metrics"].values()))
    )
    lines.append(f"{'agent':<9}" + "".join(f"{k:>8}" for k in keys) + f"{'msg/ep':>8}")
    for agent, m in result["metrics"].items():
        row = "".join(f"{m[k]:>8.3f}" for k in keys)
        lines.append(f"{agent:<9}{row}{result['messages']['per_episode'][agent]:>8.2f}")
    if "gate" in result:
        lines.append("gate: " + json.dumps(result["gate"])[:400])
    return "\n".join(lines)


def _num(x) -> str:
    return f"{x:.3f}" if isinstance(x, (int, float)) and x == x else "-"


def _format_policy_table(results: dict) -> str:
    """One row per gating policy: agent_0's navigation metrics and the gate's firing pattern."""
    first = next(iter(results.values()))
    lines = [
        f"split {first['split']}  episodes {first['episodes']}  budget {first['budget']}  (metrics of agent_0)"
    ]
    lines.append(
        f"{'policy':<10}{'SR':>7}{'SPL':>7}{'nDTW':>7}{'NE':>7}{'msg/ep':>8}{'sent@0-2':>9}{'conf send/silent':>18}"
    )
    for name, r in results.items():
        m, g = r["metrics"]["agent_0"], r.get("gate", {})
        early = g.get("share_steps_0_2")
        conf = (g.get("confidence_send"), g.get("confidence_no_send"))
        lines.append(
            f"{name:<10}{m['SR']:>7.3f}{m['SPL']:>7.3f}{m['nDTW']:>7.3f}{m['NE']:>7.2f}"
            f"{r['messages']['per_episode']['agent_0']:>8.2f}{_num(early):>9}{_num(conf[0]) + ' / ' + _num(conf[1]):>18}"
        )
    return "\n".join(lines)


def cmd_eval(args) -> int:
    if args.run is None:
        return _eval_model_free(args)
    return _eval_run(args)


def _eval_model_free(args) -> int:
    """``eval`` without ``--run``: a policy that needs no model, on every episode of the split."""
    if args.message_control is not None:
        raise CoopVLNError("--message-control needs a trained run's messages: pass --run RUN_DIR")
    if args.policy == "random":
        raise CoopVLNError(
            "--policy random is the trained run's random gate (sends at the learned gate's rate): "
            "pass --run RUN_DIR, or use --policy random-walk for the model-free random walk"
        )
    from coopvln_env.closed_loop import (
        MODEL_FREE_POLICIES,
        RandomWalkPolicy,
        StopPolicy,
        evaluate_policy,
        write_trajectories,
    )

    if args.policy not in MODEL_FREE_POLICIES:
        raise CoopVLNError(
            f"--policy {args.policy} needs a trained model: pass --run RUN_DIR (model-free policies: {tuple(MODEL_FREE_POLICIES)})"
        )
    check_out_dir(args.out, "--out")
    world = load_world_from_flags(args, splits=None)
    policy = StopPolicy() if args.policy == "stop" else RandomWalkPolicy(args.seed)
    res = evaluate_policy(
        world,
        policy,
        split=args.split,
        budget=args.budget,
        num_envs=args.num_envs,
        seed=args.seed,
        num_agents=2 if args.num_agents is None else args.num_agents,
    )
    if args.out:
        write_trajectories(res, world, args.out)
    out = {**res.to_json(), "policy": args.policy}
    emit(out, args.json, _format_eval(out))
    return 0


def _eval_run(args) -> int:
    """``eval --run``: a trained run with one gating policy, or every gate as a table."""
    from agents.evaluation import evaluate_run, policy_names
    from agents.gating import gate_names
    from agents.training import TrainConfig

    if args.policy != "all" and args.policy not in policy_names():
        raise CoopVLNError(f"unknown policy {args.policy!r}; choose one of {list(policy_names())} or 'all'")
    run_config = TrainConfig.load(Path(args.run) / "config.json")  # a named error before any world work
    if args.num_agents is not None and args.num_agents != run_config.num_agents:
        raise CoopVLNError(
            f"--num-agents {args.num_agents}: run {args.run} was trained with {run_config.num_agents} agents"
        )
    check_out_dir(args.out, "--out")
    check_device(args.device)
    world = load_world_from_flags(args, splits=None)
    if args.policy == "all":
        # Every heuristic gate, plus the trained gate this run has (hindsight MLP or REINFORCE head).
        trained = run_config.gate_kind
        names = [g for g in gate_names() if g not in ("learned", "reinforce") or g == trained]
    else:
        names = [args.policy]
    results = {}
    for name in names:
        out_dir = (
            None if args.out is None else (Path(args.out) / name if args.policy == "all" else Path(args.out))
        )
        results[name] = evaluate_run(
            world,
            args.run,
            policy=name,
            budget=args.budget,
            split=args.split,
            num_envs=args.num_envs,
            seed=args.seed,
            out_dir=out_dir,
            device=args.device,
            threads=args.threads,
            message_control=args.message_control,
            protocol=args.protocol,
        )
    if args.policy != "all":
        out = results[args.policy]
        emit(out, args.json, _format_eval(out))
        return 0
    emit(
        {"split": args.split, "budget": args.budget, "policies": results},
        args.json,
        _format_policy_table(results),
    )
    return 0


def register(sub) -> None:
    ev = sub.add_parser("eval", help="closed-loop evaluation of a policy")
    add_world_flags(ev)
    ev.add_argument(
        "--policy",
        default="stop",
        help="without --run: stop | random-walk (never move / uniform random walk); with --run a gate: "
        "learned | random | random@team | guide-only | entropy | always | none | late | reinforce, or 'all' "
        "for a table of every gate",
    )
    ev.add_argument(
        "--run",
        default=None,
        metavar="RUN_DIR",
        help="a training run directory (for the model-based policies)",
    )
    ev.add_argument("--split", default="val_unseen")
    ev.add_argument(
        "--budget",
        type=budget_arg,
        default=3,
        help="transmissions per agent per episode; 'none' for unlimited",
    )
    ev.add_argument(
        "--num-agents", type=int, default=None, help="agents per episode (default 2; with --run: the run's)"
    )
    ev.add_argument("--num-envs", type=positive_int_arg, default=64, help="episodes stepped together")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument(
        "--out", default=None, metavar="DIR", help="write per-agent trajectories in the R2R submission format"
    )
    ev.add_argument("--device", default="cpu", help="torch device for --run models, e.g. cpu or cuda")
    ev.add_argument(
        "--protocol",
        choices=PROTOCOLS,
        default="closed-loop",
        help="with --run: closed loop (each agent observes what its moves lead to; the default) or "
        "the paper's open-loop replay along the reference path",
    )
    ev.add_argument(
        "--message-control",
        choices=MESSAGE_CONTROLS,
        default=None,
        help="with --run: replace every sent message by one from an unrelated episode (shuffled) or by "
        "noise of the messages' scale, the control beside an effect of messages (docs/benchmarking.md)",
    )
    ev.add_argument(
        "--threads",
        type=positive_int_arg,
        default=None,
        metavar="N",
        help="torch CPU threads for --run models (default: the run's, 1, so that the numbers equal the benchmark's)",
    )
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    ev.set_defaults(func=cmd_eval)
