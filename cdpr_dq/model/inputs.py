"""
What every input passes: sane ranges of numbers, bounded quoting, reading YAML files.

Files, node parameters, messages and command-line options all pass through these bounds, so
that a number far outside anything a cable robot can mean (a 1e200 m waypoint, a 1e300 s
time) is refused with a reason instead of overflowing later in the solver or the writer.  The
bounds are generous: a cable robot spans metres to a few hundred metres and moves for
minutes to hours.  :func:`quoted` keeps error messages short whatever the input holds, and
:func:`read_yaml` turns every way a file can fail to parse into one line.
"""

from __future__ import annotations

import os
import reprlib
from typing import Any

import yaml

MAX_DISTANCE = 1e4
"""Largest coordinate, anchor, offset or cable length, m (10 km)."""
MAX_TIME = 1e6
"""Largest waypoint time, s (about 11.6 days; int64 nanosecond stamps end at 9.2e9 s)."""
MIN_TIME_STEP = 1e-6
"""Smallest step between two waypoint times, s."""
CHARACTERISTIC_LENGTH_RANGE = (1e-6, 1e3)
"""Inclusive range of ``characteristic_length`` (eq. 11), m."""
MAX_MASS = 1e6
"""Largest platform mass or actuator inertia entry, kg."""
MAX_INERTIA = 1e9
"""Largest platform inertia entry, kg·m²."""
MAX_ACCELERATION = 1e3
"""Largest gravity component, m/s²."""
MAX_PULLEY_RADIUS = 10.0
"""Largest pulley radius, m."""
MAX_POSITION_SCALE = 1e3
"""Largest metres of cable per unit of a winch reading."""
MIN_POSITION_SCALE = 1e-9
"""Smallest magnitude of a position scale (0 would make every length 0)."""
MAX_STIFFNESS = 1e12
"""Largest cable stiffness E·A, N (a 1 m² steel bar is 2e11 N)."""
MAX_RATE = 1e4
"""Largest sample or setpoint rate, Hz (the nodes' ``rate`` parameters end there too)."""
MAX_SAMPLES = 2_000_000
"""Most samples one ``cdpr-dq simulate`` run holds in memory (2.3 GB with 8 cables: 0.69 GB
measured for 600,000)."""

_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = 60
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 8
_REPR.maxlevel = 3


def shortened(text: str) -> str:
    """Return ``text``, or its two ends around ``...`` if it is longer than 60 characters."""
    return text if len(text) <= 60 else f'{text[:28]}...{text[-28:]}'


QUOTE_LENGTH = 120
"""Longest quoted value in an error message, characters."""


def quoted(value: Any) -> str:
    """
    Return ``repr(value)`` cut to at most QUOTE_LENGTH characters (``...`` marks cuts).

    Costs time in the length shown, not in the size of ``value``, so a 10 MB string in a
    file gives a short message quickly.
    """
    text = _REPR.repr(value)
    return text if len(text) <= QUOTE_LENGTH else text[:QUOTE_LENGTH - 3] + '...'


def quoted_names(names: list) -> str:
    """Return the first 8 of ``names`` quoted and comma-separated, and how many more there are."""
    more = f' and {len(names) - 8} more' if len(names) > 8 else ''
    return ', '.join(quoted(name) for name in names[:8]) + more


def read_yaml(path: str | os.PathLike) -> Any:
    """
    Return the parsed YAML document of the file at ``path`` (safe loader).

    Raises
    ------
    ValueError
        With a one-line reason (without the path, which the caller adds): the file cannot
        be read, is not UTF-8 text, is not YAML, or holds what Python cannot build (an
        integer of more than 4300 digits, nesting deeper than the interpreter's stack).

    """
    try:
        with open(path, encoding='utf-8') as stream:
            return yaml.safe_load(stream)
    except OSError as error:
        raise ValueError(f'cannot read file: {error.strerror}') from None
    except UnicodeDecodeError as error:
        raise ValueError(f'not UTF-8 text (found byte {error.object[error.start]:#04x})') \
            from None
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark
        where = '' if mark is None else f' at line {mark.line + 1}, column {mark.column + 1}'
        context = f'{error.context}: ' if error.context else ''
        raise ValueError(f'invalid YAML: {context}{error.problem}{where}') from None
    except yaml.YAMLError as error:
        raise ValueError(f'invalid YAML: {str(error).splitlines()[0]}') from None
    except RecursionError:
        raise ValueError('invalid YAML: nested too deeply') from None
    except ValueError as error:
        # int() refuses more than 4300 digits; the reason comes before the first colon.
        raise ValueError(f'invalid YAML: {str(error).split(":")[0]}') from None
