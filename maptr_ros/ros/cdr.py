"""The node's two outputs as serialised CDR, written straight from arrays.

Publishing an rclpy message builds one Python ``Point`` per vertex and converts each back to
C inside ``publish``: for a map of 30 elements (600 points) that was most of the node's own
CPU time per set, twice over with the RViz markers. These writers produce the bytes that
``rclpy.serialization.serialize_message`` produces for ``output_map_to_msg(out)`` and
``elements_msg_to_markers(...)`` (tested byte for byte), which ``Publisher.publish`` and the
bag writer take as they are.

Encoding: plain CDR (XCDR1), little endian, after the 4-byte encapsulation header; every
primitive aligned to its size (at most 8) counted from the end of that header; strings as
a uint32 length with the NUL terminator, sequences as a uint32 count.
"""

from __future__ import annotations

import struct

import numpy as np

from maptr_ros.classes import CLASS_COLORS, CLASS_NAMES
from maptr_ros.ros.messages import MARKER_NAMESPACE, OutputMap

#: CDR little endian, no options (the first four bytes of every serialised message).
ENCAPSULATION = b"\x00\x01\x00\x00"

_UINT32 = struct.Struct("<I")
_INT32 = struct.Struct("<i")
_FLOAT32 = struct.Struct("<f")
_TIME = struct.Struct("<iI")
_MARKER_INTS = struct.Struct("<iii")
_RGBA = struct.Struct("<4f")
_POSE_DEFAULT = struct.pack("<7d", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # identity pose
# visualization_msgs/Marker.type / .action values
_LINE_STRIP, _ADD, _DELETEALL = 4, 0, 3


class CdrWriter:
    """Appends CDR-encoded fields to a buffer, padding each to its alignment."""

    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION)

    def align(self, size: int) -> None:
        """Pad so that the next field starts at a multiple of ``size`` past the header."""
        pad = -(len(self.buf) - len(ENCAPSULATION)) % size
        if pad:
            self.buf += bytes(pad)

    def uint8(self, value: int) -> None:
        """A ``uint8`` or ``bool``."""
        self.buf.append(value)

    def uint32(self, value: int) -> None:
        """A ``uint32`` (also a string's length and a sequence's count)."""
        self.align(4)
        self.buf += _UINT32.pack(value)

    def pack(self, fmt: struct.Struct, alignment: int, *values: float) -> None:
        """Fields of one ``struct`` format, the first aligned to ``alignment``."""
        self.align(alignment)
        self.buf += fmt.pack(*values)

    def raw(self, data: bytes, alignment: int) -> None:
        """Already encoded little-endian fields, the first aligned to ``alignment``."""
        self.align(alignment)
        self.buf += data

    def string(self, text: str) -> None:
        """A ``string``: UTF-8 bytes and their NUL terminator, after their count."""
        data = text.encode()
        self.uint32(len(data) + 1)
        self.buf += data
        self.buf.append(0)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        """A ``std_msgs/Header``."""
        self.pack(_TIME, 4, stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        self.string(frame_id)

    def points(self, pts: np.ndarray) -> None:
        """A ``geometry_msgs/Point[]`` from ``pts (K, 3)`` float64."""
        self.uint32(len(pts))
        if len(pts):
            self.raw(np.ascontiguousarray(pts, dtype="<f8").tobytes(), 8)

    def getvalue(self) -> bytes:
        """The message so far."""
        return bytes(self.buf)


def map_elements_cdr(out: OutputMap) -> bytes:
    """``out`` as a serialised ``maptr_msgs/MapElementArray``."""
    w = CdrWriter()
    w.header(out.stamp_ns, out.frame_id)
    w.string(out.model_id)
    w.uint32(len(out.cameras))
    for camera in out.cameras:
        w.string(camera)
    w.pack(_FLOAT32, 4, out.inference_ms)
    w.uint32(len(out.class_ids))
    ids = out.element_ids().tolist()
    for i, class_id in enumerate(out.class_ids.tolist()):
        w.uint32(ids[i])
        w.uint8(class_id)
        w.string(CLASS_NAMES[class_id])
        w.pack(_FLOAT32, 4, float(out.scores[i]))
        w.uint8(bool(out.closed[i]))
        w.points(out.element_points(i))
    return w.getvalue()


def markers_cdr(out: OutputMap, line_width: float = 0.15) -> bytes:
    """``out`` as a serialised ``visualization_msgs/MarkerArray``: the bytes of
    ``elements_msg_to_markers(output_map_to_msg(out), line_width)``."""
    w = CdrWriter()
    w.uint32(len(out.class_ids) + 1)
    _marker(w, out, 0, _DELETEALL, 0, 0.0, (0.0, 0.0, 0.0, 0.0), None)
    scores = out.scores.tolist()
    for i, class_id in enumerate(out.class_ids.tolist()):
        r, g, b = CLASS_COLORS[class_id] if class_id < len(CLASS_COLORS) else (1, 1, 1)
        pts = out.element_points(i)
        if out.closed[i] and len(pts):
            pts = np.concatenate([pts, pts[:1]])  # RViz draws the ring closed
        rgba = (r, g, b, max(scores[i], 0.2))
        _marker(w, out, _LINE_STRIP, _ADD, i, line_width, rgba, pts)
    return w.getvalue()


def _marker(
    w: CdrWriter,
    out: OutputMap,
    marker_type: int,
    action: int,
    marker_id: int,
    line_width: float,
    rgba: tuple[float, float, float, float],
    pts: np.ndarray | None,
) -> None:
    """One ``visualization_msgs/Marker``; the fields the node leaves at their defaults
    (texture, uv coordinates, text, mesh) written empty."""
    w.header(out.stamp_ns, out.frame_id)
    w.string(MARKER_NAMESPACE)
    w.pack(_MARKER_INTS, 4, marker_id, marker_type, action)
    w.raw(_POSE_DEFAULT, 8)
    w.raw(struct.pack("<3d", line_width, 0.0, 0.0), 8)  # scale
    w.pack(_RGBA, 4, *rgba)
    w.pack(_TIME, 4, 0, 0)  # lifetime 0: until replaced
    w.uint8(False)  # frame_locked
    if pts is None:
        w.uint32(0)
    else:
        w.points(pts)
    w.uint32(0)  # colors
    w.string("")  # texture_resource
    w.header(0, "")  # texture: sensor_msgs/CompressedImage
    w.string("")
    w.uint32(0)
    w.uint32(0)  # uv_coordinates
    w.string("")  # text
    w.string("")  # mesh_resource
    w.string("")  # mesh_file: visualization_msgs/MeshFile
    w.uint32(0)
    w.uint8(False)  # mesh_use_embedded_materials
