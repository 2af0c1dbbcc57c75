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

ENV_PROBE = "coopvln_env.bench.memory_probe"
"""The module run (``python -m``) for the ``python``, ``world`` and ``cores`` rows."""

TRAIN_PROBE = "agents.bench_memory_probe"
"""The module run for the ``train`` row: it runs ``coopvln train``, so it lives in ``agents``, which
``coopvln_env`` never imports; it is started as a program here, only for that row."""


def _probe(what: str, feats: Path, world_args: dict, *extra: str) -> dict:
    """RSS figures of a fresh interpreter doing ``what`` (``python``, ``world``, ``cores``, ``train``)."""
    if what == "train":
        command = ["-m", TRAIN_PROBE, str(feats), json.dumps(world_args), *extra]
    else:
        command = ["-m", ENV_PROBE, what, str(feats), json.dumps(world_args), *extra]
    out = subprocess.run([sys.executable, *command], check=True, capture_output=True, text=True).stdout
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
