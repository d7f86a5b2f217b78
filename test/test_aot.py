"""
The per-message kernel compiled ahead of time (cdpr_dq.kernel.aot).

Built and current, and the JIT where it is not.

That its results equal the JIT's bit for bit is tested with the estimator
(test_estimator.py); that a colcon build installs it, in test_package.py.
"""

import importlib
import os

import pytest

from cdpr_dq.kernel import aot
from cdpr_dq.kernel import estimation as kernel_estimation


def test_the_install_has_the_kernel_compiled_from_its_own_sources():
    """The package build compiled the kernel (pip install, as .ci/run does) from these sources."""
    if os.environ.get(aot.SWITCH) == '0':
        pytest.skip(f'{aot.SWITCH}=0: the JIT kernel is asked for')
    status, module = aot.compiled_status()
    assert status == 'compiled', (
        f'{aot.MODULE}: {status}; the build prints why (look for "cdpr_dq:" in the pip or '
        'colcon output), a rebuild compiles it again')
    assert module.sources_digest() == aot.sources_digest()
    assert aot.per_message_kernel() == ('compiled', module.estimate_message)


def test_the_digest_covers_the_kernel_sources_but_the_build_module(tmp_path, monkeypatch):
    """Any change to a compiled source changes the digest; aot.py itself does not count."""
    for name in ('estimation.py', 'solver.py', 'aot.py'):
        (tmp_path / name).write_text(f'# {name}\n')
    monkeypatch.setattr(aot, '_KERNEL', tmp_path)
    digest = aot.sources_digest()
    (tmp_path / 'aot.py').write_text('# another build\n')
    assert aot.sources_digest() == digest
    (tmp_path / 'solver.py').write_text('# solver.py \n')
    assert aot.sources_digest() != digest
    (tmp_path / 'solver.py').write_text('# solver.py\n')
    assert aot.sources_digest() == digest
    (tmp_path / 'solver.py').rename(tmp_path / 'solver2.py')
    assert aot.sources_digest() != digest


def test_stale_build_warns_and_falls_back_to_the_jit(monkeypatch):
    """Sources edited after the build: the compiled code is not theirs, so the JIT runs."""
    status, module = aot.compiled_status()
    if module is None:
        pytest.skip(f'no kernel compiled ahead of time ({status})')
    monkeypatch.setattr(aot, 'sources_digest', lambda: module.sources_digest() + 1)
    assert aot.compiled_status() == ('stale', None)
    with pytest.warns(RuntimeWarning, match='other kernel sources'):
        assert aot.per_message_kernel() == ('stale', kernel_estimation.estimate_message)


def test_missing_build_and_the_switch_fall_back_to_the_jit(monkeypatch):
    """No extension (a build without a compiler) or CDPR_DQ_AOT=0: the JIT, silently."""
    real_import = importlib.import_module

    def no_extension(name, *args):
        if name == aot.MODULE:
            raise ModuleNotFoundError(name)
        return real_import(name, *args)

    monkeypatch.setattr(importlib, 'import_module', no_extension)
    assert aot.per_message_kernel() == ('not built', kernel_estimation.estimate_message)
    monkeypatch.setattr(importlib, 'import_module', real_import)
    monkeypatch.setenv(aot.SWITCH, '0')
    assert aot.per_message_kernel() == ('disabled', kernel_estimation.estimate_message)
    assert set(aot.DESCRIPTIONS) == {'compiled', 'not built', 'stale', 'disabled'}
