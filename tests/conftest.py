"""Shared fixtures: the real Matterport graphs and R2R splits, when ../shared/data is present."""

from __future__ import annotations

from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = PROJECT_ROOT.parent / "shared" / "data"
CONNECTIVITY_DIR = SHARED_DATA / "matterport" / "connectivity"
R2R_DIR = SHARED_DATA / "r2r"


def _require(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not found at {path} (see README: Data); skipping real-data test")
    return path


@pytest.fixture(scope="session")
def connectivity_dir() -> Path:
    """The real Matterport connectivity graphs (72 scans)."""
    return _require(CONNECTIVITY_DIR)


@pytest.fixture(scope="session")
def r2r_dir() -> Path:
    """The real R2R splits (train, val_seen, val_unseen)."""
    return _require(R2R_DIR)
