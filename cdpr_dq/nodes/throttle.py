"""
Wall-clock throttles of the nodes: log lines per key, and a publishing rate limit.

rclpy's ``throttle_duration_sec`` throttles per call site, so one warning line for every drop
reason would let a frequent reason hide a rare one; :class:`KeyedThrottle` keeps the time of
the last line of each key apart and counts the lines it held back.  :class:`RateLimit` spaces
events (RViz marker messages) to a rate, whatever the rate of the messages that cause them.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Callable, Dict, Hashable, Optional


class KeyedThrottle:
    """At most one line per key every ``period_s`` seconds."""

    def __init__(self, period_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        """Throttle to one line per key per ``period_s`` s of ``clock`` (monotonic, s)."""
        self.period_s = period_s
        self._clock = clock
        self._last: Dict[Hashable, float] = {}
        self._held: Counter = Counter()

    def admit(self, key: Hashable) -> Optional[int]:
        """
        Return None to hold a line of ``key`` back, else how many were held since the last.

        The first line of a key always passes.
        """
        now = self._clock()
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            self._held[key] += 1
            return None
        self._last[key] = now
        return self._held.pop(key, 0)


class RateLimit:
    """True at most ``rate_hz`` times a second of ``clock`` (monotonic, s), on average."""

    def __init__(self, rate_hz: float, clock: Callable[[], float] = time.monotonic) -> None:
        """Allow one event every 1/``rate_hz`` s; the first one at once."""
        self.period_s = 1.0 / rate_hz
        self._clock = clock
        self._next = -float('inf')

    def ready(self) -> bool:
        """Return whether an event is due now (and if so, count it)."""
        now = self._clock()
        if now < self._next:
            return False
        # Keep the cadence while on schedule; after a pause, start a new one from now.
        behind = now - self._next >= self.period_s
        self._next = now + self.period_s if behind else self._next + self.period_s
        return True
