"""Wall-clock timing shared by the benchmarks: the median of repeated runs, no GC pauses."""

from __future__ import annotations

import gc
import statistics
import time
from contextlib import contextmanager
from typing import Callable, Iterator


def median_seconds(call: Callable[[], object], repeat: int) -> float:
    """Return the median wall-clock time of ``repeat`` calls of ``call``, s (perf_counter)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


@contextmanager
def no_gc() -> Iterator[None]:
    """Pause the garbage collector, so that its pauses do not land in one solver's timings."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
