"""The ``coopvln`` command.

    coopvln data stats   [world flags] [--json]
    coopvln eval         [world flags] --policy NAME [--run RUN_DIR] [--split S] [--budget B] [--json]
                         (NAME without --run: stop | random-walk; with --run: a gate, or all)
    coopvln train        [world flags] [--budget B] [--seed S] [--out RUN_DIR] [--phases 1,2,3] [--quick]
                         [--threads N] [--gate learned|reinforce] [--gate-loss balanced|plain]
                         [--device cpu|cuda] [--env-backend auto|numpy|torch]
    coopvln benchmark    [world flags] --policies P,.. --budgets B,.. --seeds S-S --splits S,.. --out DIR
                         [--workers N | --ray [ADDRESS]] [--threads N] [--protocol closed-loop|open-loop]
    coopvln reproduce    [world flags] [--quick] [--out DIR] [--seeds S-S] [--workers N | --ray [ADDRESS]]
    coopvln score        [world flags] --submission FILE [--split S] [--agent agent_k]
    coopvln bench env    [--json] [--quick] [--connectivity DIR --r2r DIR] [--device D [--batch E] [--device-only]]

World flags, taken by ``data stats``, ``eval``, ``train``, ``score``, ``benchmark`` and ``reproduce``
(``data stats`` without the feature flags): ``--world procedural|r2r``, ``--world-seed N``, ``--connectivity DIR``, ``--r2r DIR``,
``--features geometric|FILE``, ``--feature-dtype``; ``coopvln_env.worlds.world_kind`` checks them.
``bench env`` takes only ``--connectivity``/``--r2r`` (default: under ``$COOPVLN_DATA``).
torch is imported only by the commands that need a model (``train``, ``eval --run``, ``benchmark``,
``reproduce``).

Errors of ``coopvln_env.errors.CoopVLNError`` (bad input) print one line and exit 2, as argparse
usage errors do; anything else is a bug and shows its traceback (exit 1).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from coopvln_env.errors import CoopVLNError

"""Policies ``eval`` runs without ``--run``: never move, or the uniform random walk."""


def _add_world_flags(p: argparse.ArgumentParser, features: bool = True) -> None:
    g = p.add_argument_group("world")
    g.add_argument(
        "--world",
        choices=("procedural", "r2r"),
        default=None,
        help="embedded procedural houses (default) or real R2R data",
    )
    g.add_argument("--world-seed", type=int, default=0, help="seed of the procedural world (default 0)")
    g.add_argument(
        "--connectivity",
        default=None,
        metavar="DIR",
        help="directory of {scan}_connectivity.json (real data)",
    )
    g.add_argument("--r2r", default=None, metavar="DIR", help="directory of R2R_{split}.json (real data)")
    if features:
        g.add_argument(
            "--features",
            default=None,
            metavar="geometric|FILE",
            help="per-view features: 'geometric' or a .tsv/.h5/.npz file",
        )
        g.add_argument("--feature-dtype", choices=("float32", "float16"), default="float32")


def _load_world(args, splits=None):
    """The world named by the world flags (``load_world`` checks them)."""
    from coopvln_env.worlds import load_world

    return load_world(
        args.world,
        world_seed=args.world_seed,
        connectivity_dir=args.connectivity,
        r2r_dir=args.r2r,
        features=getattr(args, "features", None),
        feature_dtype=getattr(args, "feature_dtype", "float32"),
        splits=splits,
    )


def _budget(value: str) -> int | None:
    if value.lower() in ("none", "inf", "unlimited"):
        return None
    b = int(value)
    if b < 0:
        raise argparse.ArgumentTypeError("budget must be >= 0 or 'none'")
    return b


def _threads(value: str) -> int:
    n = int(value)
    if n < 1:
        raise argparse.ArgumentTypeError("threads must be >= 1")
    return n


def _positive_int(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError("must be >= 1")
    return n


def _check_out_dir(path: str | None, flag: str) -> None:
    """An output directory flag must name a directory or nothing yet (checked before any work)."""
    if path is None or not os.path.lexists(path):
        return
    try:
        is_dir = Path(path).stat() and Path(path).is_dir()
    except OSError as exc:  # a symlink loop, a dangling link
        raise CoopVLNError(f"{flag} {path}: {exc.strerror or exc}") from None
    if not is_dir:
        raise CoopVLNError(f"{flag} {path} is an existing file, not a directory")


def _check_in_dir(path: str | None, flag: str) -> None:
    """An input directory flag given explicitly must be a directory (not silently skipped)."""
    if path is not None and not Path(path).is_dir():
        raise CoopVLNError(f"{flag} {path} is not a directory")


def _check_device(name: str) -> None:
    """A torch device that exists here: ``cuda`` without CUDA is a one-line error, not an assert."""
    import torch

    try:
        device = torch.device(name)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise CoopVLNError(f"--device {name!r} is not a torch device ({exc})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise CoopVLNError(f"--device {name}: CUDA is not available on this machine; use --device cpu")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise CoopVLNError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    if device.type not in ("cpu", "cuda"):
        raise CoopVLNError(f"--device {name}: only cpu and cuda devices are supported")


def _check_run_world(args) -> None:
    """On resume, the world flags against the run's ``world.json``, before any world is generated."""
    from agents.training.checkpoint import check_world_flags
    from coopvln_env.worlds import procedural_world_name, world_kind

    kind = world_kind(args.world, args.connectivity, args.r2r)
    name = procedural_world_name(args.world_seed) if kind == "procedural" else kind
    check_world_flags(args.out, name, args.feature_dtype)


