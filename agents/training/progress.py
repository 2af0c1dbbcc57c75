"""Progress of a training phase: a bar on a terminal, one line per unit of work in a log.

A tqdm bar redraws one line with carriage returns, which is what a person at a terminal
wants and what a log file cannot hold; hiding it when stderr is not a terminal left
``coopvln train`` silent for minutes in a job log. So off a terminal the same progress is
written as plain lines (every ``every`` units and at the end of the phase), each with the
elapsed and the estimated remaining time::

    phase 1: 20/150 updates, elapsed 0:00:09, remaining ~0:01:02, loss 1.295
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO

from tqdm.auto import tqdm


def format_seconds(seconds: float) -> str:
    """``H:MM:SS`` (the width tqdm uses), rounded down to the second."""
    s = max(int(seconds), 0)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """Progress over ``total`` units of one phase (updates, batches, epochs).

    Args:
        total: units of the phase.
        desc: what is counted, e.g. ``"phase 1"``.
        unit: the unit's name in the lines (plural adds an "s").
        every: a line every this many units off a terminal (and always at the last one).
        initial: units already done (a resumed phase); the remaining time is estimated from
            the units done since this object was made.
        enabled: False writes nothing (e.g. a benchmark that reports per cell).
        stream: where to write (default ``sys.stderr``, looked up when the object is made).
    """

    def __init__(
        self,
        total: int,
        desc: str,
        *,
        unit: str = "update",
        every: int = 1,
        initial: int = 0,
        enabled: bool = True,
        stream: TextIO | None = None,
    ):
        self.total, self.desc, self.unit = int(total), desc, unit
        self.every = max(int(every), 1)
        self.done = self.initial = int(initial)
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.start = time.perf_counter()
        self.postfix: dict[str, Any] = {}
        self._last_line = -1
        self._bar = None
        if enabled and _is_terminal(self.stream):
            self._bar = tqdm(total=total, desc=desc, initial=initial, leave=False, file=self.stream)

    def update(self, n: int = 1, **postfix: Any) -> None:
        """``n`` more units done; ``postfix`` (e.g. ``loss=1.3``) is shown from now on."""
        self.done += n
        self.postfix.update(postfix)
        if self._bar is not None:
            if postfix:
                self._bar.set_postfix({k: _short(v) for k, v in self.postfix.items()}, refresh=False)
            self._bar.update(n)
        elif self.enabled and (self.done % self.every == 0 or self.done >= self.total):
            self._write_line()

    def close(self) -> None:
        """End of the phase: the bar goes; a log gets its final line if it has none yet."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.enabled and self._last_line != self.done:
            self._write_line()

    def line(self) -> str:
        """The progress line as it stands (what a log receives)."""
        elapsed = time.perf_counter() - self.start
        ran = self.done - self.initial
        if self.done >= self.total:
            remaining = "done"
        elif ran > 0:
            remaining = f"remaining ~{format_seconds(elapsed / ran * (self.total - self.done))}"
        else:
            remaining = "remaining ?"
        extra = "".join(f", {k} {_short(v)}" for k, v in self.postfix.items())
        return f"{self.desc}: {self.done}/{self.total} {_plural(self.unit, self.total)}, elapsed {format_seconds(elapsed)}, {remaining}{extra}"

    def _write_line(self) -> None:
        self.stream.write(self.line() + "\n")
        self.stream.flush()
        self._last_line = self.done

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _is_terminal(stream: TextIO) -> bool:
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def _plural(unit: str, count: int) -> str:
    if count == 1:
        return unit
    return unit + ("es" if unit.endswith(("s", "x", "sh", "tch")) else "s")


def _short(value: Any) -> str:
    return f"{value:.3f}" if isinstance(value, float) else str(value)
