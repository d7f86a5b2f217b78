"""
The ROS 2 linters (ament_flake8, ament_pep257) on the whole package, as ``colcon test`` runs them.

Each test also checks that the linter looked at every Python file of the package, so that a
configuration mistake cannot turn it into a test that passes on nothing.  ament's docstring
convention differs from plain pydocstyle's in two layout rules (D213: a multi-line summary starts
on the second line; D413: a blank line after the last section); ``.ci/fix_docstrings.py FILE``
rewrites a file to that layout.
"""

import re
from pathlib import Path

import pytest

LINTED = ('setup.py', 'cdpr_dq', 'test')


def _python_files(repo_root: Path) -> set:
    """Return the package's .py files relative to ``repo_root``, as the ament linters see them."""
    files = set()
    for name in LINTED:
        path = repo_root / name
        if path.is_file():
            files.add(name)
            continue
        for found in path.rglob('*.py'):
            relative = found.relative_to(repo_root)
            # Both linters skip directories whose names start with '.' or '_' (__pycache__).
            if not any(part.startswith(('.', '_')) for part in relative.parts[:-1]):
                files.add(str(relative))
    return files


@pytest.mark.linter
def test_flake8(repo_root: Path, monkeypatch, capsys):
    from ament_flake8.main import main_with_errors
    monkeypatch.chdir(repo_root)
    rc, errors = main_with_errors(argv=list(LINTED))
    checked = set(re.findall(r'^\* (.+\.py)$', capsys.readouterr().out, flags=re.MULTILINE))
    assert checked == _python_files(repo_root)
    assert rc == 0, f'{len(errors)} flake8 errors:\n' + '\n'.join(errors)


@pytest.mark.linter
def test_pep257(repo_root: Path, monkeypatch, capsys):
    from ament_pep257.main import main
    monkeypatch.chdir(repo_root)
    rc = main(argv=list(LINTED))
    captured = capsys.readouterr()
    checked = {line[len('checking '):] for line in captured.out.splitlines()
               if line.startswith('checking ')}
    assert checked == _python_files(repo_root)
    assert rc == 0, 'pep257 errors:\n' + captured.err
