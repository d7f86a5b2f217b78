"""
Print benchmark results: an aligned table for people, JSON for machines.

A result is a mapping whose values are scalars or lists of scalars (one ``name  value`` line
each), mappings (a titled section), lists of mappings (a table whose columns are the union of
the row keys, in order of first appearance) or mappings of mappings (a table with one row per
key).  Floats are shown with four significant digits in the table and unrounded in JSON; numpy
scalars and arrays are accepted (anything with ``tolist()``); NaN and infinities become ``null``
in JSON, which has no spelling for them.
"""

import json
import math
import sys
from typing import Any, Dict, List, Mapping, Optional, Sequence, TextIO

INDENT = '  '


def print_results(results: Mapping[str, Any], as_json: bool,
                  stream: Optional[TextIO] = None) -> None:
    """Write ``results`` to ``stream`` (default stdout) as JSON or as aligned text tables."""
    stream = sys.stdout if stream is None else stream
    if as_json:
        stream.write(to_json(results) + '\n')
    else:
        stream.write('\n'.join(format_results(results)) + '\n')
    stream.flush()


def check_target(measured: float, target: float, kind: str) -> Dict[str, Any]:
    """Return a target row: the measured value, ``'<= target'`` or ``'>= target'``, and pass."""
    met = measured <= target if kind == 'max' else measured >= target
    return {'measured': measured, 'target': ('<= ' if kind == 'max' else '>= ') + f'{target:g}',
            'pass': bool(met)}


def to_json(results: Mapping[str, Any]) -> str:
    """Return ``results`` as strict JSON: numpy values made plain, NaN and infinities null."""
    return json.dumps(_json_safe(_python(results)), indent=2, allow_nan=False)


def format_results(results: Mapping[str, Any], level: int = 0) -> List[str]:
    """Return the lines of the human-readable rendering of ``results``."""
    results = _python(results)
    prefix = INDENT * level
    lines: List[str] = []
    lines += _key_values([(key, value) for key, value in results.items() if _is_line(value)],
                         prefix)
    for key, value in results.items():
        if _is_line(value):
            continue
        lines.append(f'{prefix}{key}:')
        if isinstance(value, list):
            lines += _table(value, prefix + INDENT)
        elif all(isinstance(row, dict) and all(map(_is_line, row.values()))
                 for row in value.values()):
            lines += _table([{'name': name, **row} for name, row in value.items()],
                            prefix + INDENT)
        else:
            lines += format_results(value, level + 1)
    return lines


def format_value(value: Any) -> str:
    """Return ``value`` as table text: floats to four significant digits."""
    value = _python(value)
    if isinstance(value, float):
        return f'{value:.4g}'
    if isinstance(value, list):
        return '[' + ', '.join(format_value(item) for item in value) + ']'
    return str(value)


def _python(value: Any) -> Any:
    if hasattr(value, 'tolist'):
        value = value.tolist()
    if isinstance(value, Mapping):
        return {str(key): _python(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_python(item) for item in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_json_safe(item) for item in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _is_line(value: Any) -> bool:
    """Tell whether ``value`` prints on one line: a scalar, or a list of scalars."""
    if isinstance(value, list):
        return not value or not all(isinstance(item, dict) for item in value)
    return not isinstance(value, dict) or not value


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _key_values(items: Sequence, prefix: str) -> List[str]:
    if not items:
        return []
    width = max(len(key) for key, _ in items)
    return [f'{prefix}{key:<{width}}  {format_value(value)}'.rstrip() for key, value in items]


def _table(rows: Sequence[Mapping[str, Any]], prefix: str) -> List[str]:
    columns = list(dict.fromkeys(key for row in rows for key in row))
    numeric = [all(_is_number(row.get(column)) for row in rows if column in row)
               for column in columns]
    cells = [[format_value(row[column]) if column in row else '' for column in columns]
             for row in rows]
    widths = [max(len(text) for text in column) for column in zip(columns, *cells)]

    def join(texts: Sequence[str]) -> str:
        # Numbers right-aligned so their magnitudes line up; text left-aligned.
        return '  '.join(text.rjust(width) if right else text.ljust(width)
                         for text, width, right in zip(texts, widths, numeric)).rstrip()

    return [prefix + join(columns), prefix + join(['-' * width for width in widths])] + [
        prefix + join(row) for row in cells]
