"""Replaying a bag over DDS with its recorded timing, recording what the node answers.

Messages are published as the bag's CDR bytes (no decoding) at their log times divided by
the rate, with ``/clock`` following the bag's time. The node's outputs (``/hd_map/elements``,
``/hd_map/markers``, ``/diagnostics``) are recorded into an output bag, their log times on
the bag's timeline. ``start_node`` launches the ``mapper`` console script for the replay,
with the bag's own calibration.

``lockstep`` paces the replay by the node's answers as well as by the clock: the images of a
camera set go out only once the node has answered the set before it (or a timeout passed,
which is reported), and the bag's time stands still meanwhile. Nothing is dropped however
slow the machine, so a regression check through the live node compares every frame.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import BagWriter, ReadReport, message_class, read_bag
from maptr_ros.bag.recorded_rig import rig_from_bag
from maptr_ros.camera.rig_calibration import save_calibration
from maptr_ros.ros.shutdown import shutdown_rclpy
from maptr_ros.ros.topics import (
    CLOCK_TOPIC,
    COMPRESSED_TOPIC,
    DIAGNOSTICS_TOPIC,
    ELEMENTS_TOPIC,
    MARKERS_TOPIC,
    TF_STATIC_TOPIC,
)

RECORDED_TOPICS = (
    (ELEMENTS_TOPIC, "maptr_msgs/msg/MapElementArray"),
    (MARKERS_TOPIC, "visualization_msgs/msg/MarkerArray"),
    (DIAGNOSTICS_TOPIC, "diagnostic_msgs/msg/DiagnosticArray"),
)


@dataclass
class ReplaySummary:
    """What a replay published and recorded, and the node's last diagnostics."""

    published: Counter[str] = field(default_factory=Counter)
    recorded: Counter[str] = field(default_factory=Counter)
    diagnostics: dict[str, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    node_exit_code: int | None = None


def _mapper_command(
    checkpoint: str | None, calibration: Path, compressed: bool, node_params: dict[str, Any]
) -> list[str]:
    script = Path(sys.prefix) / "bin" / "mapper"
    command = [str(script) if script.exists() else shutil.which("mapper") or "mapper"]
    params = {
        "calibration_file": str(calibration),
        "input_type": "compressed" if compressed else "raw",
        **({"checkpoint": checkpoint} if checkpoint else {}),
        **node_params,
    }
    command.append("--ros-args")
    for key, value in params.items():
        command += ["-p", f"{key}:={value}"]
    return command


def replay(
    bag: str | Path,
    rate: float = 1.0,
    record: str | Path | None = None,
    start_node: bool = False,
    checkpoint: str | None = None,
    node_params: dict[str, Any] | None = None,
    linger_s: float = 3.0,
    wait_for_node_s: float = 120.0,
    progress: bool = True,
    node_log: str | Path | None = None,
    lockstep: bool = False,
    lockstep_timeout_s: float = 60.0,
) -> ReplaySummary:
    """Publish ``bag`` with its timing (scaled by ``rate``) and record the node's outputs.

    With ``lockstep``, a camera set is published only once the node has answered the one
    before (``/hd_map/elements``), waiting at most ``lockstep_timeout_s`` per set.
    """
    if rate <= 0:
        msg = f"rate must be positive, not {rate}"
        raise BagError(msg)
    bag = Path(bag)
    summary = ReplaySummary()
    report = ReadReport(bag)
    topics = _topic_types(bag)
    lock = threading.Lock()  # the summary and the output bag, shared with the executor
    timeline = _Timeline(rate)
    process = None
    # Unwinds in reverse: the mapper stops, then ROS, then the output bag closes.
    with contextlib.ExitStack() as stack:
        tmpdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="maptr-replay-")))
        writer = stack.enter_context(_output_bag(record, lock))
        node = stack.enter_context(_replay_node())
        _Recorder(summary, writer, timeline, lock).subscribe(node)
        if start_node:
            process = stack.enter_context(
                _mapper_process(bag, topics, rate, checkpoint, node_params, tmpdir, node_log)
            )
            cameras = topics.camera_topics()
            _wait_for_subscriber(node, cameras[0] if cameras else None, process, wait_for_node_s)
        publishers = _create_publishers(node, topics)
        if start_node:  # it subscribes to every camera: wait for each, not the first seen
            _wait_for_matches(node, publishers, timeout_s=30.0, every_camera=True)
        else:
            _wait_for_matches(node, publishers, timeout_s=2.0)
        pacer = None
        if lockstep:
            pacer = _Lockstep(summary, lock, _camera_period_s(topics), lockstep_timeout_s)
        _play(node, bag, report, topics, publishers, timeline, summary, pacer, progress)
        if pacer is not None:
            pacer.wait_for_last_set()
        time.sleep(linger_s)  # the node answers the last sets and reports its diagnostics
    if process is not None:
        summary.node_exit_code = process.returncode
    summary.problems = [*report.problems, *summary.problems]
    return summary


