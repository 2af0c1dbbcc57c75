"""The training process of ``coopvln bench env --memory``: ``coopvln train --quick``, measured.

Run as a program, in a fresh interpreter (:func:`coopvln_env.bench.memory.memory_rows` does)::

    python -m agents.bench_memory_probe FEATURES WORLD_JSON OUT

It trains ``--quick`` on the ``.npy`` table ``FEATURES`` into the run directory ``OUT``, on the
real graphs and R2R splits when ``WORLD_JSON`` names them (``connectivity_dir``, ``r2r_dir``),
else on the procedural world, and prints the figures of
:mod:`coopvln_env.bench.memory_probe` (whose sampler it uses) as its last line. It lives in
``agents`` because it runs the CLI; it sits above :mod:`agents.cli`, and nothing imports it.
"""

from __future__ import annotations

import json
import sys

from agents.cli import main as coopvln
from coopvln_env.bench.memory_probe import PeakSampler


def main(argv: list[str] | None = None) -> int:
    """``FEATURES WORLD_JSON OUT``: train ``--quick`` and print the process's figures as a JSON line."""
    features, world_json, out = sys.argv[1:] if argv is None else argv
    world_args = json.loads(world_json)
    sampler = PeakSampler()
    flags = []
    if world_args:
        flags = ["--connectivity", world_args["connectivity_dir"], "--r2r", world_args["r2r_dir"]]
    code = coopvln(["train", "--quick", "--features", features, "--out", out, *flags])
    if code:
        return code
    print(json.dumps(sampler.report()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
