"""A plain progress bar on stderr for long files (no dependency): bytes read of the total."""

from __future__ import annotations

import sys
import time
from typing import IO

MIN_BYTES = 8 << 20
"""Below this, a file reads in well under a second: no bar unless asked for."""


class ProgressBar:
    """``bar(done_bytes)``; drawn at most 10 times a second, erased by :meth:`close`.

    ``enabled`` None: drawn when ``stream`` is a terminal and ``total`` >= :data:`MIN_BYTES`."""

    def __init__(
        self, total: int, label: str, *, stream: IO[str] | None = None, enabled: bool | None = None
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.total = max(total, 1)
        self.label = label
        if enabled is None:
            enabled = total >= MIN_BYTES and _isatty(self.stream)
        self.enabled = enabled
        self._start = time.monotonic()
        self._last = 0.0
        self._drawn = False

    def __call__(self, done: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.1 and done < self.total:
            return
        self._last = now
        frac = min(done / self.total, 1.0)
        width = 30
        fill = int(frac * width)
        rate = done / max(now - self._start, 1e-9) / 1e6
        self.stream.write(
            f"\r{self.label} [{'#' * fill}{'.' * (width - fill)}] {frac * 100:5.1f}%"
            f" {done / 1e6:.1f}/{self.total / 1e6:.1f} MB {rate:.1f} MB/s"
        )
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False


def _isatty(stream: IO[str]) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
