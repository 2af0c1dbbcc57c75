"""The ``coopvln`` command's shared flag groups, argument types and up-front checks.

A leaf of the CLI: the command modules (:mod:`agents.commands`, :mod:`agents.benchmark.commands`)
import it, it imports none of them. ``choices=`` come from the constants-only option modules
(:mod:`agents.options`, :mod:`coopvln_env.options`), so the values are spelled once and start-up
imports neither torch nor the env's numpy stack.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from agents.options import (
    DEFAULT_RECIPES,
    LABEL_RULES,
    MESSAGE_AGGREGATIONS,
    PHASE1_MESSAGES,
    PHASE1_MODES,
    PROTOCOLS,
    RECIPE_NAMES,
)
from coopvln_env.errors import ConfigError, CoopVLNError
from coopvln_env.options import (
    ADDRESSING,
    FEATURE_DTYPES,
    INSTRUCTION_ACCESS,
    MAX_BUDGET,
    PARTNER_HEADINGS,
    WORLD_KINDS,
)

UNLIMITED = ("none", "inf", "unlimited")
"""How a budget says "no limit" on the command line."""


# ------------------------------------------------------------------ value parsers
def parse_budget(text: str, flag: str = "--budget") -> int | None:
    """One budget: an int >= 0, or ``none`` / ``inf`` / ``unlimited`` (None)."""
    part = text.strip()
    if part.lower() in UNLIMITED:
        return None
    try:
        b = int(part)
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: a budget is an int >= 0 or 'none'") from None
    if b < 0:
        raise ConfigError(f"{flag} {text!r}: a budget must be >= 0 (or 'none')")
    if b > MAX_BUDGET:
        raise ConfigError(f"{flag} {text!r}: a budget must be <= {MAX_BUDGET} (or 'none' for unlimited)")
    return b


def _argtype(parse):
    """An argparse ``type=`` from a parser raising ConfigError (argparse then prints its usage error)."""

    def convert(value: str):
        try:
            return parse(value)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = parse.__name__
    return convert


def positive_int(text: str) -> int:
    """A whole number >= 1."""
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(f"expected a whole number >= 1, got {text!r}") from None
    if n < 1:
        raise ConfigError(f"expected a whole number >= 1, got {text!r}")
    return n


budget_arg = _argtype(parse_budget)
positive_int_arg = _argtype(positive_int)


# ------------------------------------------------------------------ checks before any work
def check_out_dir(path: str | None, flag: str) -> None:
    """An output directory flag must name a directory or nothing yet (checked before any work)."""
    if path is None or not os.path.lexists(path):
        return
    try:
        is_dir = Path(path).stat() and Path(path).is_dir()
    except OSError as exc:  # a symlink loop, a dangling link
        raise CoopVLNError(f"{flag} {path}: {exc.strerror or exc}") from None
    if not is_dir:
        raise CoopVLNError(f"{flag} {path} is an existing file, not a directory")


def check_in_dir(path: str | None, flag: str) -> None:
    """An input directory flag given explicitly must be a directory (not silently skipped)."""
    if path is not None and not Path(path).is_dir():
        raise CoopVLNError(f"{flag} {path} is not a directory")


def check_device(name: str) -> None:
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


def emit(obj, as_json: bool, text: str) -> None:
    """A command's result: one JSON object with ``--json``, else the text."""
    print(json.dumps(obj) if as_json else text)


# ------------------------------------------------------------------ the world
def add_world_flags(p: argparse.ArgumentParser, features: bool = True) -> None:
    """``--world``, ``--world-seed``, ``--connectivity``, ``--r2r`` (and the feature flags)."""
    g = p.add_argument_group("world")
    g.add_argument(
        "--world",
        choices=WORLD_KINDS,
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
            help="per-view features: 'geometric' or a .tsv/.h5/.hdf5/.npz/.npy file",
        )
        g.add_argument("--feature-dtype", choices=FEATURE_DTYPES, default="float32")


def load_world_from_flags(args, splits=None):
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


# ------------------------------------------------------------------ training variants
VARIANT_FLAGS = (
    "instruction_access",
    "finished_can_send",
    "partner_heading",
    "phase1_messages",
    "phase1_mode",
    "phase1_updates",
    "label_rule",
    "message_grad",
    "message_head",
    "message_tokens",
    "message_memory",
    "talk_rounds",
    "addressing",
    "message_aggregation",
    "address_head",
)
"""The flags of :func:`add_variant_flags`, by destination: each a TrainConfig field or a model
choice of :func:`agents.training.recipes.configure` (None when not given)."""


