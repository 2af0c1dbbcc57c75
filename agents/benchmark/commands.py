"""``coopvln benchmark`` and ``coopvln reproduce``: argparse definitions and command functions.

coopvln benchmark --policies learned,random,... --budgets 0,1,3,5,none --seeds 0-4
                  --splits val_seen,val_unseen --out BENCH_DIR [world flags] [--quick]
                  [--workers N] [--ray [ADDRESS]] [--threads N] [--protocol closed-loop|open-loop]
coopvln reproduce [--quick] [--out DIR] [--seeds 0-2] [world flags] [--workers N] [--threads N]
coopvln reproduce --suite paper|leader|split|instruction-free [--tune] [--quick] [--out DIR] [world flags] ...
"""

from __future__ import annotations

import os
import sys
import time

from agents.benchmark.spec import DEFAULT_POLICIES
from agents.benchmark.suites import SUITE_NAMES
from agents.flags import (
    add_execution_flags,
    add_protocol_flag,
    add_variant_flags,
    add_world_flags,
    positive_int_arg,
    recipe_of,
    variant_choices,
)
from coopvln_env.errors import ConfigError


def _progress_reporter():
    """A tqdm bar on a terminal; otherwise one line per finished item with elapsed and remaining time."""
    if sys.stderr.isatty():
        from tqdm.auto import tqdm

        state: dict = {}

        def bar(done, total, label, elapsed, remaining):
            if "bar" not in state:
                state["bar"] = tqdm(total=total, desc="benchmark", unit="item")
            state["bar"].set_postfix_str(label[:60])
            state["bar"].update(1)
            if done == total:
                state.pop("bar").close()

        return bar

    def line(done, total, label, elapsed, remaining):
        print(
            f"[{done}/{total}] {label}  elapsed {elapsed:.0f} s, remaining ~{remaining:.0f} s",
            file=sys.stderr,
            flush=True,
        )

    return line


def _world_spec(args) -> dict:
    if args.world == "procedural" and (args.connectivity or args.r2r):
        raise ConfigError("--world procedural cannot be combined with --connectivity/--r2r")
    return {
        "world": args.world,
        "world_seed": args.world_seed,
        "connectivity": None if args.connectivity is None else os.path.abspath(args.connectivity),
        "r2r": None if args.r2r is None else os.path.abspath(args.r2r),
        "features": args.features,
        "feature_dtype": args.feature_dtype,
    }


def _execution(args):
    """``--workers`` (default: the cores) or ``--ray``, and ``--threads`` (default 1 per job)."""
    from agents.benchmark.execute import Execution

    workers = args.workers or (os.cpu_count() or 1)
    return Execution(workers=workers, ray=args.ray), args.threads or 1


def _train_config(args):
    """The benchmark's training config with the variant flags and recipe applied (docs/variants.md)."""
    from agents.benchmark.presets import benchmark_train_config
    from agents.training.recipes import configure

    return configure(benchmark_train_config(args.quick), recipe_of(args), **variant_choices(args))


def cmd_benchmark(args) -> int:
    from agents.benchmark.benchmark import run_benchmark
    from agents.benchmark.spec import BenchmarkSpec, parse_budgets, parse_list, parse_seeds

    execution, threads = _execution(args)
    spec = BenchmarkSpec(
        world=_world_spec(args),
        train=_train_config(args).to_dict(),
        policies=parse_list(args.policies, "--policies", "policy"),
        budgets=parse_budgets(args.budgets),
        seeds=parse_seeds(args.seeds),
        splits=parse_list(args.splits, "--splits", "split"),
        protocols=(args.protocol,),
        max_episodes=args.max_episodes,
        threads=threads,
    )
    t0 = time.perf_counter()
    out = run_benchmark(spec, args.out, execution, progress=_progress_reporter())
    c = out["counts"]
    print(
        f"benchmark {args.out}: {len(out['rows'])} rows; trained {c['runs_trained']} runs, "
        f"evaluated {c['cells_evaluated']} cells, reused {c['cells_reused']} ({time.perf_counter() - t0:.0f} s)"
    )
    print(f"  {args.out}/results.csv  results.json  summary.md  plots/")
    return 0


