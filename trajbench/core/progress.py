"""Progress you can follow in a log file: one plain line per event, with elapsed time and ETA.

On a terminal the commands draw Rich progress bars. When the output is not a terminal
(a file, a pipe, a cluster's log) a bar only prints its last state when it ends, so a
long sweep would run blind; there the commands print one line per event instead
(:class:`ProgressLog`): a run's start and end, each evaluation, each shard::

    train run_s0 20/40 steps: train loss 48.84 (elapsed 0:00:19, ETA 0:00:19)

ETA = elapsed / done x (total - done): the mean time per finished unit times the units
left (shown once at least one unit is done). No Rich markup: the text is printed as is.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import IO


def is_terminal(stream: IO[str] | None = None) -> bool:
    """Whether ``stream`` (default: stderr, where progress goes) is an interactive terminal."""
    stream = stream if stream is not None else sys.stderr
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty()) if isatty is not None else False
    except ValueError:  # a closed stream
        return False


def clock_text(seconds: float) -> str:
    """``H:MM:SS`` of a non-negative number of seconds (rounded down)."""
    whole = max(int(seconds), 0)
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}"


class ProgressLog:
    """Plain progress lines for ``what`` out of ``total`` units (None: unknown total).

    :meth:`line` prints ``<what> <done>/<total> <unit>: <text> (elapsed, ETA)`` and
    flushes, so each line reaches a log file as it happens. Disabled (``enabled=False``)
    it prints nothing.
    """

    def __init__(
        self,
        what: str,
        total: int | None = None,
        unit: str = "",
        enabled: bool = True,
        stream: IO[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
        done: int = 0,
    ) -> None:
        self.what = what
        self.total = total
        self.unit = unit
        self.enabled = enabled
        self.stream = stream
        self.clock = clock
        self.started = clock()
        self.first_done = done  # units done before this process started (a resumed run)

    def eta_seconds(self, done: int) -> float | None:
        """Seconds left at the mean pace so far (None: nothing done yet or no total)."""
        fresh = done - self.first_done
        if self.total is None or fresh <= 0:
            return None
        return (self.clock() - self.started) / fresh * max(self.total - done, 0)

    def line(self, text: str, done: int | None = None) -> None:
        """Print one progress line (``done``: units finished, for the count and the ETA)."""
        if not self.enabled:
            return
        elapsed = self.clock() - self.started
        count = ""
        if done is not None:
            count = f" {done}/{self.total}" if self.total is not None else f" {done}"
            count += f" {self.unit}" if self.unit else ""
        timing = f"elapsed {clock_text(elapsed)}"
        eta = self.eta_seconds(done) if done is not None else None
        if eta is not None:
            timing += f", ETA {clock_text(eta)}"
        stream = self.stream if self.stream is not None else sys.stderr
        stream.write(f"{self.what}{count}: {text} ({timing})\n")
        stream.flush()