class _Timeline:
    """The bag's time as the replay plays it: ``bag0`` (ns) at the monotonic wall time
    ``wall0`` (ns), running ``rate`` times as fast as the wall clock."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.wall0 = time.monotonic_ns()
        self.bag0 = 0

    def start(self, bag_ns: int) -> None:
        """The bag's time ``bag_ns`` is now."""
        self.wall0, self.bag0 = time.monotonic_ns(), bag_ns

    def now_ns(self) -> int:
        """The bag's time now."""
        return self.bag0 + int((time.monotonic_ns() - self.wall0) * self.rate)

    def hold(self, waited_ns: int) -> None:
        """The bag's time stood still for ``waited_ns`` of wall time."""
        self.wall0 += waited_ns

    def sleep_until(self, bag_ns: int) -> None:
        """Sleep until the bag's time ``bag_ns`` (at once if it has passed)."""
        due_ns = (bag_ns - self.bag0) / self.rate
        delay = due_ns - (time.monotonic_ns() - self.wall0)
        if delay > 0:
            time.sleep(delay * 1e-9)


@contextlib.contextmanager
def _output_bag(record: str | Path | None, lock: threading.Lock) -> Iterator[BagWriter | None]:
    """The bag the outputs are recorded into (None without ``record``); it closes holding
    ``lock``, under which the executor's thread writes into it."""
    if not record:
        yield None
        return
    closing = contextlib.ExitStack()
    writer = closing.enter_context(BagWriter(record))
    try:
        yield writer
    finally:
        with lock:
            closing.close()


@contextlib.contextmanager
def _replay_node() -> Iterator[Any]:
    """A node in an rclpy context of its own, spun by an executor on a daemon thread."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    context = Context()
    rclpy.init(args=[], context=context)  # not sys.argv: its NAME:=VALUE are ours
    node = rclpy.create_node("maptr_bag_replay", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        yield node
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        shutdown_rclpy(context)


class _Recorder:
    """The node's outputs as they arrive (on the executor's thread): counted in ``summary``,
    written into ``writer`` (if any) at the bag's time, the last diagnostics kept."""

    def __init__(
        self,
        summary: ReplaySummary,
        writer: BagWriter | None,
        timeline: _Timeline,
        lock: threading.Lock,
    ) -> None:
        self.summary = summary
        self.writer = writer
        self.timeline = timeline
        self.lock = lock

    def subscribe(self, node: Any) -> None:
        """Subscribe ``node`` to the ``RECORDED_TOPICS`` (raw CDR)."""
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        for topic, msgtype in RECORDED_TOPICS:
            node.create_subscription(
                message_class(msgtype),
                topic,
                functools.partial(self.on_output, topic, msgtype),
                QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
                raw=True,
            )

    def on_output(self, topic: str, msgtype: str, data: bytes) -> None:
        """Record one output message (``data``: its CDR bytes)."""
        with self.lock:
            self.summary.recorded[topic] += 1
            if self.writer is not None:
                self.writer.write_cdr(topic, msgtype, data, self.timeline.now_ns())
            if topic == DIAGNOSTICS_TOPIC:
                decoded = _decode(msgtype, data)
                for status in decoded.status:
                    self.summary.diagnostics = {kv.key: kv.value for kv in status.values}


