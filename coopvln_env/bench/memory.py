"""``coopvln bench env --memory``: peak RSS of a world, of its cores and of a training process.

Each is measured in a fresh subprocess (``ru_maxrss``), on a synthetic table written in the
memory-mapped ``.npy`` format, and reported as a multiple of the table's bytes, beside the same
figure less the bare interpreter (numpy and the package imported, no table).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

MEMORY_DIM = 2048
"""Width of the synthetic table (ResNet-152); float32, so the table is ~1 GB on the procedural world."""

_PROBE = r"""
import json, resource, sys
import numpy as np

def peak_rss():
    # VmHWM is this process image's own peak. ru_maxrss is not: Linux carries the forking
    # parent's peak across exec into it, so a child of a big benchmark would report the parent.
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

what, feats = sys.argv[1], sys.argv[2]
if what == "train":
    from agents.cli import main
    main(["train", "--quick", "--features", feats, "--out", sys.argv[3]])
elif what != "python":
    from coopvln_env.core import EnvConfig, VectorCoopVLN
    from coopvln_env.worlds import load_world
    world = load_world("procedural", features=feats)
    table = world.features.flat_rows()
    float(table.sum(dtype=np.float64))  # every page resident, as after a long run
    if what == "cores":
        cores = [VectorCoopVLN(world, 64, EnvConfig(split=s, obs_mode=m), seed=0)
                 for s in ("train", "val_unseen") for m in ("features", "indices")]
        for c in cores:
            c.reset(seed=0)
            for _ in range(20):
                c.step({"move": np.zeros((64, 2), np.int64), "send": np.zeros((64, 2), np.int64),
                        "message": np.zeros((64, 2, c.msg_dim), np.float32)})
print(json.dumps({"peak": peak_rss()}))
"""


def _probe(what: str, feats: Path, *extra: str) -> int:
    """Peak RSS of a fresh interpreter doing ``what`` (``python``, ``world``, ``cores``, ``train``)."""
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, what, str(feats), *extra], check=True, capture_output=True, text=True
    ).stdout
    return int(json.loads(out.strip().splitlines()[-1])["peak"])


def memory_rows(dirs=None, *, quick: bool = False, train: bool = True) -> list[dict]:
    """One row per process kind: ``python``, ``world``, ``cores`` (four cores, as training) and ``train``."""
    from coopvln_env.bench.env_bench import synthetic_world
    from coopvln_env.features.npy import write_npy_features
    from coopvln_env.worlds import load_world

    dim = 512 if quick else MEMORY_DIM
    with tempfile.TemporaryDirectory(prefix="coopvln-mem-") as tmp:
        feats = Path(tmp) / "feats.npy"
        world = synthetic_world(load_world("procedural"), dim, "float32")
        table_bytes = world.features.nbytes
        write_npy_features(world.features, feats)
        del world
        python = _probe("python", feats)
        peaks = {"world": _probe("world", feats), "cores": _probe("cores", feats)}
        if train:
            peaks["train"] = _probe("train", feats, str(Path(tmp) / "run"))
    rows = [
        {
            "world": f"procedural_D{dim}_npy",
            "impl": "memory",
            "what": what,
            "batch": None,
            "mode": None,
            "dtype": "float32",
            "table_bytes": table_bytes,
            "peak_rss_bytes": peak,
            "rss_vs_table": peak / table_bytes,
            "beyond_python_vs_table": (peak - python) / table_bytes,
        }
        for what, peak in peaks.items()
    ]
    return rows
