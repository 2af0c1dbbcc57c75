"""The Matterport navigation graph, its connectivity files and the 36-view geometry."""

from __future__ import annotations

from coopvln_env.graph.connectivity import ScanConnectivity, list_scans, load_scan_connectivity
from coopvln_env.graph.navgraph import NavGraph, load_connectivity, load_connectivity_dir

__all__ = [
    "NavGraph",
    "ScanConnectivity",
    "list_scans",
    "load_connectivity",
    "load_connectivity_dir",
    "load_scan_connectivity",
]