@contextlib.contextmanager
def _mapper_process(
    bag: Path,
    topics: _BagTopics,
    rate: float,
    checkpoint: str | None,
    node_params: dict[str, Any] | None,
    tmpdir: Path,
    node_log: str | Path | None,
) -> Iterator[subprocess.Popen]:
    """The ``mapper`` node launched with the bag's calibration, its output written to
    ``node_log`` (by default a file in ``tmpdir``); stopped on exit."""
    calibration = tmpdir / "rig.yaml"
    save_calibration(calibration, rig_from_bag(bag))
    # a camera counts as silent after three of the bag's camera periods
    timeout = max(0.5, 3.0 * _camera_period_s(topics) / rate)
    params = {"camera_timeout": round(timeout, 3), **(node_params or {})}
    compressed = any(t.endswith("/compressed") for t in topics.counts)
    command = _mapper_command(checkpoint, calibration, compressed, params)
    with open(node_log or tmpdir / "mapper.log", "wb") as log:
        process = subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ)
        )
        try:
            yield process
        finally:
            stop_process(process)


def stop_process(process: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGINT a running ``process`` (as Ctrl-C does) and wait for it; kill it after
    ``timeout_s``."""
    if process.poll() is not None:
        return
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def _create_publishers(node: Any, topics: _BagTopics) -> dict[str, Any]:
    """A publisher of each of the bag's topics (``/tf_static`` latched), by topic."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    publishers: dict[str, Any] = {}
    for topic, msgtype in topics.types.items():
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        if topic == TF_STATIC_TOPIC:
            qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        publishers[topic] = node.create_publisher(message_class(msgtype), topic, qos)
    return publishers


def _play(
    node: Any,
    bag: Path,
    report: ReadReport,
    topics: _BagTopics,
    publishers: dict[str, Any],
    timeline: _Timeline,
    summary: ReplaySummary,
    pacer: _Lockstep | None,
    progress: bool,
) -> None:
    """Publish every message of ``bag`` at its time on ``timeline`` (held back by ``pacer``
    in lockstep), and ``/clock`` at least every 10 ms of the bag's time."""
    from rosgraph_msgs.msg import Clock

    clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, 10)
    messages = read_bag(bag, report=report)
    first = True
    last_clock = -1
    total = sum(topics.counts.values())
    bar = tqdm(total=total, desc=f"replay x{timeline.rate:g}", unit="msg", disable=not progress)
    for message in messages:
        if first:
            timeline.start(message.log_time_ns)
            first = False
        if pacer is not None:
            pacer.wait_before(message, timeline)
        timeline.sleep_until(message.log_time_ns)
        publishers[message.topic].publish(message.current_cdr())
        summary.published[message.topic] += 1
        if message.log_time_ns - last_clock >= 10_000_000:
            stamp = Clock()
            stamp.clock.sec, stamp.clock.nanosec = divmod(message.log_time_ns, 1_000_000_000)
            clock_pub.publish(stamp)
            last_clock = message.log_time_ns
        bar.update()
    bar.close()


class _Lockstep:
    """Holds each camera set back until the node has answered the sets before it, at most
    ``timeout_s`` per set (a set left unanswered is reported in ``summary.problems``)."""

    def __init__(
        self,
        summary: ReplaySummary,
        lock: threading.Lock,
        camera_period_s: float,
        timeout_s: float,
    ) -> None:
        self.summary = summary
        self.lock = lock
        self.timeout_s = timeout_s
        self.sets = _SetCounter(camera_period_s)
        self.given_up = 0

    def wait_before(self, message: Any, timeline: _Timeline) -> None:
        """Before ``message`` is published: if it starts a set, wait for the answer to the
        set before, the bag's time standing still meanwhile."""
        if not self.sets.starts_set(message):
            return
        waited_ns, answered = _wait_for_answers(
            self.summary, self.lock, self.sets.count - 1 - self.given_up, self.timeout_s
        )
        timeline.hold(waited_ns)
        if not answered:
            self.given_up += 1
            self.summary.problems.append(
                f"lockstep: no answer to camera set {self.sets.count - 2} within "
                f"{self.timeout_s:g} s; went on"
            )

    def wait_for_last_set(self) -> None:
        """After the last message: wait for the answer to the last set."""
        wanted = self.sets.count - self.given_up
        if not _wait_for_answers(self.summary, self.lock, wanted, self.timeout_s)[1]:
            self.summary.problems.append(
                f"lockstep: no answer to the last camera set {self.sets.count - 1}"
            )


