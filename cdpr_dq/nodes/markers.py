"""
RViz markers of the robot as a visualization_msgs/MarkerArray.

:class:`MarkerMessages` turns a :class:`cdpr_dq.model.markers.RobotDrawing` and the moving parts it
gives at a pose into messages, one marker namespace per part: ``cables`` (LINE_LIST, one colour
per cable), ``platform`` (CUBE), ``frame_anchors`` (SPHERE_LIST) and ``cable_names``
(TEXT_VIEW_FACING at each frame anchor).  A prefix (``true_`` for sim_node) keeps two marker
sets on one topic apart.  The messages are built once and refilled: building the 16 points, 16
colours and 11 markers anew cost about 500 µs a message here, refilling them about 25 µs.  The
frame's markers do not move, so :meth:`MarkerMessages.fill` includes them only when asked
(the nodes: once a second): publishing the 2 moving markers costs 60-150 µs, all 11
215-475 µs (rclpy converting every Marker field).
"""

from __future__ import annotations

from typing import Sequence

from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from cdpr_dq.model.markers import RobotDrawing, RobotMarkers
from cdpr_dq.nodes.conversions import ns_to_stamp
from cdpr_dq.nodes.qos import profile
from cdpr_dq.qos import MARKERS

MARKERS_QOS = profile(MARKERS)
FRAME_MARKERS_PERIOD_S = 1.0
"""The frame's markers (anchors, cable names) do not move: sent with the others this often."""
PLATFORM_COLOUR = (0.55, 0.6, 0.75, 0.8)
ANCHOR_COLOUR = (0.9, 0.9, 0.95, 1.0)
TEXT_COLOUR = (1.0, 1.0, 1.0, 1.0)


def _colour(rgba: Sequence[float], alpha: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]),
                     a=float(rgba[3]) * alpha)


def _points(rows) -> list:
    return [Point(x=x, y=y, z=z) for x, y, z in rows.tolist()]


def _set_points(points: list, rows) -> None:
    for point, (x, y, z) in zip(points, rows.tolist()):
        point.x, point.y, point.z = x, y, z


class MarkerMessages:
    """The MarkerArray of one robot drawing, refilled at each pose."""

    def __init__(self, drawing: RobotDrawing, cable_names: Sequence[str], frame_id: str,
                 prefix: str = '', alpha: float = 1.0) -> None:
        """Build the markers in ``frame_id``, namespaces ``prefix`` + part, opacity ``alpha``."""
        width = drawing.line_width
        n = len(cable_names)

        def marker(namespace: str, kind: int, identifier: int = 0) -> Marker:
            item = Marker(ns=prefix + namespace, id=identifier, type=kind, action=Marker.ADD)
            item.header.frame_id = frame_id
            item.pose.orientation.w = 1.0
            return item

        self.cables = marker('cables', Marker.LINE_LIST)
        self.cables.scale.x = width
        self._ends = [Point() for _ in range(2 * n)]
        self._colours = [ColorRGBA() for _ in range(n)]
        self.cables.points = self._ends
        self.cables.colors = [colour for colour in self._colours for _ in range(2)]
        self.platform = marker('platform', Marker.CUBE)
        scale = self.platform.scale
        scale.x, scale.y, scale.z = drawing.box_size.tolist()
        self.platform.color = _colour(PLATFORM_COLOUR, alpha)
        # The frame does not move: its markers keep stamp 0 (RViz: the latest transform).
        anchors = marker('frame_anchors', Marker.SPHERE_LIST)
        anchors.scale.x = anchors.scale.y = anchors.scale.z = 4.0 * width
        anchors.points = _points(drawing.frame_anchors)
        anchors.color = _colour(ANCHOR_COLOUR, alpha)
        labels = []
        for index, (name, point) in enumerate(zip(cable_names, anchors.points)):
            label = marker('cable_names', Marker.TEXT_VIEW_FACING, index)
            label.pose.position = point
            label.scale.z = 8.0 * width
            label.color = _colour(TEXT_COLOUR, alpha)
            label.text = name
            labels.append(label)
        self.moving = MarkerArray(markers=[self.cables, self.platform])
        self.everything = MarkerArray(markers=[self.cables, self.platform, anchors, *labels])

    def fill(self, markers: RobotMarkers, stamp_ns: int, frame: bool = True) -> MarkerArray:
        """
        Write the moving parts and the stamp into the markers and return them.

        With ``frame`` the MarkerArray also holds the frame's markers (anchors and names).
        """
        stamp = ns_to_stamp(stamp_ns)
        self.cables.header.stamp = self.platform.header.stamp = stamp
        _set_points(self._ends[0::2], markers.cable_starts)
        _set_points(self._ends[1::2], markers.cable_ends)
        for colour, (r, g, b, a) in zip(self._colours, markers.cable_colours.tolist()):
            colour.r, colour.g, colour.b, colour.a = r, g, b, a
        pose = self.platform.pose
        pose.position.x, pose.position.y, pose.position.z = markers.platform_centre.tolist()
        orientation = pose.orientation
        orientation.w, orientation.x, orientation.y, orientation.z = (
            markers.platform_orientation.tolist())
        return self.everything if frame else self.moving