def _emit(obj, as_json: bool, text: str) -> None:
    print(json.dumps(obj) if as_json else text)


# ------------------------------------------------------------------ data stats
def cmd_data_stats(args) -> int:
    from coopvln_env.stats import format_stats, world_stats
    from coopvln_env.worlds import world_kind

    # Statistics read whichever of the real directories is given, hence need_both=False.
    if world_kind(args.world, args.connectivity, args.r2r, need_both=False) == "r2r":
        stats = world_stats(args.connectivity, args.r2r, name="r2r")
    else:
        from coopvln_env.procedural import ProceduralConfig, ensure_procedural_world

        root = ensure_procedural_world(ProceduralConfig(seed=args.world_seed))
        stats = world_stats(root / "connectivity", root / "r2r", name=f"procedural(seed={args.world_seed})")
    _emit(stats, args.json, format_stats(stats))
    return 0


# ------------------------------------------------------------------------ eval
def _format_eval(result: dict) -> str:
    control = result.get("message_control")
    lines = [
        f"split {result['split']}  episodes {result['episodes']}  budget {result['budget']}"
        + (f"  messages {control}" if control else "")
    ]
    keys = ("TL", "NE", "SR", "OSR", "SPL", "nDTW", "SDTW", "CLS")
    lines.append(f"{'agent':<9}" + "".join(f"{k:>8}" for k in keys) + f"{'msg/ep':>8}")
    for agent, m in result["metrics"].items():
        row = "".join(f"{m[k]:>8.3f}" for k in keys)
        lines.append(f"{agent:<9}{row}{result['messages']['per_episode'][agent]:>8.2f}")
    if "gate" in result:
        lines.append("gate: " + json.dumps(result["gate"])[:400])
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
    from coopvln_env.closed_loop import MODEL_FREE_POLICIES

    if args.policy not in MODEL_FREE_POLICIES:
        raise CoopVLNError(
            f"--policy {args.policy} needs a trained model: pass --run RUN_DIR (model-free policies: {tuple(MODEL_FREE_POLICIES)})"
        )
    from coopvln_env.closed_loop import RandomWalkPolicy, StopPolicy, evaluate_policy, write_trajectories

    _check_out_dir(args.out, "--out")
    world = _load_world(args, splits=None)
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
    _emit(out, args.json, _format_eval(out))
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
    _check_out_dir(args.out, "--out")
    _check_device(args.device)
    world = _load_world(args, splits=None)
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
            threads=args.threads if args.threads is not None else default_threads(),
            message_control=args.message_control,
        )
    if args.policy != "all":
        out = results[args.policy]
        _emit(out, args.json, _format_eval(out))
        return 0
    _emit(
        {"split": args.split, "budget": args.budget, "policies": results},
        args.json,
        _format_policy_table(results),
    )
    return 0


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


