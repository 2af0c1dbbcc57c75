"""``coopvln bench env``: environment throughput against a naive reference and memcpy."""

from __future__ import annotations

from agents.flags import check_device, check_in_dir, emit, positive_int_arg
from coopvln_env.errors import CoopVLNError


def cmd_bench_env(args) -> int:
    from coopvln_env.bench.env_bench import format_rows, run_env_bench

    check_in_dir(args.connectivity, "--connectivity")
    check_in_dir(args.r2r, "--r2r")
    if args.device is not None:
        check_device(args.device)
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
    emit(rows, args.json, format_rows(rows))
    return 0


def cmd_bench_trainers(args) -> int:
    from coopvln_env.bench.trainers_bench import format_rows, run_trainers_bench

    if args.device is not None:
        check_device(args.device)
    elif args.batch is not None:
        raise CoopVLNError("--batch is an option of the device row: add --device")
    rows = run_trainers_bench(
        trainers=tuple(args.trainer) or None, quick=args.quick, device=args.device, device_batch=args.batch
    )
    emit(rows, args.json, format_rows(rows))
    return 0


def register(sub) -> None:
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
        type=positive_int_arg,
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

    bt = bench.add_parser("trainers", help="collection speed per trainer: batched path against one episode")
    bt.add_argument("--json", action="store_true", help="print a JSON list of rows")
    bt.add_argument("--quick", action="store_true", help="short windows (smoke test)")
    bt.add_argument(
        "--trainer",
        action="append",
        choices=("torchrl", "sb3", "rllib"),
        default=[],
        help="only these (repeatable; default: every installed one)",
    )
    bt.add_argument(
        "--device",
        default=None,
        help="add the batched TorchRL env over the torch core on this device (cuda, cpu)",
    )
    bt.add_argument(
        "--batch",
        type=positive_int_arg,
        default=None,
        metavar="E",
        help="envs of the device row (default: 65536 on cuda, 1024 on cpu)",
    )
    bt.set_defaults(func=cmd_bench_trainers)
