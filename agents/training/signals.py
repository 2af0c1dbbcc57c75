"""SIGTERM and SIGINT during training: finish the update, save a checkpoint, then stop.

A scheduler's SIGTERM (or a Ctrl-C) should cost at most one update, not ``checkpoint_every``.
The handlers only record the signal; the training loop asks :func:`stop_requested` between
updates and raises :class:`~agents.training.errors.TrainingInterrupted` once it has saved. A
second signal of the same kind interrupts at once (the default behaviour), for a loop that
never reaches a check.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from agents.training.errors import TrainingInterrupted

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)

_received: list[int] = []


def stop_requested() -> int | None:
    """The signal number received since :func:`stop_on_signals` began, or None."""
    return _received[0] if _received else None


def interrupted(where: str) -> TrainingInterrupted:
    """The exception to raise after saving at ``where`` (what was saved, for the message)."""
    signum = stop_requested() or signal.SIGINT
    name = signal.Signals(signum).name
    return TrainingInterrupted(f"stopped by {name}: {where}; run the same command to resume", signum)


def _handle(signum: int, frame: object) -> None:
    if _received:  # the second one: do not wait for the loop
        raise TrainingInterrupted(f"stopped by a second {signal.Signals(signum).name}", signum)
    _received.append(signum)


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """Record SIGTERM/SIGINT instead of dying, for the duration (main thread only, else a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _handle) for s in STOP_SIGNALS}
    _received.clear()
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        _received.clear()
