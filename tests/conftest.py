"""Shared fixtures: the real Matterport graphs and R2R splits, when they are on this machine.

The real data is a directory holding ``matterport/connectivity`` and ``r2r`` (see README: Data):
``$COOPVLN_DATA`` when set, else a ``shared/data`` folder beside the checkout (the project's
machines keep it there). Without either the real-data tests skip with the reason. Only the
tests look for that folder; library code takes explicit paths or ``$COOPVLN_DATA``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from coopvln_env.data.locations import CHECKOUT_DATA as SIBLING_DATA
from coopvln_env.data.locations import DATA_ENV, real_data_root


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


# ----------------------------------------------------------------------------- test worlds
# One fixture per world, each built once per session. Pick the smallest that shows the behaviour:
#   corridor_world            8 viewpoints in a line, hand-built: exact, hand-checkable dynamics
#   tiny_world                3 procedural houses: enough for the agents to train and evaluate
#   default_procedural_world  the embedded default world (``load_world("procedural")``)
#   real_world                the real Matterport graphs and R2R splits (skips without them)


@pytest.fixture(scope="session")
def corridor_world_files(tmp_path_factory):
    """``(connectivity_dir, r2r_dir, features.npz)`` of the corridor world, in the real file formats.

    One scan ``line`` of viewpoints vp0..vp7 along +y, 2 m apart; R2R splits train (3 paths) and
    val_unseen (vp0..vp5 and vp3..vp7); random 8-d features. For tests that go through files
    (the CLI); others take :func:`corridor_world`.
    """
    from tests.helpers import line_world, write_npz_features

    root = tmp_path_factory.mktemp("corridor_world")
    conn, r2r = line_world(root)
    feats = write_npz_features(root / "features.npz", [("line", f"vp{i}") for i in range(8)])
    return conn, r2r, feats


@pytest.fixture(scope="session")
def corridor_world(corridor_world_files):
    """The corridor world of :func:`corridor_world_files`, loaded."""
    from coopvln_env.worlds import load_world

    conn, r2r, feats = corridor_world_files
    return load_world("r2r", connectivity_dir=conn, r2r_dir=r2r, features=feats)


@pytest.fixture(scope="session")
def tiny_world():
    """A small procedural world (3 houses, one floor; see ``tests.helpers.tiny_procedural_config``)."""
    from coopvln_env.worlds import load_world
    from tests.helpers import tiny_procedural_config

    return load_world(procedural_config=tiny_procedural_config())


@pytest.fixture(scope="session")
def default_procedural_world():
    """The embedded default world (generated once into the cache, ~5 s)."""
    from coopvln_env.worlds import load_world

    return load_world("procedural")


@pytest.fixture(scope="session")
def real_world(connectivity_dir, r2r_dir):
    """Real graphs and R2R splits with geometric features."""
    from coopvln_env.worlds import load_world

    return load_world("r2r", connectivity_dir=connectivity_dir, r2r_dir=r2r_dir, features="geometric")


# ----------------------------------------------------------------------------- a trained run
@pytest.fixture(scope="session")
def tiny_run(tiny_world, tmp_path_factory):
    """A run directory of the three phases with ``tiny_train_config()`` on the tiny world (~1-2 s).

    Trained once per session and shared: tests read it and evaluate it, none writes into it.
    """
    from agents.training import train
    from tests.helpers import tiny_train_config

    out = tmp_path_factory.mktemp("tiny_run") / "run"
    return train(tiny_world, tiny_train_config(), out, progress=False)
