"""
What RViz shows of a cable robot at a pose: cable segments, platform box, frame anchors, colours.

numpy only; ``cdpr_dq.nodes.markers`` turns a :class:`RobotMarkers` into a
visualization_msgs/MarkerArray.  All points are in the world frame, m.  Each cable is drawn from
where its straight segment leaves the frame (:meth:`CableRobot.exit_points`) to its platform
anchor t + R b_i (eq. 23, :meth:`CableRobot.attachment_points`).  Cable colours (RGBA, 0..1):

* by tension when the tensions are known: blue at 0, green at half the largest tension,
  yellow at the largest;
* else by length residual |L_i(η) − ℓ_i| (eq. 77): green at 0, yellow at half the residual
  scale, orange at the scale and beyond;
* light grey without either (the true robot of a simulation);
* mid grey for a cable the solve did not use (no usable length), red for a cable that fault
  isolation excluded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.model.robot import CableRobot

TENSION_COLOURS = np.array([[0.1, 0.3, 1.0], [0.1, 0.8, 0.2], [1.0, 0.85, 0.0]])
"""Colour stops (RGB) from the lowest to the highest tension: blue, green, yellow."""
RESIDUAL_COLOURS = np.array([[0.1, 0.8, 0.2], [1.0, 0.85, 0.0], [1.0, 0.45, 0.0]])
"""Colour stops (RGB) from zero residual to the residual scale: green, yellow, orange."""
NEUTRAL = (0.85, 0.85, 0.85)
"""Cable colour when neither tensions nor residuals are given."""
UNUSED = (0.5, 0.5, 0.5)
"""Cable colour of a cable the solve left out (no usable length)."""
EXCLUDED = (1.0, 0.0, 0.0)
"""Cable colour of a cable that fault isolation excluded."""
RESIDUAL_SCALE_SIGMAS = 3.0
"""Residual scale of an estimate's markers in standard deviations σ of a measured length."""
MIN_THICKNESS = 0.01
"""Smallest edge of the platform box, m: a planar platform still shows as a thin plate."""
LINE_WIDTH_PER_FRAME_SIZE = 0.0025
"""Cable line width per metre of the frame's diagonal (lab frame: 14 mm; CoGiRo: 46 mm)."""


@dataclass(frozen=True)
class RobotMarkers:
    """
    The moving parts of one marker set at a pose, world frame.

    Attributes
    ----------
    cable_starts, cable_ends : numpy.ndarray
        (n, 3) exit point and platform attachment point of each cable, m.
    cable_colours : numpy.ndarray
        (n, 4) RGBA of each cable.
    platform_centre : numpy.ndarray
        (3,) centre of the platform box, m.
    platform_orientation : numpy.ndarray
        (4,) its orientation quaternion (w, x, y, z), the platform's.

    """

    cable_starts: np.ndarray
    cable_ends: np.ndarray
    cable_colours: np.ndarray
    platform_centre: np.ndarray
    platform_orientation: np.ndarray


def ramp(values: np.ndarray, low: float, high: float, stops: np.ndarray) -> np.ndarray:
    """
    Return RGB colours (..., 3) of ``values`` on a piecewise-linear colour scale.

    ``low`` maps to the first of ``stops`` (k, 3), ``high`` to the last, evenly spaced
    stops in between; values outside are clipped, and ``high <= low`` gives the last stop.
    """
    values = np.asarray(values, dtype=float)
    if not high > low:
        return np.broadcast_to(stops[-1], values.shape + (3,)).copy()
    position = np.clip((values - low) / (high - low), 0.0, 1.0) * (len(stops) - 1)
    index = np.minimum(position.astype(int), len(stops) - 2)
    fraction = (position - index)[..., None]
    return stops[index] * (1.0 - fraction) + stops[index + 1] * fraction


def platform_box(robot: CableRobot) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (centre, size) of the box spanning the platform anchors, platform frame, m.

    The box is aligned with the platform axes; no edge is shorter than MIN_THICKNESS.
    """
    low = robot.platform_anchors.min(axis=0)
    high = robot.platform_anchors.max(axis=0)
    return (low + high) / 2.0, np.maximum(high - low, MIN_THICKNESS)


def cable_colours(n: int, residuals: Optional[np.ndarray] = None,
                  residual_scale: float = 0.0, tensions: Optional[np.ndarray] = None,
                  used: Optional[np.ndarray] = None, excluded: Sequence[int] = (),
                  alpha: float = 1.0) -> np.ndarray:
    """
    Return the RGBA colours (n, 4) of the cables (see the module docstring).

    Parameters
    ----------
    n : int
        Number of cables.
    residuals : numpy.ndarray, optional
        (n,) length residuals L_i(η) − ℓ_i, m, coloured over [0, ``residual_scale``].
    residual_scale : float
        Residual magnitude shown orange, m.
    tensions : numpy.ndarray, optional
        (n,) cable tensions, N, shown from blue at 0 to yellow at the largest of them; they
        take precedence over the residuals.
    used : numpy.ndarray, optional
        (n,) bool: cables the solve used; the others are grey.
    excluded : sequence of int
        Indices of the cables fault isolation excluded: red.
    alpha : float
        Opacity of every cable.

    """
    colours = np.empty((n, 4))
    colours[:, 3] = alpha
    if tensions is not None:
        tensions = np.asarray(tensions, dtype=float)
        colours[:, :3] = ramp(tensions, 0.0, float(tensions.max()), TENSION_COLOURS)
    elif residuals is not None:
        colours[:, :3] = ramp(np.abs(residuals), 0.0, residual_scale, RESIDUAL_COLOURS)
    else:
        colours[:, :3] = NEUTRAL
    if used is not None:
        colours[~np.asarray(used, dtype=bool), :3] = UNUSED
    colours[list(excluded), :3] = EXCLUDED
    return colours


class RobotDrawing:
    """
    How to draw a robot: the parts that do not move, computed once, and :meth:`at` a pose.

    Attributes
    ----------
    robot : CableRobot
        The robot drawn.
    box_centre, box_size : numpy.ndarray
        (3,) the platform box of :func:`platform_box`, platform frame, m.
    frame_anchors : numpy.ndarray
        (n, 3) the robot's frame anchors, world frame, m.
    line_width : float
        Cable line width, m, LINE_WIDTH_PER_FRAME_SIZE times the frame anchors' diagonal.

    """

    def __init__(self, robot: CableRobot) -> None:
        """Compute the parts of ``robot``'s markers that do not depend on the pose."""
        self.robot = robot
        self.box_centre, self.box_size = platform_box(robot)
        self.frame_anchors = robot.frame_anchors
        diagonal = float(np.linalg.norm(np.ptp(robot.frame_anchors, axis=0)))
        self.line_width = LINE_WIDTH_PER_FRAME_SIZE * diagonal

    def prepare(self) -> float:
        """Compile or load the kernels :meth:`at` uses now; return the seconds it took."""
        start = time.perf_counter()
        self.at(dq.IDENTITY, np.zeros((self.robot.n, 4)))
        return time.perf_counter() - start

    def at(self, pose: np.ndarray, colours: np.ndarray) -> RobotMarkers:
        """
        Return the moving parts at ``pose`` (unit dual quaternion (8,)).

        ``colours`` (n, 4) are the cables' (:func:`cable_colours`).
        """
        quaternion, _ = dq.to_quaternion_translation(pose)
        return RobotMarkers(
            cable_starts=np.asarray(self.robot.exit_points(pose)),
            cable_ends=self.robot.attachment_points(pose),
            cable_colours=colours,
            platform_centre=dq.transform_points(pose, self.box_centre),
            platform_orientation=quaternion)