# ----------------------------------------------------------------------- train
def cmd_train(args) -> int:
    """``train``: the three phases into ``--out``; progress on stderr (bar or one line per unit)."""
    import dataclasses

    from agents.training import TrainConfig, train

    try:
        phases = tuple(int(p) for p in args.phases.split(",") if p.strip())
    except ValueError:
        phases = (0,)
    if not phases or any(p not in (1, 2, 3) for p in phases):
        raise CoopVLNError(f"--phases takes a comma list of 1, 2, 3; got {args.phases!r}")
    _check_out_dir(args.out, "--out")
    _check_device(args.device)
    _check_run_world(args)
    world = _load_world(args, splits=None)
    cfg = TrainConfig.quick() if args.quick else TrainConfig()
    changes = {"budget": args.budget, "seed": args.seed, "gate_kind": args.gate, "device": args.device}
    for flag in ("student_action", "threads", "gate_loss", "env_backend"):  # phase1_mode: variant_changes
        if getattr(args, flag) is not None:
            changes[flag] = getattr(args, flag)
    changes.update(variant_changes(args, cfg))
    cfg = dataclasses.replace(cfg, **changes)
    run_dir = train(world, cfg, args.out, phases=phases)
    print(f"run directory: {run_dir}")
    return 0


# ----------------------------------------------------------------------- score
def cmd_score(args) -> int:
    from coopvln_env.closed_loop import agent_episodes
    from coopvln_env.metrics import score_submission

    world = _load_world(args, splits=[args.split])
    from coopvln_env.agent_ids import agent_index

    k = agent_index(args.agent)
    if not 0 <= k < args.num_agents:
        raise CoopVLNError(f"--agent must be one of agent_0..agent_{args.num_agents - 1}, got {args.agent!r}")
    scores = score_submission(
        args.submission, agent_episodes(world, args.split, k, args.num_agents), world.graphs
    )
    _emit(scores, args.json, "  ".join(f"{key} {v:.3f}" for key, v in scores.items()))
    return 0


# ----------------------------------------------------------------------- data
def cmd_data_convert_features(args) -> int:
    """``data convert-features``: any feature file to the memory-mapped ``.npy`` format."""
    from coopvln_env.features import convert_features
    from coopvln_env.features.npy import keys_path

    table = convert_features(args.src, args.out, dtype=args.dtype)
    out = {
        "out": str(args.out),
        "keys": str(keys_path(args.out)),
        "rows": len(table),
        "dim": table.dim,
        "dtype": table.dtype.name,
        "bytes": table.nbytes,
    }
    _emit(
        out,
        args.json,
        f"wrote {out['out']} ({out['rows']} viewpoints x 36 x {out['dim']} {out['dtype']}, "
        f"{out['bytes'] / 2**20:,.1f} MiB) and {out['keys']}",
    )
    return 0


def default_threads(workers: int = 1) -> int:
    """Torch threads per worker that fit the cores: cores // workers, at least 1."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def quiet_omp_wait() -> None:
    """Make OpenMP threads sleep, not spin, while they wait (unless the user chose a policy).

    libgomp's default spin-wait made ``train --quick`` with 2 threads on a busy 2-core host take
    20 minutes instead of 1; it must be set before torch (and its OpenMP runtime) starts.
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


