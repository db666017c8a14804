"""maptr_ros.ros.shutdown: a context is shut down once, and a second call is a no-op."""

from __future__ import annotations

import rclpy
from rclpy.context import Context

from maptr_ros.ros.shutdown import shutdown_rclpy


def test_shutdown_rclpy_shuts_a_context_down_and_then_does_nothing():
    context = Context()
    rclpy.init(args=[], context=context)
    assert rclpy.ok(context=context)
    shutdown_rclpy(context)
    assert not rclpy.ok(context=context)
    shutdown_rclpy(context)  # already shut down (as by a signal): no error
    assert not rclpy.ok(context=context)
