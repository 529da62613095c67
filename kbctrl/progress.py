"""A one-line progress bar on stderr, drawn only when stderr is a terminal."""
from __future__ import annotations

import sys
import time


class ProgressBar:
    """``show(fraction, text)`` redraws the line (at most every ``interval_s``); ``close()`` ends it."""

    def __init__(self, enabled: bool = True, width: int = 30, interval_s: float = 0.1):
        self.enabled = enabled and sys.stderr.isatty()
        self.width = width
        self.interval_s = interval_s
        self._last = -float("inf")

    def show(self, fraction: float, text: str, force: bool = False) -> None:
        if not self.enabled or (not force and time.monotonic() - self._last < self.interval_s):
            return
        self._last = time.monotonic()
        bar = "#" * int(self.width * min(max(fraction, 0.0), 1.0))
        sys.stderr.write(f"\r[{bar:<{self.width}}] {text}")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
