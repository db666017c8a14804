"""Conversions between map elements and ROS messages (maptr_msgs, RViz markers, diagnostics).

Message types only, no rclpy: the node and the bag tools share these functions.
"""

from __future__ import annotations

import copy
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
from maptr_ros.geometry import is_closed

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
    ordered = sorted(elements, key=lambda e: -e.score)
    kept = [_open_ring(e) for e in ordered]
    if not kept:
        return out
    # One transform and one tolist() for all points: per-element numpy calls and
    # iterating numpy rows cost more than building the Point messages themselves.
    pts_base = bev_points_to_base_link(np.concatenate(kept), T_base_from_bev).tolist()
    start = 0
    for element, pts_bev in zip(ordered, kept, strict=True):
        rows = pts_base[start : start + len(pts_bev)]
        start += len(pts_bev)
        msg = MapElementMsg()
        msg.class_id = int(element.class_id)
        msg.label = CLASS_NAMES[element.class_id]
        msg.score = float(element.score)
        msg.closed = bool(element.closed)
        msg.points = [Point(x=x, y=y, z=z) for x, y, z in rows]
        out.elements.append(msg)
    return out


def _open_ring(element: MapElement) -> np.ndarray:
    """``pts_bev (K, 2)`` of an element, without the repeated last vertex of a closed one."""
    pts_bev = np.asarray(element.pts_bev, dtype=np.float64).reshape(-1, 2)
    return pts_bev[:-1] if element.closed and is_closed(pts_bev) else pts_bev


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
    """RViz markers for a ``MapElementArray``: a DELETEALL, then one LINE_STRIP per element.

    The LINE_STRIPs share one header, pose, scale and lifetime object (and their points
    are the message's own ``Point`` objects): copy a marker before changing those in place.
    """
    markers = MarkerArray()
    clear = Marker()
    clear.header = msg.header
    clear.ns = MARKER_NAMESPACE
    clear.action = Marker.DELETEALL
    markers.markers.append(clear)
    # Every LINE_STRIP shares header, pose, scale and lifetime: shallow copies of one
    # template (never modified afterwards) cost a quarter of building each Marker anew.
    template = Marker()
    template.header = msg.header
    template.ns = MARKER_NAMESPACE
    template.type = Marker.LINE_STRIP
    template.action = Marker.ADD
    template.pose.orientation.w = 1.0
    template.scale.x = line_width
    template.lifetime = Duration(sec=0, nanosec=0)
    for index, element in enumerate(msg.elements):
        marker = copy.copy(template)
        marker.id = index
        r, g, b = (
            CLASS_COLORS[element.class_id] if element.class_id < len(CLASS_COLORS) else (1, 1, 1)
        )
        marker.color = ColorRGBA(
            r=float(r), g=float(g), b=float(b), a=float(max(element.score, 0.2))
        )
        marker.points = list(element.points)
        if element.closed and marker.points:
            marker.points.append(marker.points[0])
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
