"""maptr_msgs: the message contract, and a round trip between two processes over DDS."""

from __future__ import annotations

import sys
from pathlib import Path

from maptr_msgs.msg import MapElement, MapElementArray
from ros_harness import launched
from ros_scripts.map_elements_fixture import make_map_element_array

from maptr_ros.classes import CLASS_NAMES, MapClass


def test_message_constants_match_class_list() -> None:
    assert tuple(MapClass) == (MapElement.DIVIDER, MapElement.PED_CROSSING, MapElement.BOUNDARY)
    assert len(CLASS_NAMES) == 3


def _as_tuple(msg: MapElementArray) -> tuple:
    elements = tuple(
        (
            e.class_id,
            e.label,
            e.score,
            e.closed,
            tuple((p.x, p.y, p.z) for p in e.points),
        )
        for e in msg.elements
    )
    stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
    return (
        stamp,
        msg.header.frame_id,
        msg.model_id,
        tuple(msg.cameras),
        msg.inference_ms,
        elements,
    )


def test_map_element_array_crosses_processes(ros_graph, tmp_path: Path) -> None:
    topic = "/test/hd_map/elements"
    received = ros_graph.collect(MapElementArray, topic)
    script = Path(__file__).parent / "ros_scripts" / "map_elements_fixture.py"
    with launched([sys.executable, str(script), topic], tmp_path / "publisher.log"):
        messages = received.wait_for(1, timeout=60.0)
    expected = make_map_element_array()
    got = messages[0]
    assert len(got.elements) == 3
    assert _as_tuple(got) == _as_tuple(expected)
