"""
numpy generalized ufuncs whose inner loop calls a kernel function.

numpy broadcasts the leading axes and loops in C; the kernel function computes one value per
call. This is how the numpy-facing modules (:mod:`cdpr_dq.algebra.dualquat`,
:mod:`cdpr_dq.bags.cdr`) run the kernel's one implementation of each formula.
"""

from typing import Callable, Sequence

import numba
import numpy as np

from . import compile_lock

_COMPILED: dict = {}


def gufunc(body: Callable, types: Sequence[str], layout: str) -> np.ufunc:
    """
    Return the numpy gufunc of ``body``, compiled (or loaded from numba's cache) on first use.

    ``types`` are the numba types of the arguments and ``layout`` the gufunc signature, e.g.
    ``'(n),(n)->(n)'``; a layout without ``->`` writes into the last argument. numba's
    ``guvectorize`` returns a wrapper whose ``ufunc`` attribute is the plain numpy gufunc:
    calling it directly costs 1.2 µs per single pose against 3.5 µs through the wrapper
    (measured, product of two poses).
    """
    compiled = _COMPILED.get(body)
    if compiled is None:
        options = {'writable_args': (len(types) - 1,)} if '->' not in layout else {}
        with compile_lock():
            compiled = numba.guvectorize([f'void({", ".join(types)})'], layout, cache=True,
                                         **options)(body)
        # The wrapper owns the machine code the ufunc calls into: it must outlive the ufunc.
        _COMPILED[body] = compiled
    return compiled.ufunc


def into(ufunc: np.ufunc, shape: tuple, *arrays: tuple) -> np.ndarray:
    """
    Run a gufunc that writes into its last argument; return that new array.

    ``arrays`` are ``(array, core dimensions)`` pairs: their leading axes broadcast, and the
    output has the broadcast leading axes and the core ``shape``.
    """
    lead = np.broadcast_shapes(*(a.shape[:a.ndim - core] for a, core in arrays))
    out = np.empty(lead + shape)
    ufunc(*(a for a, _ in arrays), out)
    return out
