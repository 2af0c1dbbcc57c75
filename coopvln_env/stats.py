"""Statistics of a world's graphs and splits (``coopvln data stats``).

Works with graphs alone, splits alone, or both; with both, every reference path is first
checked against the graphs, so a broken file fails here with the file and the item named.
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
    """Statistics of the graphs in ``connectivity_dir`` and/or the splits in ``r2r_dir``."""
    graphs = load_connectivity_dir(connectivity_dir) if connectivity_dir is not None else None
    stats: dict = {"world": name}
    if graphs is not None:
        stats.update(graph_stats(graphs))
    stats["splits"] = {}
    if r2r_dir is not None:
        for split, path in find_splits(r2r_dir).items():
            items = read_r2r_items(path)
            if graphs is not None:
                for item in items:
                    validate_item_on_graphs(item, graphs, path)
            stats["splits"][split] = split_stats(items, graphs)
    return stats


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
            dist = s.get("start_goal_distance_m", {}).get("mean")
            lines.append(
                f"{split:<12} {s['paths']:>7,} {s['instructions']:>7,} {s['scans']:>6} {s['path_viewpoints']['mean']:>9.2f} "
                f"{(f'{dist:.2f}' if dist is not None else '-'):>9} {s['instruction_tokens']['mean']:>7.1f}"
            )
    return "\n".join(lines)
