"""
Hypothesis strategies for poses, twists and dual quaternions shared by the algebra tests.

Poses deliberately include the hard cases: the identity, rotations of 1e-8 rad, π − 1e-6 and
exactly π (w = 0), pure translations and translations of 100 m, in batch shapes (), (1,) and
(3, 1, 2).
"""

import math

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

SHAPES = st.sampled_from([(), (1,), (3, 1, 2)])
SPECIAL_ANGLES = (0.0, 1e-8, math.pi - 1e-6, math.pi)
ANGLES = st.one_of(st.sampled_from(SPECIAL_ANGLES), st.floats(0.0, math.pi))
UNIT = st.floats(-1.0, 1.0, allow_subnormal=False)
TRANSLATION_SCALES = st.sampled_from([0.0, 1e-3, 1.0, 100.0])


def _axes(raw: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(raw, axis=-1, keepdims=True)
    fallback = np.broadcast_to([0.0, 0.0, 1.0], raw.shape)
    return np.where(length > 1e-3, raw / np.where(length > 1e-3, length, 1.0), fallback)


@st.composite
def quaternions(draw, shape=None):
    """Draw unit quaternions, shape + (4,), with special angles and both double-cover signs."""
    shape = draw(SHAPES) if shape is None else shape
    axis = _axes(draw(hnp.arrays(float, shape + (3,), elements=UNIT)))
    angle = draw(hnp.arrays(float, shape, elements=ANGLES))
    q = np.empty(shape + (4,))
    # A half turn gets w = 0 exactly, not cos(π/2) ≈ 6e-17.
    q[..., 0] = np.where(angle == math.pi, 0.0, np.cos(0.5 * angle))
    q[..., 1:] = axis * np.sin(0.5 * angle)[..., None]
    sign = draw(hnp.arrays(float, shape, elements=st.sampled_from([1.0, -1.0])))
    return q * sign[..., None]


@st.composite
def translations(draw, shape=None):
    """Draw translations in metres, shape + (3,), from zero up to 100 m."""
    shape = draw(SHAPES) if shape is None else shape
    scale = draw(TRANSLATION_SCALES)
    return scale * draw(hnp.arrays(float, shape + (3,), elements=UNIT))


@st.composite
def poses(draw, shape=None):
    """Draw unit dual quaternions (poses), shape + (8,)."""
    from cdpr_dq.algebra import dualquat as dq
    shape = draw(SHAPES) if shape is None else shape
    q = draw(quaternions(shape))
    t = draw(translations(shape))
    return dq.from_quaternion_translation(q, t)


@st.composite
def general(draw, shape=None, width=8):
    """Draw arbitrary dual quaternions whose real part is well away from zero."""
    shape = draw(SHAPES) if shape is None else shape
    raw = draw(hnp.arrays(float, shape + (width,), elements=st.floats(-2.0, 2.0)))
    if width == 8:
        raw[..., 0] = np.where(np.abs(raw[..., 0]) < 0.5, 0.5 + raw[..., 0], raw[..., 0])
    return raw


@st.composite
def pure(draw, shape=None, scale=1.0):
    """Draw pure dual quaternions as 6-vectors (i, j, k, εi, εj, εk)."""
    shape = draw(SHAPES) if shape is None else shape
    return scale * draw(hnp.arrays(float, shape + (6,), elements=UNIT))


def same_pose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the largest component difference between a and b up to the double-cover sign."""
    plus = np.max(np.abs(a - b), axis=-1)
    minus = np.max(np.abs(a + b), axis=-1)
    return np.max(np.minimum(plus, minus), initial=0.0)