# ----------------------------------------------------------------------- bench
def cmd_bench_env(args) -> int:
    from coopvln_env.bench.env_bench import format_rows, run_env_bench

    _check_in_dir(args.connectivity, "--connectivity")
    _check_in_dir(args.r2r, "--r2r")
    if args.device is not None:
        _check_device(args.device)
    elif args.device_only or args.batch is not None:
        raise CoopVLNError("--device-only and --batch are options of the device-core rows: add --device")
    rows = run_env_bench(
        quick=args.quick,
        connectivity_dir=args.connectivity,
        r2r_dir=args.r2r,
        real_widths=args.real_widths,
        memory=args.memory,
        device=args.device,
        device_batch=args.batch,
        device_only=args.device_only,
    )
    _emit(rows, args.json, format_rows(rows))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="coopvln", description="Bandwidth-constrained cooperative VLN")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress (INFO) to stderr")
    sub = p.add_subparsers(dest="command", required=True)

    data = sub.add_parser("data", help="inspect worlds").add_subparsers(dest="data_command", required=True)
    st = data.add_parser("stats", help="graph and split statistics of a world")
    _add_world_flags(st, features=False)
    st.add_argument("--json", action="store_true", help="print one JSON object")
    st.set_defaults(func=cmd_data_stats)
    cf = data.add_parser(
        "convert-features", help="write a feature file as a memory-mapped .npy (+ .keys.txt) for fast loads"
    )
    cf.add_argument("src", metavar="SRC", help="a .tsv (EnvDrop), .h5/.hdf5 (HAMT/DUET) or .npz feature file")
    cf.add_argument(
        "--out", required=True, metavar="FEATS.npy", help="the .npy to write (its key index beside it)"
    )
    cf.add_argument("--dtype", choices=("float32", "float16"), default="float32", help="storage dtype")
    cf.add_argument("--json", action="store_true", help="print one JSON object")
    cf.set_defaults(func=cmd_data_convert_features)

    _add_eval_parser(sub)

    tr = sub.add_parser("train", help="the three-phase hindsight-gating pipeline")
    _add_world_flags(tr)
    tr.add_argument("--budget", type=_budget, default=3)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--out", default="runs/default", metavar="RUN_DIR")
    tr.add_argument(
        "--phases",
        default="1,2,3",
        help="comma list of phases to run (1 imitation, 2 gate, 3 joint fine-tuning)",
    )
    tr.add_argument(
        "--quick", action="store_true", help="a small, fast configuration (about 30 s on 2 CPU cores)"
    )
    tr.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    tr.add_argument(
        "--env-backend",
        choices=("auto", "numpy", "torch"),
        default=None,
        help="the core the rollouts step: numpy, torch (on --device; observations stay there), "
        "or auto (torch on cuda; the default)",
    )
    tr.add_argument(
        "--gate",
        choices=("learned", "reinforce"),
        default="learned",
        help="the trained gate: hindsight BCE (the paper) or IC3Net-style REINFORCE",
    )
    tr.add_argument(
        "--phase1-mode",
        choices=("teacher", "student", "mixed"),
        default=None,
        help="phase-1 imitation: teacher forcing (default), student forcing with the oracle's teacher action, or both alternating",
    )
    tr.add_argument(
        "--student-action",
        choices=("argmax", "sample"),
        default=None,
        help="how student-forcing rollouts pick their move",
    )
    tr.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="N",
        help="torch CPU threads (default 1: safe when several jobs share the cores)",
    )
    tr.add_argument(
        "--gate-loss",
        choices=("balanced", "plain"),
        default=None,
        help="phase-2 gate BCE: class-balanced (default) or the paper's plain BCE (ablation)",
    )
    _add_variant_flags(tr)
    tr.set_defaults(func=cmd_train)

    _add_score_parser(sub)
    _add_bench_parser(sub)
    from agents.benchmark.commands import register as register_benchmark

    register_benchmark(sub)
    return p


VARIANT_FLAGS = (
    "instruction_access",
    "finished_can_send",
    "partner_heading",
    "phase1_messages",
    "label_rule",
    "message_grad",
)
"""TrainConfig fields of the communication variants (docs/variants.md) that ``train`` sets."""


