"""What keeps the node's memory bounded: its spin loop and glibc's malloc arenas.

A real rclpy context and executor: a timer runs 300 callbacks while the loop spins on one
future, as the mapper spins on ``finalized`` for as long as it runs.
"""

from __future__ import annotations

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.task import Future

from maptr_ros.ros.memory import limit_malloc_arenas, resident_mib, start_memory_trace
from maptr_ros.ros.shutdown import spin_until_done

ROUNDS = 300


def spin_on_a_future(spin) -> int:
    """Spin with ``spin(executor, future)`` until a timer has run ``ROUNDS`` times; how
    many done-callbacks the future held just before it completed."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("spin_test", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    future = Future(executor=executor)
    held = []

    def tick() -> None:
        if len(held) < ROUNDS:
            held.append(len(future._callbacks))  # rclpy's list of done-callbacks
        elif not future.done():
            future.set_result(True)

    node.create_timer(0.0005, tick)
    try:
        spin(executor, future)
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert future.done()
    return held[-1]


def test_spinning_until_a_future_is_done_keeps_one_callback_on_it():
    assert spin_on_a_future(spin_until_done) == 1
    # what the loop replaces: one more done-callback per round
    rclpy_held = spin_on_a_future(lambda e, f: e.spin_until_future_complete(f))
    assert rclpy_held >= ROUNDS


def test_malloc_arenas_are_capped_unless_the_user_set_malloc_arena_max():
    assert limit_malloc_arenas(environ={}) is True  # glibc (the project's Linux)
    assert limit_malloc_arenas(environ={"MALLOC_ARENA_MAX": "4"}) is False


def test_the_memory_trace_starts_only_with_a_period():
    said: list[str] = []
    assert not start_memory_trace(said.append, environ={})
    assert not start_memory_trace(said.append, environ={"MAPTR_MEMORY_TRACE": "soon"})
    assert said == ["MAPTR_MEMORY_TRACE='soon' is not a number of seconds"]
    assert resident_mib() > 0