class _SetCounter:
    """Which camera messages start a new camera set: the first image after a gap of more
    than half the camera period since the current set's first image."""

    def __init__(self, camera_period_s: float) -> None:
        self.gap_ns = int(camera_period_s * 0.5e9)
        self.count = 0
        self._set_start_ns: int | None = None

    def starts_set(self, message: Any) -> bool:
        """Whether ``message`` is the first image of a new set (counted)."""
        if not message.topic.endswith(("/image_raw", "/compressed")):
            return False
        start = self._set_start_ns
        if start is not None and message.log_time_ns - start <= self.gap_ns:
            return False
        self._set_start_ns = message.log_time_ns
        self.count += 1
        return True


def _wait_for_answers(
    summary: ReplaySummary, lock: threading.Lock, wanted: int, timeout_s: float
) -> tuple[int, bool]:
    """Wait until the node has published ``wanted`` answers; (waited ns, whether it did)."""
    start = time.monotonic_ns()
    deadline = start + int(timeout_s * 1e9)
    while True:
        with lock:
            done = summary.recorded[ELEMENTS_TOPIC] >= wanted
        if done or time.monotonic_ns() > deadline:
            return time.monotonic_ns() - start, done
        time.sleep(0.002)


def _decode(msgtype: str, data: bytes) -> Any:
    from rclpy.serialization import deserialize_message

    return deserialize_message(data, message_class(msgtype))


@dataclass(frozen=True)
class _BagTopics:
    """Message counts and types by topic, and the bag's duration."""

    counts: Counter[str]
    types: dict[str, str]
    duration_s: float

    def camera_topics(self) -> list[str]:
        """The image topics (raw or compressed), in the bag's order."""
        return [t for t in self.counts if t.endswith(("/image_raw", "/compressed"))]


def _topic_types(bag: Path) -> _BagTopics:
    """Message counts and types per topic, and the bag's duration."""
    from rosbags.rosbag2 import Reader

    try:
        with Reader(bag) as reader:
            counts = Counter({c.topic: c.msgcount for c in reader.connections})
            types = {c.topic: c.msgtype for c in reader.connections}
            return _BagTopics(counts, types, reader.duration * 1e-9)
    except Exception:  # a damaged bag: count while reading instead
        counts = Counter()
        types = {}
        first = last = None
        for message in read_bag(bag):
            counts[message.topic] += 1
            types[message.topic] = message.msgtype
            first = message.log_time_ns if first is None else first
            last = message.log_time_ns
        return _BagTopics(counts, types, ((last or 0) - (first or 0)) * 1e-9)


def _camera_period_s(topics: _BagTopics) -> float:
    """Seconds between two images of one camera (the bag's camera rate)."""
    images = [n for t, n in topics.counts.items() if t.endswith(("/image_raw", "/compressed"))]
    if not images or max(images) < 2:
        return 0.5
    return topics.duration_s / (max(images) - 1)


def _wait_for_matches(
    node: Any, publishers: dict[str, Any], timeout_s: float, every_camera: bool = False
) -> None:
    """Give subscribers of the camera topics time to match (a message before is lost):
    those the graph already shows, or with ``every_camera`` (a node started for the
    replay, which subscribes to all of them) every image and camera_info topic."""
    suffixes = ("/image_raw", "/compressed") + (("/camera_info",) if every_camera else ())
    cameras = [p for t, p in publishers.items() if t.endswith(suffixes)]
    wanted = (
        cameras
        if every_camera
        else [p for p in cameras if node.count_subscribers(p.topic_name) > 0]
    )
    deadline = time.monotonic() + timeout_s
    while any(p.get_subscription_count() == 0 for p in wanted) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # new connections deliver their first large messages late


def _wait_for_subscriber(node: Any, topic: str | None, process: Any, timeout_s: float) -> None:
    """Wait until the launched node subscribes to the bag's camera topic (its model loaded)."""
    topic = topic or COMPRESSED_TOPIC.format(camera="CAM_FRONT")
    deadline = time.monotonic() + timeout_s
    while node.count_subscribers(topic) == 0:
        if process.poll() is not None:
            msg = f"the mapper node exited with code {process.returncode} before the replay"
            raise BagError(msg)
        if time.monotonic() > deadline:
            msg = f"the mapper node did not subscribe to {topic} within {timeout_s:.0f} s"
            raise BagError(msg)
        time.sleep(0.05)
    time.sleep(0.5)  # the other subscriptions of the node come up right after the first
