"""The decorator every kernel function is compiled with."""

import numba

jit = numba.njit(cache=True, nogil=True, error_model='numpy')
"""
``numba.njit`` with the settings of the whole kernel.

nopython mode; cached on disk; the GIL released, so a kernel running in one thread leaves the
interpreter free for I/O in another; the numpy error model, so 1/0 gives inf and 0/0 NaN (the
callers test finiteness) instead of raising; no fastmath, so results are IEEE-exact and the
same in every caller.
"""

jit_parallel = numba.njit(cache=True, nogil=True, error_model='numpy', parallel=True)
""":data:`jit` with ``numba.prange`` loops run on numba's threads (independent rows only)."""

jit_inline = numba.njit(inline='always')
"""For one-line helpers called with constants: inlined into their callers by numba itself, so
that they are not compiled again for every literal argument (see linalg.runtime)."""
