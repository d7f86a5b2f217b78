"""
argparse ``type`` callables that accept a number only within its sane range.

argparse reports a refused value as a usage error naming the option (exit 2), e.g.
``cdpr-dq simulate: error: argument --rate: must be a number in (0, 10000], got '1e7'``.
"""

from __future__ import annotations

import argparse
import math
from typing import Callable

from cdpr_dq.model.inputs import shortened


def number(low: float, high: float, low_open: bool = False) -> Callable[[str], float]:
    """Return a type accepting finite numbers in [low, high], or (low, high] if ``low_open``."""
    interval = f'{"(" if low_open else "["}{low:g}, {high:g}]'

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (low < value <= high if low_open else low <= value <= high):
            raise argparse.ArgumentTypeError(f'must be a number in {interval}, '
                                             f'got {shortened(repr(text))}')
        return value
    return parse


def integer(low: int, high: int) -> Callable[[str], int]:
    """Return a type accepting integers in [low, high]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or not low <= value <= high:
            raise argparse.ArgumentTypeError(f'must be an integer in [{low}, {high}], '
                                             f'got {shortened(repr(text))}')
        return value
    return parse
