"""A one-line progress display for a terminal, fed by a stage's progress callback."""

from __future__ import annotations

import shutil
import time


class TerminalProgress:
    """Callable ``progress(fraction, message)`` that redraws one status line.

    Parameters
    ----------
    stream : text stream
        Where to draw (stderr, a terminal).
    min_interval : float
        Seconds between redraws; a change of message redraws at once.
    """

    def __init__(self, stream, *, min_interval: float = 0.1):
        self.stream = stream
        self.min_interval = min_interval
        self._last_time = 0.0
        self._last_message = None
        self._drawn = False

    def __call__(self, fraction: float, message: str) -> None:
        now = time.monotonic()
        if message == self._last_message and now - self._last_time < self.min_interval:
            return
        self._last_time, self._last_message = now, message
        fraction = min(max(float(fraction), 0.0), 1.0)
        width = shutil.get_terminal_size((80, 20)).columns - 1
        filled = int(round(20 * fraction))
        line = f"[{'#' * filled}{'.' * (20 - filled)}] {100 * fraction:3.0f}% {message}"
        self.stream.write("\r" + line[:width].ljust(width))
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        """Clear the status line."""
        if self._drawn:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._drawn = False
