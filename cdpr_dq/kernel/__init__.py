"""
The compiled core: every formula the estimation hot path needs, compiled once with numba.

Each paper formula is written here exactly once, as a small function on fixed-size arrays
(a dual quaternion is 8 numbers, a pure one 6, a rotation 3×3), named as the paper names it
and with its equation number. The numpy-facing modules (:mod:`cdpr_dq.algebra.dualquat`,
:class:`cdpr_dq.model.robot.CableRobot`, :class:`cdpr_dq.estimation.fk.ForwardKinematics`,
:class:`cdpr_dq.estimation.estimator.CableStateEstimator`) are thin wrappers that broadcast these
over leading axes, so the node, the replay and the library run the same machine code.

Modules:

* :mod:`.jit` — the decorators (nopython, cached, GIL released, numpy error model; below the
  entry points without numba's reference counting);
* :mod:`.arena` — scratch memory for the functions compiled without it;
* :mod:`.dq` — dual-quaternion products, normalization, exp and log, poses (§2-8);
* :mod:`.linalg` — hand-written small dense linear algebra (L D Lᵀ, solves, eigenvalues),
  since numba's own needs scipy;
* :mod:`.cables` — the cable model: inverse kinematics, Λ (eq. 66), the length Hessians
  (eq. 75), the loss, its gradient and Hessian (eq. 77, 80, 81), the wrench (eq. 68-69);
* :mod:`.solver` — the safeguarded Newton-Raphson of §12 (eq. 79, 82) with its cold start;
* :mod:`.estimation` — one cable measurement in, one estimate out, and a stream of them;
* :mod:`.aot` — the per-message entry point compiled ahead of time with the package, and the
  choice between it and the JIT.

Compiled code is cached on disk (numba ``cache=True``): next to these sources when that
directory is writable, else in the user's cache directory (``NUMBA_CACHE_DIR`` if set).
"""

import contextlib
import fcntl
import os
import tempfile
from pathlib import Path

import numpy as np

_PACKAGE = Path(__file__).resolve().parent.parent
_KERNEL_SOURCES = 'kernel/*.py'
"""The kernel's source files, which call each other's compiled functions."""
_COMPILED_SOURCES = (_KERNEL_SOURCES, 'algebra/dualquat.py', 'bags/cdr.py')
"""Every source file with numba-compiled code (a new one must be listed here): the kernel's,
and the modules whose gufuncs call into it."""


@contextlib.contextmanager
def compile_lock():
    """
    Hold the package's inter-process lock on its numba cache for the block.

    Processes started together on an empty cache (``ros2 launch`` of three nodes) compile
    the same code at once. For numba's cached gufuncs that is not safe: seen here, one of
    three processes crashed and the cache it left crashed every later process. The lock
    file sits beside the cache, or in the temporary directory where that is read-only.
    """
    for path in (_PACKAGE / 'kernel' / '__pycache__' / 'compile.lock',
                 Path(tempfile.gettempdir()) / f'cdpr_dq-{os.getuid()}-compile.lock'):
        try:
            path.parent.mkdir(exist_ok=True)
            lock = open(path, 'a')
        except OSError:
            continue
        with lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            yield
        return
    yield


def _discard_stale_caches() -> None:
    """
    Delete the package's cached machine code when a kernel source file changed.

    numba invalidates a cached function when its own file changes, not when a function it
    calls from another file does, so an edited kernel module would leave stale code in the
    caches of the modules that call it: the other kernel modules and every module of
    ``_COMPILED_SOURCES``. Nothing calls into those others, so their edits are numba's alone.
    An installed package changes all its files at once; an edited checkout (or a colcon
    ``--symlink-install``) does not. A read-only install cannot be edited, so it is left alone.
    """
    sources = sorted(_PACKAGE.glob(_KERNEL_SOURCES))
    stamp = '\n'.join(f'{path.relative_to(_PACKAGE)} {path.stat().st_mtime_ns} '
                      f'{path.stat().st_size}' for path in sources)
    stamp_file = _PACKAGE / 'kernel' / '__pycache__' / 'compiled-sources.stamp'
    with compile_lock():
        try:
            if stamp_file.read_text(encoding='utf-8') == stamp:
                return
        except OSError:
            pass
        try:
            for directory in {path.parent / '__pycache__' for pattern in _COMPILED_SOURCES
                              for path in _PACKAGE.glob(pattern)}:
                for cached in directory.glob('*.nb[ic]'):
                    cached.unlink(missing_ok=True)
            stamp_file.parent.mkdir(exist_ok=True)
            stamp_file.write_text(stamp, encoding='utf-8')
        except OSError:
            pass


_discard_stale_caches()


def kernel_input(values, dtype=float) -> np.ndarray:
    """
    Return ``values`` as a writable C-contiguous array, copying only when needed.

    numba compiles one version of a function per argument type, and a read-only or strided
    array is another type: tens of seconds of compilation for the same code. Every entry
    point is therefore called with arrays of this one kind.
    """
    array = values if type(values) is np.ndarray else np.asarray(values, dtype=dtype)
    if array.dtype == dtype:
        # The per-message path: an array that qualifies (or a fresh one from a list) passes
        # in 0.3 µs, where np.require takes 1.7.
        flags = array.flags
        if flags.c_contiguous and flags.writeable:
            return array
    return np.require(np.asarray(array, dtype=dtype), requirements=('C', 'W'))
