"""
Scratch memory for the kernel functions compiled without numba's runtime.

A :data:`cdpr_dq.kernel.jit.jit_noalloc` function cannot allocate an array, nor return a view
of one. An :class:`Arena` is a float buffer its caller allocated, handed out front to back by
:func:`take`: inlined into the function that takes, so the view never crosses a return. The
estimator empties it for each message (:func:`release` to 0); a take past its end raises
``MemoryError`` instead of writing beyond it.
"""

from typing import NamedTuple

import numpy as np

from .jit import jit, jit_inline, jit_noalloc


class Arena(NamedTuple):
    """A scratch buffer and the index of its first free float (``top[0]``)."""

    floats: np.ndarray
    top: np.ndarray


@jit
def new_arena(size):
    """Return an empty :class:`Arena` of ``size`` floats."""
    return Arena(np.empty(size), np.zeros(1, dtype=np.int64))


@jit_noalloc
def claim(arena, size):
    """Reserve the next ``size`` floats of ``arena``; return the index of the first."""
    at = arena.top[0]
    if at + size > arena.floats.size:
        raise MemoryError('the kernel scratch arena is exhausted')
    arena.top[0] = at + size
    return at


@jit_inline
def take(arena, size):
    """Return the next ``size`` floats of ``arena`` (uninitialized)."""
    at = claim(arena, size)
    return arena.floats[at:at + size]


@jit_inline
def take_zeros(arena, size):
    """Return the next ``size`` floats of ``arena``, set to 0."""
    out = take(arena, size)
    for k in range(size):
        out[k] = 0.0
    return out


@jit_inline
def take_copy(arena, values):
    """Return the next ``values.size`` floats of ``arena``, a copy of the 1-D ``values``."""
    out = take(arena, values.size)
    for k in range(values.size):
        out[k] = values[k]
    return out


@jit_inline
def take_matrix(arena, rows, columns):
    """Return the next rows × columns floats of ``arena`` as a C-ordered matrix."""
    return take(arena, rows * columns).reshape(rows, columns)


@jit_inline
def release(arena, at):
    """Give back every float from index ``at`` on (0: all of them)."""
    arena.top[0] = at