def _suite_command(args, out: str) -> str:
    """The command line of a suite run as given (the report's header prints it)."""
    from agents.benchmark.suite_report import suite_command

    extra = []
    for flag, value, default in (
        ("--world", args.world, None),
        ("--world-seed", args.world_seed, 0),
        ("--connectivity", args.connectivity, None),
        ("--r2r", args.r2r, None),
        ("--features", args.features, None),
        ("--feature-dtype", args.feature_dtype, "float32"),
        ("--workers", args.workers, None),
        ("--threads", args.threads, None),
    ):
        if value != default:
            extra.append(f"{flag} {value}")
    if args.ray is not None:
        extra.append("--ray" if args.ray == "local" else f"--ray {args.ray}")
    return suite_command(args.suite, tune=args.tune, quick=args.quick, out=out, extra=extra)


def cmd_reproduce_suite(args) -> int:
    """``reproduce --suite NAME``: the suite's trainings on its confirmation (or, --tune, tuning) split and seeds."""
    from agents.benchmark.suite_report import reproduce_suite
    from agents.benchmark.suites import suite

    if args.seeds:
        raise ConfigError(
            "--seeds: a suite's seeds are part of it (confirmation 100-104; --tune: the tuning seeds 0-4)"
        )
    s = suite(args.suite)
    execution, threads = _execution(args)
    out = args.out or f"reproduce-{s.name}"
    t0 = time.perf_counter()
    path = reproduce_suite(
        _world_spec(args),
        out,
        s,
        tune=args.tune,
        quick=args.quick,
        execution=execution,
        threads=threads,
        progress=_progress_reporter(),
        command=_suite_command(args, out),
    )
    print(f"report: {path} ({time.perf_counter() - t0:.0f} s)")
    return 0


def cmd_reproduce(args) -> int:
    from agents.benchmark.report import reproduce
    from agents.benchmark.spec import parse_seeds

    if args.suite is not None:
        return cmd_reproduce_suite(args)
    if args.tune:
        raise ConfigError("--tune needs --suite NAME (the suite's tuning split and seeds)")
    execution, threads = _execution(args)
    seeds = parse_seeds(args.seeds) if args.seeds else None
    t0 = time.perf_counter()
    path = reproduce(
        _world_spec(args),
        args.out or "reproduce",
        quick=args.quick,
        seeds=seeds,
        execution=execution,
        threads=threads,
        progress=_progress_reporter(),
    )
    print(f"report: {path} ({time.perf_counter() - t0:.0f} s)")
    return 0


def register(subparsers) -> None:
    """Add ``benchmark`` and ``reproduce`` to the ``coopvln`` command's subparsers."""
    b = subparsers.add_parser(
        "benchmark", help="a seeded grid of gating policies x budgets x seeds x splits, with statistics"
    )
    add_world_flags(b)
    b.add_argument("--policies", default=",".join(DEFAULT_POLICIES), help="comma list; e.g. always+noise")
    b.add_argument("--budgets", default="0,1,3,5,none", help="comma list of budgets; 'none' = unlimited")
    b.add_argument("--seeds", default="0-2", help="training seeds: a range '0-4' or a list '0,1,2'")
    b.add_argument("--splits", default="val_seen,val_unseen")
    b.add_argument("--out", required=True, metavar="BENCH_DIR")
    b.add_argument("--quick", action="store_true", help="the tiny training config of 'reproduce --quick'")
    add_protocol_flag(b)
    b.add_argument(
        "--max-episodes",
        type=positive_int_arg,
        default=None,
        help="evaluate only the first episodes of a split",
    )
    add_execution_flags(b)
    add_variant_flags(b)
    b.set_defaults(func=cmd_benchmark)

    r = subparsers.add_parser(
        "reproduce", help="the paper's Tables 1-4 side by side with ours, and a verdict per claim"
    )
    add_world_flags(r)
    r.add_argument(
        "--quick", action="store_true", help="a smaller grid (2 seeds, tiny training; about 3 minutes)"
    )
    r.add_argument(
        "--out", default=None, metavar="DIR", help="output directory (default reproduce, or reproduce-SUITE)"
    )
    r.add_argument(
        "--seeds", default=None, help="training seeds (default 0-2, --quick 0-1; not with --suite)"
    )
    r.add_argument(
        "--suite",
        choices=SUITE_NAMES,
        default=None,
        help="a frozen, versioned benchmark suite (agents.benchmark.suites): evaluated on its confirmation "
        "split and seeds (test, 100-104)",
    )
    r.add_argument(
        "--tune",
        action="store_true",
        help="with --suite: evaluate on the tuning split and seeds instead (val_unseen, 0-4)",
    )
    add_execution_flags(r)
    r.set_defaults(func=cmd_reproduce)
