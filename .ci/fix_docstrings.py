"""
Rewrite docstrings in place to the ament_pep257 layout (D213 and D413).

``pydocstyle``'s default convention and ament's differ in two layout rules that appear on
almost every numpydoc docstring: ament wants a multi-line summary to start on the second line
(D213) and a blank line after the last section (D413).  This fixes only those two, and leaves a
file untouched unless it still parses to the same AST afterwards.

Usage: ``python .ci/fix_docstrings.py FILE_OR_DIR ...``
"""

import ast
import inspect
import re
import sys
from pathlib import Path
from typing import Iterator, List, Tuple

OPENING = re.compile(r'^(?P<indent>\s*)(?P<prefix>[rRuU]?)(?P<quotes>"""|\'\'\')(?P<rest>.*)$',
                     re.DOTALL)
UNDERLINE = re.compile(r'^\s*-{3,}\s*$')


def _docstring_spans(tree: ast.AST) -> Iterator[Tuple[int, int]]:
    """Yield (first, last) 0-based line numbers of every multi-line docstring."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if (body and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)
                    and body[0].end_lineno > body[0].lineno):
                yield body[0].lineno - 1, body[0].end_lineno - 1


def _fix_span(lines: List[str], first: int, last: int) -> None:
    closing = lines[last]
    opening = OPENING.match(lines[first])
    if opening is None or closing.strip() not in ('"""', "'''"):
        return
    has_section = any(UNDERLINE.match(line) and lines[i - 1].strip()
                      for i, line in enumerate(lines[first + 1:last], start=first + 1))
    if has_section and lines[last - 1].strip():
        lines.insert(last, '\n')
    rest = opening['rest']
    if rest.strip():
        indent = closing[:len(closing) - len(closing.lstrip())]
        lines[first] = f"{opening['indent']}{opening['prefix']}{opening['quotes']}\n"
        lines.insert(first + 1, indent + rest.lstrip())


def fix_source(text: str) -> str:
    """Return ``text`` with its multi-line docstrings in the ament layout."""
    lines = text.splitlines(keepends=True)
    for first, last in sorted(_docstring_spans(ast.parse(text)), reverse=True):
        _fix_span(lines, first, last)
    return ''.join(lines)


def _normalized(text: str) -> str:
    """Return the AST dump of ``text`` with docstrings reduced to their cleaned-up text."""
    tree = ast.parse(text)
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            node.value = inspect.cleandoc(node.value)
    return ast.dump(tree)


def fix_file(path: Path) -> bool:
    """Rewrite ``path`` if its docstrings change; return whether it changed."""
    text = path.read_text()
    fixed = fix_source(text)
    if fixed == text:
        return False
    if _normalized(text) != _normalized(fixed):
        raise ValueError(f'{path}: the rewrite would change more than docstring layout')
    path.write_text(fixed)
    return True


def main(argv: List[str]) -> int:
    """Fix every ``.py`` file named or under a named directory; print the changed ones."""
    for name in argv:
        root = Path(name)
        for path in sorted([root] if root.is_file() else root.rglob('*.py')):
            if fix_file(path):
                print(path)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
