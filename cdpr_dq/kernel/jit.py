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

jit_noalloc = numba.njit(cache=True, nogil=True, error_model='numpy', _nrt=False)
"""
:data:`jit` without numba's reference counting, for everything below the entry points.

numba counts references of every array a function holds with atomic increments: in a
function that calls another one, every array argument, view and reassigned array variable
costs two atomic operations. They were 29 % of the samples of a batch of warm CoGiRo solves
and about a fifth of the estimator's kernel time (perf, 2026-12-17). Compiled with this
decorator, the batch ran 4.5 → 2.8 µs per solve, and the estimator 14.0 → 11.7 µs per
message.

``_nrt`` is numba's switch for its runtime (private by its name, and the only way to turn the
counting off, so it lives here alone). Without the runtime a function may take, slice and
pass arrays, not allocate or return them, and every function it calls is compiled the same
way: the entry points (:data:`jit`) allocate the scratch (the solver's
:class:`~cdpr_dq.kernel.solver.Workspace`, the estimator's :class:`~cdpr_dq.kernel.arena.Arena`)
and call in.
"""

jit_inline_noalloc = numba.njit(cache=True, nogil=True, error_model='numpy', _nrt=False,
                                inline='always')
"""
:data:`jit_noalloc`, inlined by numba into every caller: what the solver's iteration calls.

A compiled call passes each array as its fields (data pointer, shape, strides and more) on
the stack, and the solver's functions take many arrays (the model, the scratch). In a perf
profile of a batch of warm CoGiRo solves (2026-12-24), pushing those arguments was the largest
part of :func:`~cdpr_dq.kernel.solver.local`, and of the calls into it. With the loss, its
gradient and Hessian, the cable directions, Λ, the 6×6 factor (then Cholesky's) and its solve
inlined into ``local``, and :func:`~cdpr_dq.kernel.solver.solve` into the batch's row loop, a
solve took 2.09 → 1.19 µs, with the same poses bit for bit; compiling the estimator's kernels
from an empty cache took 39 → 48 s (the node's per-message kernel is compiled at the build).
Inlining only some of them gained at most 10 %: the calls left passed the same arrays.
Call these from :data:`jit_noalloc` functions: inlined into a :data:`jit` entry point, which
counts references, every array view they take is counted too (Λ in ``bench dynamics`` took
0.51 → 1.08 µs a sample so, until the batch rows got their own helpers).
"""
