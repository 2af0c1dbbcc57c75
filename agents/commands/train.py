"""``coopvln train``: the three phases into a run directory, with a variant's recipe."""

from __future__ import annotations

from agents.flags import (
    add_variant_flags,
    add_world_flags,
    budget_arg,
    check_device,
    check_out_dir,
    load_world_from_flags,
    positive_int_arg,
    recipe_of,
    variant_choices,
)
from agents.options import ENV_BACKENDS, GATE_KINDS, GATE_LOSSES, STUDENT_ACTIONS
from coopvln_env.errors import CoopVLNError


def train_config_from_flags(args, base):
    """``base`` (a TrainConfig) with the flags' choices and the variant's recipe applied."""
    from agents.training.recipes import configure

    choices = {
        flag: getattr(args, flag, None) for flag in ("student_action", "threads", "gate_loss", "env_backend")
    }
    return configure(base, recipe_of(args), **choices, **variant_choices(args))


def _check_run_world(args) -> None:
    """On resume, the world flags against the run's ``world.json``, before any world is generated."""
    from agents.training.checkpoint import check_world_flags
    from coopvln_env.worlds import procedural_world_name, world_kind

    kind = world_kind(args.world, args.connectivity, args.r2r)
    name = procedural_world_name(args.world_seed) if kind == "procedural" else kind
    check_world_flags(args.out, name, args.feature_dtype)


def parse_phases(text: str) -> tuple[int, ...]:
    try:
        phases = tuple(int(p) for p in text.split(",") if p.strip())
    except ValueError:
        phases = (0,)
    if not phases or any(p not in (1, 2, 3) for p in phases):
        raise CoopVLNError(f"--phases takes a comma list of 1, 2, 3; got {text!r}")
    return phases


def cmd_train(args) -> int:
    """``train``: the three phases into ``--out``; progress on stderr (bar or one line per unit)."""
    from agents.training import TrainConfig, train

    phases = parse_phases(args.phases)
    check_out_dir(args.out, "--out")
    check_device(args.device)
    _check_run_world(args)
    base = TrainConfig.quick() if args.quick else TrainConfig()
    cfg = train_config_from_flags(args, base).replace(
        budget=args.budget, seed=args.seed, gate_kind=args.gate, device=args.device
    )
    world = load_world_from_flags(args, splits=None)
    run_dir = train(world, cfg, args.out, phases=phases)
    print(f"run directory: {run_dir}")
    return 0


def register(sub) -> None:
    tr = sub.add_parser("train", help="the three-phase hindsight-gating pipeline")
    add_world_flags(tr)
    tr.add_argument("--budget", type=budget_arg, default=3)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--out", default="runs/default", metavar="RUN_DIR")
    tr.add_argument(
        "--phases",
        default="1,2,3",
        help="comma list of phases to run (1 imitation, 2 gate, 3 joint fine-tuning)",
    )
    tr.add_argument(
        "--quick",
        action="store_true",
        help="a small, fast configuration (TrainConfig.quick(); its time: docs/performance.md)",
    )
    tr.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    tr.add_argument(
        "--env-backend",
        choices=ENV_BACKENDS,
        default=None,
        help="the core the rollouts step: numpy, torch (on --device; observations stay there), "
        "or auto (torch on cuda; the default)",
    )
    tr.add_argument(
        "--gate",
        choices=GATE_KINDS,
        default="learned",
        help="the trained gate: hindsight BCE (the paper) or IC3Net-style REINFORCE",
    )
    tr.add_argument(
        "--student-action",
        choices=STUDENT_ACTIONS,
        default=None,
        help="how student-forcing rollouts pick their move",
    )
    tr.add_argument(
        "--threads",
        type=positive_int_arg,
        default=None,
        metavar="N",
        help="torch CPU threads (default 1: safe when several jobs share the cores)",
    )
    tr.add_argument(
        "--gate-loss",
        choices=GATE_LOSSES,
        default=None,
        help="phase-2 gate BCE: class-balanced (default) or the paper's plain BCE (ablation)",
    )
    add_variant_flags(tr)
    tr.set_defaults(func=cmd_train)
