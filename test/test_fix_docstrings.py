"""``.ci/fix_docstrings.py`` turns pydocstyle-clean docstrings into ament_pep257-clean ones."""

import importlib.util
import textwrap
from pathlib import Path

import pytest

SAMPLE = textwrap.dedent('''\
    """Module summary on the first line.

    More text.
    """


    def function(a):
        """Return a.

        Parameters
        ----------
        a : int
            The value.
        """
        return a


    class Thing:
        r"""Thing summary with a \\\\ backslash.

        Attributes
        ----------
        x : float
            Something.

        """

        def method(self):
            """One line stays as it is."""
''')


@pytest.fixture(scope='module')
def fixer(repo_root: Path):
    """Return the fixer script loaded as a module."""
    spec = importlib.util.spec_from_file_location('fix_docstrings',
                                                  repo_root / '.ci' / 'fix_docstrings.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _pep257_errors(path: Path, monkeypatch, capsys) -> str:
    from ament_pep257.main import main
    monkeypatch.chdir(path.parent)
    main(argv=[path.name])
    return capsys.readouterr().err


def test_sample_fails_ament_pep257_before_and_passes_after(
        fixer, tmp_path, monkeypatch, capsys):
    path = tmp_path / 'sample.py'
    path.write_text(SAMPLE)
    before = _pep257_errors(path, monkeypatch, capsys)
    assert before.count('D213') == 3 and before.count('D413') == 1
    assert fixer.fix_file(path)
    assert _pep257_errors(path, monkeypatch, capsys) == ''


def test_only_docstring_layout_changes_and_fixing_is_idempotent(fixer):
    fixed = fixer.fix_source(SAMPLE)
    assert fixer._normalized(fixed) == fixer._normalized(SAMPLE)
    assert fixed != SAMPLE
    assert fixer.fix_source(fixed) == fixed
    assert '    """One line stays as it is."""\n' in fixed
    assert '    r"""\n    Thing summary' in fixed


def test_a_clean_file_is_left_alone(fixer, tmp_path):
    path = tmp_path / 'clean.py'
    path.write_text(fixer.fix_source(SAMPLE))
    stamp = path.stat().st_mtime_ns
    assert not fixer.fix_file(path)
    assert path.stat().st_mtime_ns == stamp