def variant_changes(args, cfg) -> dict:
    """TrainConfig changes the variant flags ask for (``train`` and ``benchmark``).

    ``leader`` and ``split`` (:data:`agents.training.config.GUIDED_ACCESS`) apply the guided recipe
    (:data:`agents.training.config.GUIDED_RECIPE`) to every setting its flag leaves unset: a
    guided agent must learn to read messages in phase 1, and its first moves must need guidance.
    """
    from agents.training.config import (
        GUIDED_ACCESS,
        GUIDED_MESSAGE_MEMORY,
        GUIDED_MESSAGE_TOKENS,
        GUIDED_MIN_PHASE1_UPDATES,
        GUIDED_RECIPE,
    )

    changes = {f: getattr(args, f) for f in VARIANT_FLAGS if getattr(args, f) is not None}
    for flag in ("phase1_mode", "phase1_updates"):
        if getattr(args, flag, None) is not None:
            changes[flag] = getattr(args, flag)
    guided = changes.get("instruction_access", "all") in GUIDED_ACCESS
    if guided:
        for name, value in GUIDED_RECIPE.items():
            if getattr(args, name, None) is None:
                changes[name] = value
        if args.phase1_updates is None:
            changes["phase1_updates"] = max(cfg.phase1_updates, GUIDED_MIN_PHASE1_UPDATES)
    model = cfg.model
    if args.message_head:
        model = model.replace(message_head=True)
    tokens = args.message_tokens
    if tokens is None and guided and not args.message_head:
        tokens = GUIDED_MESSAGE_TOKENS
    if tokens:
        model = model.replace(message_tokens=tokens, msg_dim=tokens * model.text_dim)
    memory = getattr(args, "message_memory", None)
    if memory is None and guided and model.message_tokens:
        memory = GUIDED_MESSAGE_MEMORY[changes["instruction_access"]]
    if memory is not None:
        model = model.replace(message_memory=memory)  # BackboneConfig refuses it without tokens
    if model != cfg.model:
        changes["model"] = model
    return changes


def _add_variant_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("variants (docs/variants.md)")
    g.add_argument(
        "--instruction-access",
        choices=("all", "leader", "split", "none"),
        default=None,
        help="who observes the instruction: all (the paper), leader (agent_0 only), split, or none "
        "(the instruction-free control)",
    )
    g.add_argument(
        "--finished-can-send",
        action="store_const",
        const=True,
        default=None,
        help="a stopped agent may keep transmitting within its budget",
    )
    g.add_argument(
        "--partner-heading",
        choices=("arrival", "uniform"),
        default=None,
        help="agents k >= 1 start facing along the path (arrival) or a fixed uniform heading",
    )
    g.add_argument(
        "--phase1-messages",
        choices=("off", "always", "random"),
        default=None,
        help="messages in phase 1 (default off; always when --instruction-access is not all)",
    )
    g.add_argument(
        "--label-rule",
        choices=("paper", "sender"),
        default=None,
        help="phase-2 hindsight label: the paper's (wrong receiver) or the sender-side rule",
    )
    g.add_argument(
        "--message-grad",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="messages carry gradient from the receiver's loss to the sender in training "
        "(on in the guided recipe; --no-message-grad turns it off)",
    )
    g.add_argument(
        "--message-head",
        action="store_const",
        const=True,
        default=None,
        help="broadcast a learned message (pooled instruction and context) instead of the context",
    )
    g.add_argument(
        "--message-tokens",
        type=int,
        default=None,
        metavar="K",
        help="broadcast K instruction-space tokens that receivers attend over beside their own "
        "instruction (message width K * text_dim)",
    )
    g.add_argument(
        "--message-memory",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="with message tokens: a receiver keeps the last tokens it heard until newer ones arrive "
        "(on in the split recipe; --no-message-memory turns it off)",
    )
    g.add_argument(
        "--phase1-updates",
        type=int,
        default=None,
        metavar="N",
        help="imitation updates of phase 1 (the variants' table in docs/variants.md uses 400 on --quick)",
    )


