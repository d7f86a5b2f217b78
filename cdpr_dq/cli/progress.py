"""A progress bar on stderr, drawn only when stderr is a terminal."""

from __future__ import annotations

import sys
import time
from typing import Optional, TextIO

from cdpr_dq.cli.termination import raise_if_terminated

WIDTH = 30
MIN_INTERVAL_S = 0.1


class Progress:
    """
    Draw ``label [#####-----] done/total`` on one terminal line, redrawn at most 10 times/s.

    Parameters
    ----------
    total : int
        Number of items the bar goes up to.
    label : str
        Text before the bar.
    stream : file, optional
        Where to draw (default stderr); nothing is drawn unless it is a TTY.

    """

    def __init__(self, total: int, label: str, stream: Optional[TextIO] = None) -> None:
        """Start at zero; draw only on a terminal."""
        self.stream = sys.stderr if stream is None else stream
        self.total = max(int(total), 1)
        self.label = label
        self.done = 0
        self.enabled = bool(getattr(self.stream, 'isatty', lambda: False)())
        self._drawn = 0.0

    def update(self, count: int = 1) -> None:
        """Advance by ``count`` items."""
        self.set(self.done + count, self.total)

    def set(self, done: int, total: int) -> None:
        """Show ``done`` of ``total`` items (for work whose total is known only once begun)."""
        raise_if_terminated()
        self.total = max(int(total), 1)
        self.done = min(int(done), self.total)
        now = time.monotonic()
        if self.enabled and (now - self._drawn >= MIN_INTERVAL_S or self.done == self.total):
            self._drawn = now
            filled = WIDTH * self.done // self.total
            self.stream.write(f'\r{self.label} [{"#" * filled}{"-" * (WIDTH - filled)}] '
                              f'{self.done}/{self.total}')
            self.stream.flush()

    def close(self) -> None:
        """Finish the line (erase the bar)."""
        if self.enabled:
            self.stream.write('\r\033[K')
            self.stream.flush()

    def __enter__(self) -> 'Progress':
        """Return the bar."""
        return self

    def __exit__(self, *exc_info) -> None:
        """Erase the bar."""
        self.close()
