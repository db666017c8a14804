"""Helpers for tests against a real ROS 2 graph: spin a node, collect messages, launch nodes.

The environment (domain id, localhost discovery) is set by ``conftest.py``; everything here
talks to real DDS.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile


@dataclass
class RosTestGraph:
    """An rclpy context with one helper node spun by a background executor thread."""

    context: Context
    node: Node
    executor: SingleThreadedExecutor
    thread: threading.Thread

    @classmethod
    def start(cls, name: str = "test_harness") -> RosTestGraph:
        """Initialise rclpy in a fresh context and spin a helper node in the background."""
        context = Context()
        rclpy.init(context=context)
        node = rclpy.create_node(name, context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        thread = threading.Thread(target=executor.spin, daemon=True)
        thread.start()
        return cls(context, node, executor, thread)

    def stop(self) -> None:
        """Stop spinning, destroy the node and shut the context down."""
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=2.0)

    def collect(self, msg_type: type, topic: str, qos: QoSProfile | int = 10) -> Collector:
        """Subscribe to a topic and keep every message received (thread-safe)."""
        collector = Collector()
        collector.subscription = self.node.create_subscription(msg_type, topic, collector.add, qos)
        return collector

    def wait_for_publisher(self, topic: str, timeout: float = 10.0) -> None:
        """Block until some process publishes ``topic``; raises TimeoutError otherwise."""
        wait_until(lambda: self.node.count_publishers(topic) > 0, timeout, f"publisher of {topic}")

    def wait_for_subscriber(self, topic: str, timeout: float = 10.0) -> None:
        """Block until some process subscribes to ``topic``; raises TimeoutError otherwise."""
        wait_until(
            lambda: self.node.count_subscribers(topic) > 0, timeout, f"subscriber of {topic}"
        )

    def call(self, service_type: type, name: str, request: Any, timeout: float = 30.0) -> Any:
        """Call service ``name`` from the helper node and return its response; raises
        TimeoutError when the service is not there or does not answer within ``timeout``."""
        client = self.node.create_client(service_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"no service {name} within {timeout:.0f} s")
            future = client.call_async(request)
            wait_until(future.done, timeout, f"{name} to answer")
            return future.result()
        finally:
            self.node.destroy_client(client)


@dataclass
class Collector:
    """Messages received on one subscription, in arrival order with arrival times."""

    messages: list[Any] = field(default_factory=list)
    arrival_times: list[float] = field(default_factory=list)
    subscription: Any = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, msg: Any) -> None:
        """Subscription callback."""
        with self._lock:
            self.messages.append(msg)
            self.arrival_times.append(time.monotonic())

    def wait_for(self, count: int = 1, timeout: float = 10.0) -> list[Any]:
        """Wait until ``count`` messages arrived; returns a copy of all of them."""
        wait_until(lambda: len(self.messages) >= count, timeout, f"{count} message(s)")
        with self._lock:
            return list(self.messages)


def wait_until(predicate: Callable[[], bool], timeout: float, what: str) -> None:
    """Poll ``predicate`` every 20 ms until it holds; TimeoutError naming ``what`` otherwise."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            msg = f"timed out after {timeout:.1f} s waiting for {what}"
            raise TimeoutError(msg)
        time.sleep(0.02)


def console_script(name: str) -> str:
    """Path of a console script installed in this interpreter's environment."""
    candidate = Path(sys.prefix) / "bin" / name
    if candidate.exists():
        return str(candidate)
    found = shutil.which(name)
    if found is None:
        msg = f"console script {name!r} is not installed"
        raise FileNotFoundError(msg)
    return found


def process_env(env: dict[str, str] | None = None, unset: Sequence[str] = ()) -> dict[str, str]:
    """This process's environment with ``env`` added and the ``unset`` names removed."""
    full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
    for name in unset:
        full_env.pop(name, None)
    return full_env


@contextmanager
def launched(
    command: Sequence[str],
    log_path: Path,
    env: dict[str, str] | None = None,
    unset: Sequence[str] = (),
) -> Iterator[subprocess.Popen[bytes]]:
    """Run a command (e.g. ``[console_script('mapper'), '--ros-args', ...]``) for a test.

    Output goes to ``log_path``; ``env`` adds variables, ``unset`` removes them (e.g. the
    suite's ``FASTDDS_BUILTIN_TRANSPORTS`` for a test of the default transport). On exit the
    process gets SIGINT, then SIGKILL after 5 s; its log is printed if the test failed so
    the reason is visible.
    """
    full_env = process_env(env, unset)
    with log_path.open("wb") as log:
        proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=full_env)
        try:
            yield proc
        except BaseException:
            print(f"--- log of {command[0]} ---\n{log_path.read_text(errors='replace')}")
            raise
        finally:
            stop_process(proc)


def stop_process(proc: subprocess.Popen[bytes], timeout: float = 5.0) -> int:
    """SIGINT a process, wait, then kill it; returns its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode
