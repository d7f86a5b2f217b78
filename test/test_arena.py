"""The kernel's scratch arena: consecutive views, emptied on release, never overrun."""

import numpy as np
import pytest

from cdpr_dq.kernel import arena as kernel_arena


def test_takes_are_consecutive_disjoint_views_of_the_buffer():
    arena = kernel_arena.new_arena(12)
    first = kernel_arena.take(arena, 4)
    second = kernel_arena.take_matrix(arena, 2, 3)
    first[:] = 1.0
    second[:] = 2.0
    np.testing.assert_array_equal(arena.floats[:10], [1.0] * 4 + [2.0] * 6)
    assert arena.top[0] == 10
    np.testing.assert_array_equal(kernel_arena.take_zeros(arena, 2), [0.0, 0.0])
    assert arena.top[0] == 12


def test_a_take_past_the_end_raises_and_release_empties_the_arena():
    arena = kernel_arena.new_arena(8)
    kernel_arena.take(arena, 6)
    with pytest.raises(MemoryError, match='arena is exhausted'):
        kernel_arena.take(arena, 3)
    assert arena.top[0] == 6
    kernel_arena.release(arena, 0)
    again = kernel_arena.take(arena, 8)
    again[:] = 5.0
    np.testing.assert_array_equal(arena.floats, np.full(8, 5.0))


def test_take_copy_holds_its_own_copy():
    arena = kernel_arena.new_arena(6)
    values = np.array([1.0, 2.0, 3.0])
    kernel_arena.take(arena, 2)
    copy = kernel_arena.take_copy(arena, values)
    values[:] = 0.0
    np.testing.assert_array_equal(copy, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(arena.floats[2:5], [1.0, 2.0, 3.0])
    assert arena.top[0] == 5
