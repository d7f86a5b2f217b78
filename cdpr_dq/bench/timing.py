"""Wall-clock timing shared by the benchmarks: the median of repeated runs."""

from __future__ import annotations

import statistics
import time
from typing import Callable


def median_seconds(call: Callable[[], object], repeat: int) -> float:
    """Return the median wall-clock time of ``repeat`` calls of ``call``, s (perf_counter)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return statistics.median(times)