def _add_eval_parser(sub) -> None:
    ev = sub.add_parser("eval", help="closed-loop evaluation of a policy")
    _add_world_flags(ev)
    ev.add_argument(
        "--policy",
        default="stop",
        help="without --run: stop | random-walk (never move / uniform random walk); with --run a gate: "
        "learned | random | entropy | always | none | late | reinforce, or 'all' for a table of every gate",
    )
    ev.add_argument(
        "--run",
        default=None,
        metavar="RUN_DIR",
        help="a training run directory (for the model-based policies)",
    )
    ev.add_argument("--split", default="val_unseen")
    ev.add_argument(
        "--budget", type=_budget, default=3, help="transmissions per agent per episode; 'none' for unlimited"
    )
    ev.add_argument(
        "--num-agents", type=int, default=None, help="agents per episode (default 2; with --run: the run's)"
    )
    ev.add_argument("--num-envs", type=int, default=64, help="episodes stepped together")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument(
        "--out", default=None, metavar="DIR", help="write per-agent trajectories in the R2R submission format"
    )
    ev.add_argument("--device", default="cpu", help="torch device for --run models, e.g. cpu or cuda")
    ev.add_argument(
        "--message-control",
        choices=("shuffled", "noise"),
        default=None,
        help="with --run: replace every sent message by one from an unrelated episode (shuffled) or by "
        "noise of the messages' scale, the control beside an effect of messages (docs/benchmarking.md)",
    )
    ev.add_argument(
        "--threads",
        type=_threads,
        default=None,
        metavar="N",
        help="torch CPU threads for --run models (default: the cores)",
    )
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    ev.set_defaults(func=cmd_eval)


def _add_score_parser(sub) -> None:
    sc = sub.add_parser("score", help="score an R2R submission file offline")
    _add_world_flags(sc)
    sc.add_argument("--submission", required=True, metavar="FILE")
    sc.add_argument("--split", default="val_unseen")
    sc.add_argument("--agent", default="agent_0", help="whose sub-path to score against")
    sc.add_argument("--num-agents", type=int, default=2)
    sc.add_argument("--json", action="store_true")
    sc.set_defaults(func=cmd_score)


def _add_bench_parser(sub) -> None:
    bench = sub.add_parser("bench", help="benchmarks").add_subparsers(dest="bench_command", required=True)
    be = bench.add_parser("env", help="environment throughput against a naive reference and memcpy")
    be.add_argument("--json", action="store_true", help="print a JSON list of rows")
    be.add_argument("--quick", action="store_true", help="fewer steps per row (smoke test)")
    be.add_argument(
        "--real-widths",
        action="store_true",
        help="add rows at D = 512, 768, 2048 (synthetic tables on the real graph; ~4 GB of RAM)",
    )
    be.add_argument(
        "--memory",
        action="store_true",
        help="add peak-RSS rows: a world, its cores, a training process (subprocesses; minutes)",
    )
    be.add_argument(
        "--device",
        default=None,
        help="add the device-resident torch core on this device (cpu, cuda), beside the numpy core",
    )
    be.add_argument(
        "--batch",
        type=_positive_int,
        default=None,
        metavar="E",
        help="envs of the device-core rows (default: 65536 on cuda, 1024 on cpu)",
    )
    be.add_argument("--device-only", action="store_true", help="only the device-core rows")
    be.add_argument(
        "--connectivity",
        default=None,
        metavar="DIR",
        help="real graphs (default: $COOPVLN_DATA/matterport/connectivity when set)",
    )
    be.add_argument(
        "--r2r", default=None, metavar="DIR", help="real R2R splits (default: $COOPVLN_DATA/r2r when set)"
    )
    be.set_defaults(func=cmd_bench_env)


def main(argv: list[str] | None = None) -> int:
    quiet_omp_wait()  # before any command imports torch
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(args.func(args) or 0)
    except CoopVLNError as e:
        # Raised on purpose (bad input, a run directory that does not fit); -v shows the traceback.
        # Anything else is a bug: its traceback and exit 1 are what a report needs.
        if args.verbose:
            logging.exception("coopvln failed")
        print(f"coopvln: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        # Training stops on SIGTERM/SIGINT after saving, and says where (TrainingInterrupted).
        print(f"coopvln: interrupted: {e}" if str(e) else "coopvln: interrupted", file=sys.stderr)
        return 128 + getattr(e, "signum", 2)


if __name__ == "__main__":
    sys.exit(main())
