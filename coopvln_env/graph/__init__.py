"""The Matterport navigation graph and the 36-view geometry."""

from __future__ import annotations

from coopvln_env.graph.navgraph import NavGraph, list_scans, load_connectivity, load_connectivity_dir

__all__ = ["NavGraph", "list_scans", "load_connectivity", "load_connectivity_dir"]
