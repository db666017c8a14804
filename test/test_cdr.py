"""The node's outputs serialised from arrays are the messages rclpy serialises.

rclpy leaves CDR's alignment padding uninitialised, so the bytes are compared by length
and by what they decode to, not byte for byte."""

from __future__ import annotations

import numpy as np
import pytest
from maptr_msgs.msg import MapElementArray
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import MarkerArray

from maptr_ros.camera.rig_calibration import nuscenes_rig
from maptr_ros.elements import MapElement
from maptr_ros.ros.cdr import map_elements_cdr, markers_cdr
from maptr_ros.ros.messages import elements_msg_to_markers, output_map, output_map_to_msg


def _elements(count: int, seed: int) -> list[MapElement]:
    rng = np.random.default_rng(seed)
    elements = []
    for i in range(count):
        pts = rng.uniform(-30.0, 30.0, size=(int(rng.integers(2, 21)), 2))
        closed = i % 3 == 1
        if closed:
            pts = np.concatenate([pts, pts[:1]])
        track_id = 0 if i % 4 == 0 else 0xFFFFFFFF - i  # no id, and ids to uint32's top
        elements.append(MapElement(i % 3, pts, float(rng.uniform(0.0, 1.0)), closed, track_id))
    return elements


@pytest.mark.parametrize(
    ("count", "frame_id", "cameras"),
    [
        (0, "base_link", ()),
        (1, "", ("CAM_FRONT",)),
        (7, "odom_\u00e9", ("CAM_FRONT", "CAM_BACK_LEFT")),  # UTF-8: length in bytes
        (50, "map", ("A", "BB", "CCC", "DDDD", "EEEEE", "FFFFFF")),
    ],
)
def test_serialised_outputs_are_rclpy_bytes(count: int, frame_id: str, cameras: tuple) -> None:
    T = nuscenes_rig().T_base_from_bev
    out = output_map(
        _elements(count, seed=count), T, 1_533_151_603_512_404_001, frame_id, "small:ab12",
        cameras, 123.456,
    )  # fmt: skip
    msg = output_map_to_msg(out)
    _assert_same_message(map_elements_cdr(out), serialize_message(msg), MapElementArray)
    for width in (0.15, 0.4):
        markers = serialize_message(elements_msg_to_markers(msg, width))
        _assert_same_message(markers_cdr(out, width), markers, MarkerArray)
    back = deserialize_message(map_elements_cdr(out), MapElementArray)
    assert len(back.elements) == count and back.header.frame_id == frame_id
    assert back.header.stamp.nanosec == 512_404_001
    assert [len(e.points) for e in back.elements] == np.diff(out.starts).tolist()
    assert [e.id for e in back.elements] == out.element_ids().tolist()
    markers = deserialize_message(markers_cdr(out), MarkerArray)
    assert len(markers.markers) == count + 1


def _assert_same_message(ours: bytes, rclpys: bytes, msg_type: type) -> None:
    assert len(ours) == len(rclpys) and ours[:4] == rclpys[:4]
    assert deserialize_message(ours, msg_type) == deserialize_message(rclpys, msg_type)


def test_output_map_sorts_by_score_and_opens_rings() -> None:
    ring = np.array([[1.0, 2.0], [4.0, 2.0], [4.0, 6.0], [1.0, 2.0]])
    line = np.array([[-5.0, -20.0], [-5.0, 0.0]])
    elements = [MapElement(0, line, 0.4), MapElement(1, ring, 0.9, closed=True)]
    out = output_map(elements, np.eye(4), 5)
    assert out.class_ids.tolist() == [1, 0] and out.closed.tolist() == [True, False]
    assert out.starts.tolist() == [0, 3, 5]
    np.testing.assert_array_equal(out.element_points(0)[:, :2], ring[:3])
    np.testing.assert_array_equal(out.element_points(1)[:, 2], [0.0, 0.0])
