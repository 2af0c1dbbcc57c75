"""``coopvln bench env --memory``: peak RSS of a world, of its cores and of a training process.

Each is measured in a fresh subprocess (``VmHWM``), on a synthetic D = 2048 float32 table written
in the memory-mapped ``.npy`` format (`write_npy_features`, the writer of ``coopvln data
convert-features``), and reported as a multiple of the table's bytes, beside the same figure less
the bare interpreter (numpy and the package imported, no table). With real data the table covers
the 8,589 graph nodes of the 72 Matterport scans, the size of the real ResNet-152 features
(2.53 GB), and the training row is ``coopvln train --quick`` on the real graphs and R2R splits;
without, the procedural world (~1 GB). Each row also gives the anonymous and the file-backed
share of the RSS (``RssAnon`` / ``RssFile``), at their sampled peaks and at the end.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

MEMORY_DIM = 2048
"""Width of the synthetic table (ResNet-152), float32: 2.53 GB over the real graphs, ~1 GB procedural."""

_PROBE = r"""
import json, resource, sys, threading, time
import numpy as np

def status():
    try:
        with open("/proc/self/status") as f:
            return {k: int(v.split()[0]) * 1024 for k, _, v in (line.partition(":") for line in f)
                    if k in ("VmHWM", "RssAnon", "RssFile")}
    except OSError:
        return {}

peaks = {"RssAnon": 0, "RssFile": 0}

def sample():
    while True:
        now = status()
        for k in peaks:
            peaks[k] = max(peaks[k], now.get(k, 0))
        time.sleep(0.02)

threading.Thread(target=sample, daemon=True).start()
what, feats, world_args = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
if what == "train":
    from agents.cli import main
    flags = []
    if world_args:
        flags = ["--connectivity", world_args["connectivity_dir"], "--r2r", world_args["r2r_dir"]]
    main(["train", "--quick", "--features", feats, "--out", sys.argv[4], *flags])
elif what != "python":
    from coopvln_env.core import EnvConfig, VectorCoopVLN
    from coopvln_env.worlds import load_world
    world = load_world(world_args.get("world", "procedural"), **{k: v for k, v in world_args.items() if k != "world"},
                       features=feats)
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
end = status()
# VmHWM is this process image's own peak. ru_maxrss is not: Linux carries the forking
# parent's peak across exec into it, so a child of a big benchmark would report the parent.
peak = end.get("VmHWM") or resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"peak": peak, "anon": end.get("RssAnon"), "file": end.get("RssFile"),
                  "peak_anon": peaks["RssAnon"], "peak_file": peaks["RssFile"]}))
"""


def _probe(what: str, feats: Path, world_args: dict, *extra: str) -> dict:
    """RSS figures of a fresh interpreter doing ``what`` (``python``, ``world``, ``cores``, ``train``)."""
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, what, str(feats), json.dumps(world_args), *extra],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def write_synthetic_npy(keys: list[tuple[str, str]], dim: int, out: Path) -> int:
    """A synthetic float32 table over ``keys`` as ``out`` (+ key index); returns the table's bytes.

    Values are written (not left as untouched zero pages, which the kernel would share), and the
    file is written by the project's writer, as ``convert-features`` writes it.
    """
    from coopvln_env.features import FeatureTable
    from coopvln_env.features.npy import write_npy_features
    from coopvln_env.graph.geometry import NUM_VIEWS

    flat = np.empty((len(keys) * NUM_VIEWS + 1, dim), dtype=np.float32)
    flat[:-1] = np.arange(dim, dtype=np.float32) / dim
    flat[-1] = 0
    table = FeatureTable.from_flat(keys, flat, source=f"synthetic(D={dim})")
    write_npy_features(table, out)
    return table.nbytes


def memory_rows(dirs=None, *, quick: bool = False, train: bool = True) -> list[dict]:
    """One row per process kind: ``world``, ``cores`` (four cores, as training) and ``train``.

    Args:
        dirs: ``(connectivity_dir, r2r_dir)`` of real data: the table then has the real size
            (every graph node of every scan) and training runs on the real world; None: the
            procedural world.
        quick: D = 512 (a smoke test) instead of 2048.
        train: include the ``train`` row (``coopvln train --quick``, minutes).
    """
    from coopvln_env.worlds import load_world

    dim = 512 if quick else MEMORY_DIM
    if dirs is not None:
        from coopvln_env.graph.navgraph import load_connectivity_dir

        graphs = load_connectivity_dir(dirs[0])
        keys = [(s, vp) for s in graphs for vp in graphs[s].viewpoints]
        world_args = {"world": "r2r", "connectivity_dir": str(dirs[0]), "r2r_dir": str(dirs[1])}
        label = f"r2r_all_scans_D{dim}_npy"
        del graphs
    else:
        keys = list(load_world("procedural").features.keys)
        world_args = {}
        label = f"procedural_D{dim}_npy"
    with tempfile.TemporaryDirectory(prefix="coopvln-mem-") as tmp:
        feats = Path(tmp) / "feats.npy"
        table_bytes = write_synthetic_npy(keys, dim, feats)
        python = _probe("python", feats, world_args)["peak"]
        probes = {"world": _probe("world", feats, world_args), "cores": _probe("cores", feats, world_args)}
        if train:
            probes["train"] = _probe("train", feats, world_args, str(Path(tmp) / "run"))
    return [
        {
            "world": label,
            "impl": "memory",
            "what": what,
            "batch": None,
            "mode": None,
            "dtype": "float32",
            "table_bytes": table_bytes,
            "peak_rss_bytes": p["peak"],
            "rss_vs_table": p["peak"] / table_bytes,
            "beyond_python_vs_table": (p["peak"] - python) / table_bytes,
            "peak_rss_anon_bytes": p["peak_anon"],
            "peak_rss_file_bytes": p["peak_file"],
            "end_rss_anon_bytes": p["anon"],
            "end_rss_file_bytes": p["file"],
        }
        for what, p in probes.items()
    ]
