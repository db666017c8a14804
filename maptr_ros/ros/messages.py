"""Conversions between map elements and ROS messages (maptr_msgs, RViz markers, diagnostics).

Message types only, no rclpy: the node and the bag tools share these functions.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from maptr_msgs.msg import MapElement as MapElementMsg
from maptr_msgs.msg import MapElementArray
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from maptr_ros.classes import CLASS_COLORS, CLASS_NAMES
from maptr_ros.elements import MapElement
from maptr_ros.frames import base_link_points_to_bev, bev_points_to_base_link

MARKER_NAMESPACE = "hd_map"


def stamp_to_ns(stamp: Time) -> int:
    """A ``builtin_interfaces/Time`` in nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Nanoseconds as a ``builtin_interfaces/Time``."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def elements_to_msg(
    elements: Sequence[MapElement],
    T_base_from_bev: np.ndarray,
    stamp_ns: int,
    frame_id: str = "base_link",
    model_id: str = "",
    cameras: Sequence[str] = (),
    inference_ms: float = 0.0,
) -> MapElementArray:
    """Map elements in the BEV frame as a ``MapElementArray`` in ``frame_id``.

    Closed elements lose their repeated last vertex: in the message, ``closed`` says that the
    last point connects to the first.
    """
    out = MapElementArray()
    out.header = Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)
    out.model_id = model_id
    out.cameras = list(cameras)
    out.inference_ms = float(inference_ms)
    for element in sorted(elements, key=lambda e: -e.score):
        pts_bev = np.asarray(element.pts_bev, dtype=np.float64)
        if element.closed and len(pts_bev) > 1 and np.allclose(pts_bev[0], pts_bev[-1]):
            pts_bev = pts_bev[:-1]
        pts_base = bev_points_to_base_link(pts_bev, T_base_from_bev)  # (K, 3)
        msg = MapElementMsg()
        msg.class_id = int(element.class_id)
        msg.label = CLASS_NAMES[element.class_id]
        msg.score = float(element.score)
        msg.closed = bool(element.closed)
        msg.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in pts_base]
        out.elements.append(msg)
    return out


def msg_to_elements(msg: MapElementArray, T_base_from_bev: np.ndarray) -> list[MapElement]:
    """Inverse of ``elements_to_msg``: elements in the BEV frame, closed rings re-closed."""
    elements = []
    for e in msg.elements:
        pts_base = np.array([[p.x, p.y, p.z] for p in e.points], dtype=np.float64).reshape(-1, 3)
        pts_bev = base_link_points_to_bev(pts_base, T_base_from_bev)
        if e.closed and len(pts_bev) > 0:
            pts_bev = np.concatenate([pts_bev, pts_bev[:1]])
        elements.append(MapElement(int(e.class_id), pts_bev, float(e.score), bool(e.closed)))
    return elements


def elements_msg_to_markers(msg: MapElementArray, line_width: float = 0.15) -> MarkerArray:
    """RViz markers for a ``MapElementArray``: a DELETEALL, then one LINE_STRIP per element."""
    markers = MarkerArray()
    clear = Marker()
    clear.header = msg.header
    clear.ns = MARKER_NAMESPACE
    clear.action = Marker.DELETEALL
    markers.markers.append(clear)
    for index, element in enumerate(msg.elements):
        marker = Marker()
        marker.header = msg.header
        marker.ns = MARKER_NAMESPACE
        marker.id = index
        marker.type = Marker.LINE_STRIP
        marker.action = Marker.ADD
        marker.pose.orientation.w = 1.0
        marker.scale.x = line_width
        r, g, b = (
            CLASS_COLORS[element.class_id] if element.class_id < len(CLASS_COLORS) else (1, 1, 1)
        )
        marker.color = ColorRGBA(
            r=float(r), g=float(g), b=float(b), a=float(max(element.score, 0.2))
        )
        marker.points = list(element.points)
        if element.closed and marker.points:
            marker.points.append(marker.points[0])
        marker.lifetime = Duration(sec=0, nanosec=0)
        markers.markers.append(marker)
    return markers


def diagnostics_msg(
    stamp_ns: int, name: str, values: Mapping[str, object], level: int | bytes, message: str
) -> DiagnosticArray:
    """A ``DiagnosticArray`` with one status carrying ``values`` as key/value strings.

    ``level`` is ``DiagnosticStatus.OK`` / ``WARN`` / ``ERROR`` (bytes) or their int values.
    """
    status = DiagnosticStatus()
    status.level = level if isinstance(level, bytes) else bytes([level])
    status.name = name
    status.hardware_id = "maptr_ros"
    status.message = message
    status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    out = DiagnosticArray()
    out.header = Header(stamp=ns_to_stamp(stamp_ns))
    out.status = [status]
    return out
