"""Statistics of a world's graphs and splits (``coopvln data stats``).

Works with graphs alone, splits alone, or both; with both, every reference path is first
checked against the graphs, so a broken file fails here with the file and the item named.
Splits are listed in the loaders' order (`SPLIT_ORDER`: the procedural world's held-out ``test``
last), with the held-out split that a benchmark reports named (`held_out_split`).
`summary` and `split_stats` are also what the procedural generator records in ``world.json``, so
the two sets of numbers are computed by the same code.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from coopvln_env.data.episodes import find_splits, read_r2r_items, validate_item_on_graphs
from coopvln_env.data.tokenizer import tokenize
from coopvln_env.graph.navgraph import NavGraph, load_connectivity_dir
from coopvln_env.io import read_json

SPLIT_ORDER = ("train", "val_seen", "val_unseen", "test")
"""Order in which splits are loaded and listed; other split files follow, sorted by name."""

HELD_OUT_SPLITS = ("test", "val_unseen")
"""The held-out split a benchmark reports, by preference: ``test`` where it has reference paths
(the procedural world: houses in no other split), else ``val_unseen`` (real R2R, whose test
split has no public reference paths)."""

UNRELEASED_SPLIT = "test"
"""R2R's test split: some distributions ship ``R2R_test.json`` without reference paths."""


def held_out_split(splits: Iterable[str]) -> str | None:
    """The split of :data:`HELD_OUT_SPLITS` found in ``splits`` (None when neither is).

    Example:
        >>> held_out_split(["train", "val_seen", "val_unseen", "test"])
        'test'
        >>> held_out_split(["train", "val_seen", "val_unseen"])
        'val_unseen'
    """
    names = set(splits)
    return next((s for s in HELD_OUT_SPLITS if s in names), None)


def _lacks_reference_paths(path: Path) -> bool:
    """Whether a split file is R2R's unreleased form: items, none with a ``path``."""
    items = read_json(path, "R2R split file", expect=list)
    return bool(items) and not any(isinstance(it, dict) and "path" in it for it in items)


def reference_splits(r2r_dir: str | Path) -> tuple[dict[str, Path], dict[str, Path]]:
    """The split files of ``r2r_dir`` that can be navigated and scored, and those that cannot.

    Returns:
        ``(splits, unreleased)``: split name -> file, in :data:`SPLIT_ORDER` then by name; and
        the ``R2R_test.json`` of the real R2R distributions that have no reference paths in it
        (it can neither be navigated to its goal nor scored), kept apart rather than failing.
    """
    files = find_splits(r2r_dir)
    unreleased = {}
    if UNRELEASED_SPLIT in files and _lacks_reference_paths(files[UNRELEASED_SPLIT]):
        unreleased[UNRELEASED_SPLIT] = files.pop(UNRELEASED_SPLIT)
    rank = {s: i for i, s in enumerate(SPLIT_ORDER)}
    ordered = sorted(files, key=lambda s: (rank.get(s, len(rank)), s))
    return {s: files[s] for s in ordered}, unreleased


def summary(values: Iterable[float] | np.ndarray, percentiles: Sequence[int] = ()) -> dict[str, float]:
    """Min / median / mean / (percentiles) / max, rounded to 4 decimals; {} for no values.

    Args:
        values: the numbers.
        percentiles: extra percentiles, each reported as ``p{q}`` (the procedural world's record
            adds ``p95``).
    """
    a = np.asarray(values if isinstance(values, np.ndarray) else list(values), dtype=np.float64)
    if a.size == 0:
        return {}
    out = {
        "min": round(float(a.min()), 4),
        "median": round(float(np.median(a)), 4),
        "mean": round(float(a.mean()), 4),
    }
    out |= {f"p{q}": round(float(np.percentile(a, q)), 4) for q in percentiles}
    out["max"] = round(float(a.max()), 4)
    return out


def graph_stats(graphs: Mapping[str, NavGraph]) -> dict:
    """Sizes, degrees and edge lengths of loaded graphs."""
    deg = np.concatenate([g.degree for g in graphs.values()])
    lengths = (
        np.concatenate([g.edge_lengths[g.neighbors >= 0] for g in graphs.values()]) if graphs else np.zeros(0)
    )
    sizes = np.array([g.num_nodes for g in graphs.values()])
    return {
        "scans": len(graphs),
        "nodes": int(sizes.sum()),
        "edges": int(sum(g.num_edges for g in graphs.values())),
        "max_degree": int(deg.max()),
        "mean_degree": round(float(deg.mean()), 4),
        "nodes_per_scan": summary(sizes.astype(float)),
        "edge_length_m": summary(lengths),  # each undirected edge counted from both ends, as the degree is
        "degree_histogram": {str(k): int(v) for k, v in enumerate(np.bincount(deg)) if v},
    }


