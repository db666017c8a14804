"""Shutting an rclpy context down when a signal may already have done it."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rclpy.context import Context


def shutdown_rclpy(context: Context | None = None) -> None:
    """Shut ``context`` (default: rclpy's global one) down, if a signal has not already.

    rclpy's SIGINT/SIGTERM handler shuts contexts down from its own thread, so between
    ``try_shutdown``'s check and its ``shutdown`` the context can go, and ``shutdown`` then
    raises "rcl_shutdown already called": a clean exit, not an error.
    """
    import rclpy  # here, not at the top: the bag tools import this without starting ROS

    try:
        rclpy.try_shutdown(context=context)
    except Exception:
        if rclpy.ok(context=context):
            raise
