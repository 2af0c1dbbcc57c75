"""Where the real data lies: ``$COOPVLN_DATA``, else a ``shared/data`` folder beside a checkout.

The one home of that rule for the library (``bench env``), the tests and the examples. A data
root holds ``matterport/connectivity`` (the ``{scan}_connectivity.json`` graphs) and ``r2r``
(``R2R_{split}.json``). Library commands that read data take explicit paths; only the benchmark
and the tests look here by default.
"""

from __future__ import annotations

import os
from pathlib import Path

DATA_ENV = "COOPVLN_DATA"
"""Environment variable naming a data root with ``matterport/connectivity`` and ``r2r`` beneath it."""

CHECKOUT_DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
"""Where a development checkout finds the real data when ``$COOPVLN_DATA`` is unset: a
``shared/data`` folder beside the checkout (absent for an installed wheel)."""


def real_data_root() -> Path | None:
    """``$COOPVLN_DATA``, else :data:`CHECKOUT_DATA` if it exists, else None."""
    if os.environ.get(DATA_ENV):
        return Path(os.environ[DATA_ENV])
    return CHECKOUT_DATA if CHECKOUT_DATA.is_dir() else None


def real_data_dirs(connectivity_dir=None, r2r_dir=None) -> tuple[Path, Path] | None:
    """The real-data directories: the explicit ones, else those under :func:`real_data_root`.

    None when they do not name existing directories.
    """
    root = real_data_root()
    if connectivity_dir is None and root is not None:
        connectivity_dir = root / "matterport" / "connectivity"
    if r2r_dir is None and root is not None:
        r2r_dir = root / "r2r"
    if connectivity_dir is None or r2r_dir is None:
        return None
    conn, r2r = Path(connectivity_dir), Path(r2r_dir)
    return (conn, r2r) if conn.is_dir() and r2r.is_dir() else None
