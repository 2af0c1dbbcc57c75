"""Shared fixtures: the real Matterport graphs and R2R splits, when they are on this machine.

The real data is a directory holding ``matterport/connectivity`` and ``r2r`` (see README: Data):
``$COOPVLN_DATA`` when set, else a ``shared/data`` folder beside the checkout (the project's
machines keep it there). Without either the real-data tests skip with the reason. Only the
tests look for that folder; library code takes explicit paths or ``$COOPVLN_DATA``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

DATA_ENV = "COOPVLN_DATA"


SIBLING_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def real_data_root() -> Path | None:
    """``$COOPVLN_DATA``, else the sibling ``shared/data`` folder if it exists."""
    if os.environ.get(DATA_ENV):
        return Path(os.environ[DATA_ENV])
    return SIBLING_DATA if SIBLING_DATA.is_dir() else None


def _require(relative: str) -> Path:
    root = real_data_root()
    if root is None:
        pytest.skip(f"no real data: ${DATA_ENV} is unset and {SIBLING_DATA} is absent (see README: Data)")
    path = root / relative
    if not path.exists():
        pytest.skip(f"real data not found at {path} (see README: Data); skipping real-data test")
    return path


@pytest.fixture(scope="session")
def connectivity_dir() -> Path:
    """The real Matterport connectivity graphs (72 scans)."""
    return _require("matterport/connectivity")


@pytest.fixture(scope="session")
def r2r_dir() -> Path:
    """The real R2R splits (train, val_seen, val_unseen)."""
    return _require("r2r")


@pytest.fixture(scope="session")
def line_world_dirs(tmp_path_factory):
    """A tiny corridor world in the real formats (connectivity JSON, R2R JSON, .npz features)."""
    from tests.helpers import line_world, write_npz_features

    root = tmp_path_factory.mktemp("line_world")
    conn, r2r = line_world(root)
    feats = write_npz_features(root / "features.npz", [("line", f"vp{i}") for i in range(8)])
    return conn, r2r, feats


@pytest.fixture(scope="session")
def line_world_obj(line_world_dirs):
    from coopvln_env.worlds import load_world

    conn, r2r, feats = line_world_dirs
    return load_world("r2r", connectivity_dir=conn, r2r_dir=r2r, features=feats)


@pytest.fixture(scope="session")
def real_world(connectivity_dir, r2r_dir):
    """Real graphs and R2R splits with geometric features."""
    from coopvln_env.worlds import load_world

    return load_world("r2r", connectivity_dir=connectivity_dir, r2r_dir=r2r_dir, features="geometric")


@pytest.fixture(scope="session")
def procedural_world():
    """The embedded default world (generated once into the cache, ~5 s)."""
    from coopvln_env.worlds import load_world

    return load_world("procedural")
