"""Progress on a terminal for long commands (an adapter: it owns the clock and a thread).

:class:`WorkMeter` draws one line on stderr, ``plan: 812,000 expansions, 160,000/s, 5.1 s``,
refreshed a few times a second, and erases it when the work is done.  It draws only when
stderr is a terminal (nothing at all in pipes, logs and tests) unless ``enabled`` says
otherwise.  The planning core never sees the clock: it hands the meter a *probe* (a function
returning the work done so far, see ``ExactPlanner.plan(progress=...)``) or the command calls
:meth:`WorkMeter.update` between units of work (episodes, events).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import IO


def is_terminal(stream: IO[str]) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


class WorkMeter:
    """``with WorkMeter("plan", "expansions") as m: ... m.watch(probe) or m.update(done)``."""

    def __init__(
        self,
        label: str,
        unit: str,
        *,
        total: int | None = None,
        stream: IO[str] | None = None,
        enabled: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
        interval: float = 0.25,
    ) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.enabled = is_terminal(self.stream) if enabled is None else enabled
        self.label = label
        self.unit = unit
        self.total = total
        self.clock = clock
        self.interval = interval
        self._start = clock()
        self._done = 0
        self._probe: Callable[[], int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._width = 0

    # -- feeding it
    def watch(self, probe: Callable[[], int]) -> None:
        """Read ``probe()`` (work done so far) from a background thread until the meter closes."""
        self._probe = probe

    def update(self, done: int) -> None:
        """Work done so far, from the working thread (the meter's thread draws it)."""
        self._done = done

    # -- drawing
    def line(self) -> str:
        elapsed = max(self.clock() - self._start, 0.0)
        done = self._probe() if self._probe is not None else self._done
        parts = [f"{self.label}:"]
        if done or self._probe is not None:
            of = f" of {self.total:,}" if self.total else ""
            parts.append(f"{done:,}{of} {self.unit},")
            if elapsed > 0:
                parts.append(f"{done / elapsed:,.0f}/s,")
        parts.append(f"{elapsed:.1f} s")
        return " ".join(parts)

    def _draw(self) -> None:
        text = self.line()
        pad = " " * max(self._width - len(text), 0)
        self._width = len(text)
        try:
            self.stream.write(f"\r{text}{pad}")
            self.stream.flush()
        except (OSError, ValueError):
            self.enabled = False

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self._draw()

    def __enter__(self) -> WorkMeter:
        if self.enabled:
            self._start = self.clock()
            self._thread = threading.Thread(target=self._run, name=f"progress-{self.label}", daemon=True)
            self._thread.start()
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        """Stop drawing and erase the line."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self.enabled and self._width:
            try:
                self.stream.write("\r" + " " * self._width + "\r")
                self.stream.flush()
            except (OSError, ValueError):
                pass
            self._width = 0
