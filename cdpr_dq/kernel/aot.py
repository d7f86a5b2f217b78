"""
fk_node's per-message kernel compiled ahead of time, with the package.

numba compiles a function on its first call. From an empty cache the per-message entry point
:func:`cdpr_dq.kernel.estimation.estimate_message` and everything below it take 73 s of one
core here (2026-12-22), and fk_node cannot take a message before that. ``setup.py`` therefore
compiles the same function with ``numba.pycc`` (numba's public ahead-of-time compiler) into
the extension module ``cdpr_dq.kernel._compiled`` when the package is built (``pip install``,
``colcon build``), and the estimator loads that in milliseconds. It is the same source through
the same compiler without fast-math, so its results equal the JIT's bit for bit (tested); it
targets a generic CPU of the build machine's architecture, so an install copied to another
machine of that architecture still runs.

A compiled entry point holds the GIL while it runs (``numba.pycc`` has no ``nogil``). fk_node
calls it on its one executor thread for about 15 µs per message, so nothing waits on it.
The replay's :func:`~cdpr_dq.kernel.estimation.estimate_stream` stays on the JIT: the replay
estimates a block in a worker thread while the main thread reads and writes the bag, and
compiled this way it lost 30-45 % of its end-to-end throughput (2026-12-22, ``cdpr-dq bench
replay``, alternated: 80 000 and 59 000 messages/s against 114 000 and 97 000).

:func:`per_message_kernel` returns the compiled entry point when it was built from this
install's kernel sources, else the JIT one (which compiles and caches on first use):

* ``not built``: the build skipped it (``CDPR_DQ_AOT=0`` at build time, no C compiler, or a
  numba without ``pycc``, which is pending deprecation since numba 0.57);
* ``stale``: a kernel source changed after the build (an edited checkout): it warns, since
  the compiled code would no longer be that of the sources;
* ``disabled``: ``CDPR_DQ_AOT=0`` at run time (to profile or debug the JIT).
"""

from __future__ import annotations

import hashlib
import importlib
import os
import warnings
from pathlib import Path
from typing import Callable, Tuple

MODULE = 'cdpr_dq.kernel._compiled'
"""The extension module the build writes next to this file."""
SWITCH = 'CDPR_DQ_AOT'
"""Environment variable: ``0`` skips the compiled kernel (at build time, or at run time)."""
_KERNEL = Path(__file__).resolve().parent


def sources_digest() -> int:
    """
    Return a signed 64-bit digest of the compiled code's sources: names and bytes.

    ``kernel/*.py`` but this module, which only drives the build (a changed signature here
    makes the old extension refuse every call with a TypeError, which no test would miss).
    """
    digest = hashlib.sha256()
    for path in sorted(_KERNEL.glob('*.py')):
        if path.name != 'aot.py':
            digest.update(path.name.encode() + b'\0' + path.read_bytes() + b'\0')
    return int.from_bytes(digest.digest()[:8], 'little', signed=True)


def estimate_message_signature():
    """
    Return the numba signature of ``estimate_message`` as the estimator calls it.

    Arrays are C-contiguous; the robot model and the serialized message are read-only (a
    writable array passes too). An argument of another type is refused by the compiled entry
    point with a TypeError, so every call site must pass these (the estimator's do).
    """
    from numba.core import types

    def array(dtype, ndim=1, readonly=False):
        return types.Array(dtype, ndim, 'C', readonly=readonly)

    f8, i8, u1 = types.float64, types.int64, types.uint8
    return types.int64(
        array(f8, readonly=True), array(f8), array(f8), array(f8), array(i8), array(i8), i8,
        types.boolean, array(f8), array(f8), array(f8), i8, i8, array(f8), array(i8),
        array(i8), array(u1, readonly=True), array(i8), array(u1), array(f8), array(i8, 2))


def compiler(output_dir: str):
    """
    Return the ``numba.pycc.CC`` that builds :data:`MODULE` into ``output_dir``.

    It exports ``estimate_message`` and ``sources_digest`` (the digest of the sources it was
    compiled from, a constant). Raises ImportError where numba has no ``pycc``.
    """
    from numba.pycc import CC

    from cdpr_dq.kernel.estimation import estimate_message
    digest = sources_digest()

    def compiled_digest():
        return digest

    cc = CC(MODULE.rpartition('.')[2])
    cc.output_dir = output_dir
    cc.export('estimate_message', estimate_message_signature())(estimate_message.py_func)
    cc.export('sources_digest', 'i8()')(compiled_digest)
    return cc


def compiled_status() -> Tuple[str, object]:
    """Return (status, module): ``compiled`` and the module, or why not and None."""
    if os.environ.get(SWITCH) == '0':
        return 'disabled', None
    try:
        module = importlib.import_module(MODULE)
    except ImportError:
        return 'not built', None
    if module.sources_digest() != sources_digest():
        return 'stale', None
    return 'compiled', module


DESCRIPTIONS = {
    'compiled': 'compiled ahead of time',
    'not built': 'JIT: not compiled ahead of time at the build',
    'stale': 'JIT: the ahead-of-time build is of older sources',
    'disabled': f'JIT: {SWITCH}=0',
}
"""A status of :func:`compiled_status` in words, for fk_node's start-up log."""


def per_message_kernel() -> Tuple[str, Callable]:
    """
    Return (status, entry point) of ``estimate_message``: the compiled one or the JIT's.

    The status is that of :func:`compiled_status`; a stale module warns (RuntimeWarning).
    """
    status, module = compiled_status()
    if module is not None:
        return status, module.estimate_message
    if status == 'stale':
        warnings.warn(f'{MODULE} was compiled from other kernel sources than these; using '
                      'the JIT kernel (rebuild the package to compile it again)',
                      RuntimeWarning, stacklevel=2)
    from cdpr_dq.kernel.estimation import estimate_message
    return status, estimate_message
