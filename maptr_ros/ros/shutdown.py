"""Spinning until a node is done, and shutting an rclpy context down when a signal may
already have done it."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rclpy.context import Context
    from rclpy.executors import Executor
    from rclpy.task import Future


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


def spin_until_done(executor: Executor, future: Future) -> None:
    """Run ``executor``'s callbacks until ``future`` is done or its context shuts down.

    Not ``Executor.spin_until_future_complete``: in rclpy (jazzy) every one of its rounds
    adds a done-callback to the future, so a node that spins for hours on one future keeps
    one more callback per callback it runs (six cameras at 10 Hz with TF: over 100 a
    second). Here the future gets one.
    """
    future.add_done_callback(lambda _: executor.wake())
    while executor.context.ok() and not future.done():
        executor.spin_once()
