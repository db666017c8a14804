"""Conversions between map elements and ROS messages (maptr_msgs, RViz markers, diagnostics).

Message types only, no rclpy: the node and the bag tools share these functions.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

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


@dataclass(frozen=True)
class OutputMap:
    """The map of one camera set as the node publishes it, before it is a message.

    ``pts_out (P, 3)`` metres in ``frame_id`` holds every element's points in turn, element
    ``i`` at rows ``starts[i]:starts[i + 1]``; closed elements without their repeated last
    vertex (``closed`` says that the last point connects to the first). Elements in
    descending score order; ``scores`` are float32, as in the message; ``ids`` the elements'
    track ids (``maptr_ros.tracking``; 0: none).
    """

    stamp_ns: int
    frame_id: str
    model_id: str
    cameras: tuple[str, ...]
    inference_ms: float
    class_ids: np.ndarray  # (N,) int64
    scores: np.ndarray  # (N,) float32
    closed: np.ndarray  # (N,) bool
    pts_out: np.ndarray  # (P, 3) float64 metres in frame_id
    starts: np.ndarray  # (N + 1,) int64
    ids: np.ndarray | None = None  # (N,) uint32; None: all 0

    def element_points(self, i: int) -> np.ndarray:
        """``(K, 3)`` points of element ``i``."""
        return self.pts_out[self.starts[i] : self.starts[i + 1]]

    def element_ids(self) -> np.ndarray:
        """``(N,)`` uint32 the elements' ids (0 where there is none)."""
        if self.ids is None:
            return np.zeros(len(self.class_ids), dtype=np.uint32)
        return np.asarray(self.ids, dtype=np.uint32)

    def with_tracks(self, ids: np.ndarray, pts_out: np.ndarray | None = None) -> OutputMap:
        """This map with the elements' ``ids (N,)`` and, if given, new ``pts_out (P, 3)``
        (the same rows per element)."""
        pts = self.pts_out if pts_out is None else pts_out
        return replace(self, ids=np.asarray(ids, dtype=np.uint32), pts_out=pts)


def output_map(
    elements: Sequence[MapElement],
    T_out_from_bev: np.ndarray,
    stamp_ns: int,
    frame_id: str = "base_link",
    model_id: str = "",
    cameras: Sequence[str] = (),
    inference_ms: float = 0.0,
) -> OutputMap:
    """Map elements in the BEV frame, sorted by score and moved to ``frame_id`` by
    ``T_out_from_bev (4, 4)``."""
    ordered = sorted(elements, key=lambda e: -e.score)
    kept = [_open_ring(e) for e in ordered]
    lengths = np.array([len(p) for p in kept], dtype=np.int64)
    pts_bev = np.concatenate(kept) if kept else np.zeros((0, 2))
    return OutputMap(
        stamp_ns=int(stamp_ns),
        frame_id=frame_id,
        model_id=model_id,
        cameras=tuple(cameras),
        inference_ms=float(inference_ms),
        class_ids=np.array([int(e.class_id) for e in ordered], dtype=np.int64),
        scores=np.array([e.score for e in ordered], dtype=np.float32),
        closed=np.array([bool(e.closed) for e in ordered], dtype=bool),
        pts_out=bev_points_to_base_link(pts_bev, T_out_from_bev).reshape(-1, 3),
        starts=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        ids=np.array([int(e.id) for e in ordered], dtype=np.uint32),
    )


def output_map_to_msg(out: OutputMap) -> MapElementArray:
    """``out`` as a ``MapElementArray`` message (the node publishes ``map_elements_cdr``'s
    bytes of it instead, which skips the per-point Python objects)."""
    msg = MapElementArray()
    msg.header = Header(stamp=ns_to_stamp(out.stamp_ns), frame_id=out.frame_id)
    msg.model_id = out.model_id
    msg.cameras = list(out.cameras)
    msg.inference_ms = out.inference_ms
    # One tolist() for all points: iterating numpy rows costs more than the Points.
    rows = out.pts_out.tolist()
    scores = out.scores.tolist()
    ids = out.element_ids().tolist()
    for i, class_id in enumerate(out.class_ids.tolist()):
        element = MapElementMsg()
        element.id = ids[i]
        element.class_id = class_id
        element.label = CLASS_NAMES[class_id]
        element.score = scores[i]
        element.closed = bool(out.closed[i])
        start, stop = int(out.starts[i]), int(out.starts[i + 1])
        element.points = [Point(x=x, y=y, z=z) for x, y, z in rows[start:stop]]
        msg.elements.append(element)
    return msg


def _open_ring(element: MapElement) -> np.ndarray:
    """``pts_bev (K, 2)`` of an element, without the repeated last vertex of a closed one."""
    pts_bev = np.asarray(element.pts_bev, dtype=np.float64).reshape(-1, 2)
    return pts_bev[:-1] if element.closed and is_closed(pts_bev) else pts_bev


def msg_to_elements(msg: MapElementArray, T_base_from_bev: np.ndarray) -> list[MapElement]:
    """Inverse of ``output_map_to_msg(output_map(...))``: elements in the BEV frame, closed
    rings re-closed."""
    elements = []
    for e in msg.elements:
        pts_base = np.array([[p.x, p.y, p.z] for p in e.points], dtype=np.float64).reshape(-1, 3)
        pts_bev = base_link_points_to_bev(pts_base, T_base_from_bev)
        if e.closed and len(pts_bev) > 0:
            pts_bev = np.concatenate([pts_bev, pts_bev[:1]])
        elements.append(
            MapElement(int(e.class_id), pts_bev, float(e.score), bool(e.closed), int(e.id))
        )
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
