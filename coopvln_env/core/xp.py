"""The few array operations the step is written in, for numpy (here) and for torch (in torch_core).

Both cores run one transition (:class:`~coopvln_env.core.vector_env.VectorCoopVLN`'s
``_advance``, ``_start``, ``_may_talk``, ``_partner_rows``, ``_deliver_tokens``, ``_observe``,
``_infos``) over ``core.xp``, an object with the operations below. Where the Python array API standard has an operation, it has that name and
meaning (``take`` along axis 0, ``where``, ``repeat``, ``astype``, ``zeros``, ``ones``, ``arange``,
``any``, ``minimum``); numpy implements most of the standard as is, torch under other names and
with other promotion rules (``index_select``, ``repeat_interleave``, ``clamp``; ``torch.where``
and ``scalar * bool_tensor`` give float32 where numpy gives float64), which is why the core does
not call either library directly. :data:`NUMPY` is the numpy adapter; the torch one is built in
``coopvln_env.core.torch_core``, which imports torch and which nothing in the package imports at
import time, so this module (and ``import coopvln_env``) stays torch-free.

The remaining operations have no array-API equivalent, and are where a host library and a device
library must differ: ``is_any``, ``if_any``, ``first_true`` and ``mask_rows`` branch on the data
(free on the host; a device core avoids the host read, which would stall the device every step),
and ``hand_out`` (numpy arrays can be made read-only, tensors cannot). The array API's
``array-api-compat`` package is not used: the project does not depend on it, and its torch
``take``/``where`` keep torch's promotion rules, which the bit-for-bit equality needs handled
here anyway.
"""

from __future__ import annotations

import builtins
from collections.abc import Callable
from typing import Any

import numpy as np


def gather(table: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``table[rows]`` along the first axis: fancy indexing is the cheapest on a 1-D table, the
    ``take`` method on a wider one (measured, numpy 2: ~3x at 128 rows of width 9, and with int8
    rows, which fancy indexing first casts)."""
    return table[rows] if table.ndim == 1 else table.take(rows, axis=0)


def frozen(a: np.ndarray) -> np.ndarray:
    """Mark an array that observations share as read-only, so no caller can corrupt the env."""
    a.flags.writeable = False
    return a


class NumpyArrays:
    """The step's array operations in numpy (see the module docstring); the host core's ``xp``."""

    name = "numpy"
    bool = np.dtype(bool)
    int8 = np.dtype(np.int8)
    int64 = np.dtype(np.int64)
    float32 = np.dtype(np.float32)
    float64 = np.dtype(np.float64)

    # --------------------------------------------------------- array API operations
    @staticmethod
    def upload(table: np.ndarray) -> np.ndarray:
        """A numpy look-up table as this library's array (numpy: a read-only view of the table,
        so that rows of it can be handed out as observations without a copy)."""
        view = table.view()
        view.flags.writeable = False
        return view

    @staticmethod
    def asarray(a: Any, dtype: np.dtype) -> np.ndarray:
        return np.asarray(a, dtype=dtype)

    @staticmethod
    def zeros(shape: int | tuple[int, ...], dtype: np.dtype) -> np.ndarray:
        return np.zeros(shape, dtype=dtype)

    @staticmethod
    def ones(shape: int | tuple[int, ...], dtype: np.dtype) -> np.ndarray:
        return np.ones(shape, dtype=dtype)

    @staticmethod
    def arange(n: int) -> np.ndarray:
        return np.arange(n)

    take = staticmethod(gather)
    """``table[rows]`` along the first axis, for ``rows`` of any shape (array API ``take``, axis 0)."""

    @staticmethod
    def where(cond: np.ndarray, a: Any, b: Any) -> np.ndarray:
        return np.where(cond, a, b)

    @staticmethod
    def repeat(a: np.ndarray, n: int) -> np.ndarray:
        """Each element ``n`` times in a row (array API ``repeat``)."""
        return np.repeat(a, n)

    @staticmethod
    def any(a: np.ndarray, axis: int) -> np.ndarray:
        return a.any(axis=axis)

    @staticmethod
    def minimum(a: np.ndarray, high: int) -> np.ndarray:
        return np.minimum(a, high)

    @staticmethod
    def astype(a: np.ndarray, dtype: np.dtype) -> np.ndarray:
        return a.astype(dtype)

    @staticmethod
    def scaled(mask: np.ndarray, factor: float) -> np.ndarray:
        """float64 ``factor`` where ``mask`` is True, else 0 (numpy promotes ``float * bool`` so)."""
        return factor * mask

    @staticmethod
    def copy(a: np.ndarray) -> np.ndarray:
        return a.copy()

    @staticmethod
    def put(a: np.ndarray, index: np.ndarray, values: Any) -> np.ndarray:
        """A copy of ``a`` with ``a[index] = values`` (the core never writes an array it handed out)."""
        out = a.copy()
        out[index] = values
        return out

    @staticmethod
    def as_index(mask: np.ndarray) -> np.ndarray:
        """A bool array as 0/1 row numbers (numpy: a view, no copy)."""
        return mask.view(np.int8)

    @staticmethod
    def tile_last(a: np.ndarray, reps: int) -> np.ndarray:
        """``a`` repeated ``reps`` times along its last axis (``np.tile``)."""
        return a if reps == 1 else np.tile(a, (1,) * (a.ndim - 1) + (reps,))

    @staticmethod
    def to_host(a: np.ndarray) -> np.ndarray:
        return a

    # ------------------------------------------- where a host and a device library differ
    @staticmethod
    def is_any(mask: np.ndarray) -> builtins.bool:
        """Whether any entry is True, as a host bool (on a device: a sync; used on error paths only)."""
        return bool(np.count_nonzero(mask))

    @staticmethod
    def if_any(mask: np.ndarray, then: Callable[[], np.ndarray], otherwise: np.ndarray) -> np.ndarray:
        """``then()`` if any entry of ``mask`` is True, else ``otherwise``: numpy tests on the host and
        skips the work when nothing is True (most steps); a device library computes both and selects."""
        return then() if np.count_nonzero(mask) else otherwise

    @staticmethod
    def first_true(mask: np.ndarray, count: int) -> np.ndarray:
        """The indices of the True entries of a 1-D ``mask``, ascending; ``count`` is how many there
        are (a device library needs it for the result's shape; numpy finds them anyway)."""
        return np.flatnonzero(mask)

    @staticmethod
    def mask_rows(a: np.ndarray, keep: np.ndarray, row: np.ndarray) -> np.ndarray:
        """``a`` (B, W) with the rows where ``keep`` is False replaced by ``row``: numpy writes into
        ``a`` (an array the core filled this step, not yet handed out), and only when some row
        changes; a device library selects out of place."""
        if np.count_nonzero(keep) != keep.size:
            a[~keep] = row
        return a

    frozen = staticmethod(frozen)
    """``a`` marked read-only where the library can (numpy), for arrays every observation shares."""

    @staticmethod
    def hand_out(a: np.ndarray, shape, state: builtins.bool) -> np.ndarray:
        """An info for the caller: a read-only view of ``a`` (``state``: whether ``a`` is the core's
        state, which a device library, without read-only arrays, must then copy)."""
        view = a.reshape(shape)
        view.setflags(write=False)  # cheaper than assigning view.flags.writeable
        return view


NUMPY = NumpyArrays()
"""The numpy core's ``xp``."""
