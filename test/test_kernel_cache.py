"""
The compiled kernel's disk cache: read-only installs, processes starting together, edits.

Each test copies the package to a temporary directory with no cached machine code, so that
what it measures is a fresh install's first start.
"""

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / 'cdpr_dq'

# Every gufunc of the algebra (as a node's start-up), one of them used, and one pose's cable
# lengths through the kernel (CableRobot.lengths); prints the first length.
PROBE = '''
import sys
import numpy as np
from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.model.robot import CableRobot
dq.prepare()
robot = CableRobot.from_yaml(sys.argv[1])
points = dq.transform_points(dq.IDENTITY, robot.platform_anchors)
print(repr(float(robot.lengths(dq.from_translation(np.array([0.0, 0.0, 1.0])))[0])))
'''


def fresh_copy(directory: Path) -> Path:
    """Copy the package, without any cache, under ``directory``; return the import root."""
    root = directory / 'site'
    shutil.copytree(PACKAGE, root / 'cdpr_dq', ignore=shutil.ignore_patterns('__pycache__'))
    return root


def run_probe(root: Path, config_dir: Path, env: dict, prefix=()) -> subprocess.Popen:
    # Run from the copy's directory: the working directory comes first on sys.path.
    env = dict(env, PYTHONPATH=str(root))
    return subprocess.Popen([*prefix, sys.executable, '-c', PROBE,
                             str(config_dir / 'lab_frame.yaml')], env=env, cwd=root,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finished(process: subprocess.Popen) -> str:
    out, err = process.communicate(timeout=600)
    assert process.returncode == 0, err[-2000:]
    return out.strip()


def test_processes_compiling_at_once_all_succeed_and_leave_a_sound_cache(
        tmp_path, config_dir, subprocess_env):
    """
    Three processes on an empty cache (as ros2 launch starts three nodes), then a fourth.

    Without the lock around the gufuncs' compilation one run in two crashed here.
    """
    root = fresh_copy(tmp_path)
    together = [run_probe(root, config_dir, subprocess_env) for _ in range(3)]
    lengths = {finished(process) for process in together}
    assert len(lengths) == 1
    assert list((root / 'cdpr_dq' / 'algebra' / '__pycache__').glob('*.nbi'))
    assert finished(run_probe(root, config_dir, subprocess_env)) in lengths


def _read_only_prefix(directory: Path) -> tuple:
    """Return the command prefix that runs a command with ``directory`` mounted read-only."""
    script = f'mount --bind {directory} {directory} && mount -o remount,bind,ro {directory} ' \
             '&& exec "$@"'
    probe = subprocess.run(['unshare', '-rm', 'sh', '-c', script, 'sh', 'true'],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f'cannot mount read-only here (unshare -rm: {probe.stderr.strip()})')
    return ('unshare', '-rm', 'sh', '-c', script, 'sh')


def test_a_read_only_install_caches_in_the_user_cache_directory(
        tmp_path, config_dir, subprocess_env):
    """The cache falls back to the user's cache directory; the second start loads from it."""
    root = fresh_copy(tmp_path)
    prefix = _read_only_prefix(root)
    env = dict(subprocess_env, XDG_CACHE_HOME=str(tmp_path / 'user-cache'))
    env.pop('NUMBA_CACHE_DIR', None)
    starts = []
    for _ in range(2):
        start = time.monotonic()
        starts.append((finished(run_probe(root, config_dir, env, prefix)),
                       time.monotonic() - start))
    assert starts[0][0] == starts[1][0]
    assert not list(root.rglob('*.nb[ic]'))
    assert list((tmp_path / 'user-cache' / 'numba').rglob('*.nbi'))


def test_editing_a_kernel_source_discards_the_cached_code_of_its_callers(
        tmp_path, config_dir, subprocess_env):
    """A cached function is invalidated by its own file only; the package does the rest."""
    root = fresh_copy(tmp_path)
    first = finished(run_probe(root, config_dir, subprocess_env))
    cached = sorted(path.name for path in root.rglob('*.nbi'))
    assert any(name.startswith('batch.lengths_rows') for name in cached)
    # A changed cable model (every length 1 m longer) in the file the row loop calls into.
    cables = root / 'cdpr_dq' / 'kernel' / 'cables.py'
    text = cables.read_text()
    edited = text.replace('    length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)\n',
                          '    length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) + 1.0\n')
    assert edited != text
    cables.write_text(edited)
    assert float(finished(run_probe(root, config_dir, subprocess_env))) == \
        pytest.approx(float(first) + 1.0, abs=1e-12)


# The twist's velocities through the algebra's gufunc, compiled in algebra/dualquat.py from the
# kernel's function in kernel/dq.py; prints w_x of φ = (1, 0, 0, 0, 0, 0).
TWIST_PROBE = '''
from cdpr_dq.algebra import dualquat as dq
print(repr(float(dq.velocities_from_twist([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])[0][0])))
'''


def test_editing_a_kernel_source_discards_the_cached_gufuncs_built_on_it(
        tmp_path, subprocess_env):
    """The algebra's gufuncs live in another directory's cache; they are discarded too."""
    root = fresh_copy(tmp_path)

    def probe() -> float:
        process = subprocess.Popen([sys.executable, '-c', TWIST_PROBE],
                                   env=dict(subprocess_env, PYTHONPATH=str(root)), cwd=root,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        return float(finished(process))

    assert probe() == 2.0  # w = 2φ_r (eq. 32)
    dq_source = root / 'cdpr_dq' / 'kernel' / 'dq.py'
    text = dq_source.read_text()
    edited = text.replace('        w[k] = 2.0 * phi[k]\n', '        w[k] = 3.0 * phi[k]\n')
    assert edited != text
    dq_source.write_text(edited)
    assert probe() == 3.0


def test_every_source_with_compiled_code_is_watched_for_edits():
    """A module that compiles kernel code must be among those whose edits discard caches."""
    from cdpr_dq import kernel
    watched = {path for pattern in kernel._COMPILED_SOURCES for path in PACKAGE.glob(pattern)}
    compiling = {path for path in PACKAGE.rglob('*.py')
                 if any(mark in path.read_text(encoding='utf-8')
                        for mark in ('@jit', 'gufunc(', 'guvectorize('))}
    assert compiling, 'the scan found no compiled code'
    assert compiling <= watched, sorted(str(p.relative_to(PACKAGE)) for p in compiling - watched)
