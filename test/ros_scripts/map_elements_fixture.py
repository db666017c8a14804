"""A deterministic MapElementArray, and a publisher process for cross-process tests.

Run as a script: publishes the fixture on the topic given as argument every 100 ms.
"""

from __future__ import annotations

import sys

from geometry_msgs.msg import Point
from maptr_msgs.msg import MapElement, MapElementArray


def make_map_element_array() -> MapElementArray:
    """Three elements, one per class, with every field set to a distinct value."""
    msg = MapElementArray()
    msg.header.stamp.sec = 1533151603
    msg.header.stamp.nanosec = 512404000
    msg.header.frame_id = "base_link"
    msg.model_id = "nano-test-0123abcd"
    msg.cameras = ["CAM_FRONT", "CAM_FRONT_LEFT", "CAM_BACK"]
    msg.inference_ms = 41.25
    specs = [
        (MapElement.DIVIDER, "divider", 0.875, False, [(1.0, 2.0), (5.5, 2.25), (10.0, 2.5)]),
        (MapElement.PED_CROSSING, "ped_crossing", 0.5, True, [(3, -4), (7, -4), (7, 4), (3, 4)]),
        (MapElement.BOUNDARY, "boundary", 0.125, False, [(-20.0, -7.5), (25.0, -7.75)]),
    ]
    for class_id, label, score, closed, pts in specs:
        element = MapElement()
        element.class_id = class_id
        element.label = label
        element.score = score
        element.closed = closed
        element.points = [
            Point(x=float(x), y=float(y), z=0.25 * i) for i, (x, y) in enumerate(pts)
        ]
        msg.elements.append(element)
    return msg


def main() -> None:
    """Publish the fixture on ``sys.argv[1]`` until interrupted."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    node = rclpy.create_node("map_elements_fixture_publisher")
    publisher = node.create_publisher(MapElementArray, sys.argv[1], 10)
    node.create_timer(0.1, lambda: publisher.publish(make_map_element_array()))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