def variant_choices(args) -> dict:
    """The variant flags the user gave, as :func:`agents.training.recipes.configure` choices."""
    return {f: getattr(args, f) for f in VARIANT_FLAGS if getattr(args, f, None) is not None}


def recipe_of(args) -> str | None:
    """``--recipe``, else the recipe of ``--instruction-access`` (:data:`DEFAULT_RECIPES`)."""
    if args.recipe is not None:
        return None if args.recipe == "none" else args.recipe
    return DEFAULT_RECIPES.get(args.instruction_access)


def add_variant_flags(p: argparse.ArgumentParser) -> None:
    """The communication variants (docs/variants.md) and their training recipe."""
    g = p.add_argument_group("variants (docs/variants.md)")
    g.add_argument(
        "--recipe",
        choices=(*RECIPE_NAMES, "none"),
        default=None,
        help="the training recipe (agents.training.recipes): default 'leader' / 'split' with that "
        "--instruction-access, none otherwise; explicit flags override its choices",
    )
    g.add_argument(
        "--instruction-access",
        choices=INSTRUCTION_ACCESS,
        default=None,
        help="who observes the instruction: all (the paper), leader (agent_0 only), split, or none "
        "(the instruction-free control)",
    )
    g.add_argument(
        "--talk-rounds",
        type=int,
        default=None,
        metavar="R",
        help="send-only rounds before the first move (EnvConfig.talk_rounds; default 0)",
    )
    g.add_argument(
        "--addressing",
        choices=ADDRESSING,
        default=None,
        help="broadcast (default) or direct: messages carry a recipient mask (EnvConfig.addressing)",
    )
    g.add_argument(
        "--message-aggregation",
        choices=MESSAGE_AGGREGATIONS,
        default=None,
        help="how a receiver combines several partners' messages: mean (default) or TarMAC-style attention",
    )
    g.add_argument(
        "--address-head",
        action="store_const",
        const=True,
        default=None,
        help="with --addressing direct: a learned sender head for the recipient mask (default: to everyone)",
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
        choices=PARTNER_HEADINGS,
        default=None,
        help="agents k >= 1 start facing along the path (arrival) or a fixed uniform heading",
    )
    g.add_argument(
        "--phase1-messages",
        choices=PHASE1_MESSAGES,
        default=None,
        help="messages in phase 1 (default off; always in the leader and split recipes)",
    )
    g.add_argument(
        "--phase1-mode",
        choices=PHASE1_MODES,
        default=None,
        help="phase-1 imitation: teacher forcing (default), student forcing with the oracle's teacher "
        "action, or both alternating (mixed; the leader and split recipes)",
    )
    g.add_argument(
        "--phase1-updates",
        type=int,
        default=None,
        metavar="N",
        help="imitation updates of phase 1 (at least 400 in the leader and split recipes)",
    )
    g.add_argument(
        "--label-rule",
        choices=LABEL_RULES,
        default=None,
        help="phase-2 hindsight label: the paper's (wrong receiver), the sender-side rule, or the "
        "counterfactual value of information (docs/agents.md)",
    )
    g.add_argument(
        "--message-grad",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="messages carry gradient from the receiver's loss to the sender in training "
        "(on in the leader and split recipes; --no-message-grad turns it off)",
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
        "instruction (message width K * text_dim; 4 in the leader and split recipes)",
    )
    g.add_argument(
        "--message-memory",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="with message tokens: a receiver keeps the last tokens it heard until newer ones arrive "
        "(on in the split recipe; --no-message-memory turns it off)",
    )


# ------------------------------------------------------------------ execution
def add_execution_flags(p: argparse.ArgumentParser) -> None:
    """Where a benchmark's jobs run: local workers or Ray; one torch thread per job by default."""
    g = p.add_argument_group("execution")
    g.add_argument(
        "--workers",
        type=positive_int_arg,
        default=None,
        help="local worker processes (default: the CPU cores); results do not depend on it",
    )
    g.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help="run cells as Ray tasks: no ADDRESS starts a local Ray instance, 'auto' joins this machine's cluster",
    )
    g.add_argument(
        "--threads",
        type=positive_int_arg,
        default=None,
        help="torch threads per job (default 1, so that results do not depend on the machine; "
        "workers x threads may not exceed the cores)",
    )


def add_protocol_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--protocol", choices=PROTOCOLS, default="closed-loop")