def split_stats(
    items: Sequence[Mapping], graphs: Mapping[str, NavGraph] | None = None, percentiles: Sequence[int] = ()
) -> dict:
    """Counts and size summaries of one split's R2R items (geodesic start-goal distances with graphs)."""
    out: dict = {
        "paths": len(items),
        "instructions": sum(len(i["instructions"]) for i in items),
        "scans": len({i["scan"] for i in items}),
        "path_viewpoints": summary([len(i["path"]) for i in items], percentiles),
        "instruction_tokens": summary(
            [len(tokenize(s)) for i in items for s in i["instructions"]], percentiles
        ),
    }
    if graphs is not None:
        d = [graphs[i["scan"]].distance(i["path"][0], i["path"][-1]) for i in items]
        out["start_goal_distance_m"] = summary(d, percentiles)
    return out


def world_stats(
    connectivity_dir: str | Path | None = None, r2r_dir: str | Path | None = None, name: str = "r2r"
) -> dict:
    """Statistics of the graphs in ``connectivity_dir`` and/or the splits in ``r2r_dir``.

    With splits, ``held_out_split`` names the split a benchmark reports (`held_out_split`) and
    ``unreleased_splits`` lists a split file without reference paths (R2R's test split), which
    has no statistics here.
    """
    graphs = load_connectivity_dir(connectivity_dir) if connectivity_dir is not None else None
    stats: dict = {"world": name}
    if graphs is not None:
        stats.update(graph_stats(graphs))
    stats["splits"] = {}
    if r2r_dir is not None:
        files, unreleased = reference_splits(r2r_dir)
        for split, path in files.items():
            items = read_r2r_items(path)
            if graphs is not None:
                for item in items:
                    validate_item_on_graphs(item, graphs, path)
            stats["splits"][split] = split_stats(items, graphs)
        stats["held_out_split"] = held_out_split(stats["splits"])
        stats["unreleased_splits"] = list(unreleased)
    return stats


def _mean(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def format_stats(stats: dict) -> str:
    """Human-readable form of :func:`world_stats`."""
    lines = [f"world: {stats['world']}"]
    if "scans" in stats:
        lines.append(
            f"graphs: {stats['scans']} scans, {stats['nodes']:,} nodes, {stats['edges']:,} edges, "
            f"degree mean {stats['mean_degree']:.2f} max {stats['max_degree']}"
        )
        nps, el = stats["nodes_per_scan"], stats["edge_length_m"]
        lines.append(
            f"  nodes per scan: min {nps['min']:.0f} / mean {nps['mean']:.1f} / max {nps['max']:.0f}"
        )
        lines.append(
            f"  edge length (m): min {el['min']:.4f} / median {el['median']:.2f} / mean {el['mean']:.2f} / max {el['max']:.2f}"
        )
    if stats["splits"]:
        lines.append(
            f"{'split':<12} {'paths':>7} {'instr':>7} {'scans':>6} {'path len':>9} {'dist (m)':>9} {'tokens':>7}"
        )
        for split, s in stats["splits"].items():
            # An empty split (a procedural world without unseen or test houses) has no means.
            length, dist, tokens = (
                s.get(key, {}).get("mean")
                for key in ("path_viewpoints", "start_goal_distance_m", "instruction_tokens")
            )
            lines.append(
                f"{split:<12} {s['paths']:>7,} {s['instructions']:>7,} {s['scans']:>6} {_mean(length, 2):>9} "
                f"{_mean(dist, 2):>9} {_mean(tokens, 1):>7}"
            )
    held_out = stats.get("held_out_split")
    if held_out == "test":
        lines.append("held-out split: test (houses in no other split), the reported split")
    elif held_out is not None:
        lines.append(f"held-out split: {held_out}, the reported split (no test split with reference paths)")
    for split in stats.get("unreleased_splits", []):
        lines.append(f"{split}: no reference paths (the unreleased R2R test split), not counted")
    return "\n".join(lines)
