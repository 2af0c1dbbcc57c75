"""The ``coopvln`` command: a thin shell over the command modules.

    coopvln data stats   [world flags] [--json]
    coopvln data convert-features SRC --out FEATS.npy [--dtype float32|float16]
    coopvln eval         [world flags] --policy NAME [--run RUN_DIR] [--split S] [--budget B] [--json]
                         (NAME without --run: stop | random-walk; with --run: a gate, or all)
    coopvln train        [world flags] [--budget B] [--seed S] [--out RUN_DIR] [--phases 1,2,3] [--quick]
                         [--recipe NAME] [variant flags] [--threads N] [--gate learned|reinforce] ...
    coopvln benchmark    [world flags] --policies P,.. --budgets B,.. --seeds S-S --splits S,.. --out DIR
                         [--workers N | --ray [ADDRESS]] [--threads N] [--protocol closed-loop|open-loop]
    coopvln reproduce    [world flags] [--quick] [--out DIR] [--seeds S-S] [--workers N | --ray [ADDRESS]]
    coopvln score        [world flags] --submission FILE [--split S] [--agent agent_k]
    coopvln bench env    [--json] [--quick] [--connectivity DIR --r2r DIR] [--device D [--batch E] [--device-only]]

The flag groups shared by several commands are in :mod:`agents.flags`; each command's body sits in
:mod:`agents.commands` (``data``, ``eval``, ``train``, ``bench``) or beside what it runs
(:mod:`agents.benchmark.commands`). torch is imported only inside the commands that need a model.

Errors of ``coopvln_env.errors.CoopVLNError`` (bad input) print one line and exit 2, as argparse
usage errors do; anything else is a bug and shows its traceback (exit 1).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from agents.benchmark import commands as benchmark_commands
from agents.commands import bench, data, evaluate, train
from coopvln_env.errors import CoopVLNError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="coopvln", description="Bandwidth-constrained cooperative VLN")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress (INFO) to stderr")
    sub = p.add_subparsers(dest="command", required=True)
    for module in (data, evaluate, train, bench, benchmark_commands):
        module.register(sub)
    return p


def quiet_omp_wait() -> None:
    """Make OpenMP threads sleep, not spin, while they wait (unless the user chose a policy).

    libgomp's default spin-wait made ``train --quick`` with 2 threads on a busy 2-core host take
    20 minutes instead of 1; it must be set before torch (and its OpenMP runtime) starts.
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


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
