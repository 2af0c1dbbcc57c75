"""``coopvln data stats``, ``coopvln data convert-features`` and ``coopvln score``: no model needed."""

from __future__ import annotations

from agents.flags import add_world_flags, emit, load_world_from_flags
from coopvln_env.errors import CoopVLNError
from coopvln_env.options import FEATURE_DTYPES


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
    emit(stats, args.json, format_stats(stats))
    return 0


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
    emit(
        out,
        args.json,
        f"wrote {out['out']} ({out['rows']} viewpoints x 36 x {out['dim']} {out['dtype']}, "
        f"{out['bytes'] / 2**20:,.1f} MiB) and {out['keys']}",
    )
    return 0


def cmd_score(args) -> int:
    from coopvln_env.agent_ids import agent_index
    from coopvln_env.closed_loop import agent_episodes
    from coopvln_env.metrics import score_submission

    world = load_world_from_flags(args, splits=[args.split])
    k = agent_index(args.agent)
    if not 0 <= k < args.num_agents:
        raise CoopVLNError(f"--agent must be one of agent_0..agent_{args.num_agents - 1}, got {args.agent!r}")
    scores = score_submission(
        args.submission, agent_episodes(world, args.split, k, args.num_agents), world.graphs
    )
    emit(scores, args.json, "  ".join(f"{key} {v:.3f}" for key, v in scores.items()))
    return 0


def register(sub) -> None:
    data = sub.add_parser("data", help="inspect worlds").add_subparsers(dest="data_command", required=True)
    st = data.add_parser("stats", help="graph and split statistics of a world")
    add_world_flags(st, features=False)
    st.add_argument("--json", action="store_true", help="print one JSON object")
    st.set_defaults(func=cmd_data_stats)
    cf = data.add_parser(
        "convert-features", help="write a feature file as a memory-mapped .npy (+ .keys.txt) for fast loads"
    )
    cf.add_argument("src", metavar="SRC", help="a .tsv (EnvDrop), .h5/.hdf5 (HAMT/DUET) or .npz feature file")
    cf.add_argument(
        "--out", required=True, metavar="FEATS.npy", help="the .npy to write (its key index beside it)"
    )
    cf.add_argument("--dtype", choices=FEATURE_DTYPES, default="float32", help="storage dtype")
    cf.add_argument("--json", action="store_true", help="print one JSON object")
    cf.set_defaults(func=cmd_data_convert_features)

    sc = sub.add_parser("score", help="score an R2R submission file offline")
    add_world_flags(sc)
    sc.add_argument("--submission", required=True, metavar="FILE")
    sc.add_argument("--split", default="val_unseen")
    sc.add_argument("--agent", default="agent_0", help="whose sub-path to score against")
    sc.add_argument("--num-agents", type=int, default=2)
    sc.add_argument("--json", action="store_true")
    sc.set_defaults(func=cmd_score)
