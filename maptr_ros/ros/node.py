"""The ``mapper`` node: six cameras in, a vectorized HD map out.

Camera callbacks decode and validate each message and hand it to the synchroniser; complete
camera sets go into a one-slot mailbox that a worker thread drains, so the newest set always
wins and latency stays bounded when the network is slower than the cameras. Results go out
as ``maptr_msgs/MapElementArray`` on ``/hd_map/elements`` and RViz markers on
``/hd_map/markers``; ``/diagnostics`` reports rates, latencies, drops and bad input.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from maptr_msgs.msg import MapElementArray
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from visualization_msgs.msg import MarkerArray

from maptr_ros.nuscenes_rig import CAMERA_NAMES
from maptr_ros.rig_calibration import default_calibration_path, load_calibration
from maptr_ros.ros.camera_sync import CameraSet, CameraSynchronizer, FrameRejected
from maptr_ros.ros.images import InvalidMessageError
from maptr_ros.ros.messages import diagnostics_msg, elements_msg_to_markers
from maptr_ros.ros.pipeline import CameraInput, MapInference
from maptr_ros.ros.stats import NodeStats
from maptr_ros.ros.topics import (
    CAMERA_INFO_TOPIC,
    COMPRESSED_TOPIC,
    DIAGNOSTICS_TOPIC,
    ELEMENTS_TOPIC,
    IMAGE_TOPIC,
    MARKERS_TOPIC,
)

NODE_NAME = "mapper"


#: The node's parameters: name, default, description, (low, high) for floating point ones.
#: Defaults are repeated in config/mapper.yaml for users; a test keeps the two in step.
PARAMETERS: tuple[tuple[str, object, str, tuple[float, float] | None], ...] = (
    ("cameras", list(CAMERA_NAMES), "camera names, a subset of the model's cameras", None),
    ("image_topic", IMAGE_TOPIC, "sensor_msgs/Image topic pattern", None),
    ("compressed_topic", COMPRESSED_TOPIC, "CompressedImage topic pattern", None),
    ("camera_info_topic", CAMERA_INFO_TOPIC, "CameraInfo topic pattern", None),
    ("input_type", "raw", "'raw' (sensor_msgs/Image) or 'compressed' (JPEG/PNG)", None),
    ("input_qos", "sensor_data", "'sensor_data' (best effort, depth 5) or 'reliable'", None),
    ("checkpoint", "", "model checkpoint; empty: the model shipped in models/", None),
    ("device", "auto", "'auto' (CUDA when present), 'cpu', 'cuda' or 'cuda:N'", None),
    ("precision", "auto", "'auto', 'fp32', 'bf16' or 'fp16'", None),
    ("backend", "auto", "'auto', 'eager', 'compile', 'onnxruntime' or 'reference'", None),
    ("score_threshold", 0.3, "elements scoring below this are not published", (0.0, 1.0)),
    ("sync_slop", 0.06, "largest stamp spread within a camera set, s", (0.0, 1.0)),
    ("camera_timeout", 0.5, "a camera silent for this long is left out, s", (0.01, 60.0)),
    (
        "max_stamp_skew",
        2.0,
        "frames this far from the other cameras are rejected, s",
        (0.01, 3600.0),
    ),
    ("min_cameras", 1, "the fewest cameras a set may have", None),
    ("output_frame", "base_link", "frame_id of the output: the calibration's frame", None),
    ("calibration_file", "", "rig calibration YAML; empty: the shipped nuScenes rig", None),
    ("diagnostics_period", 1.0, "seconds between /diagnostics messages", (0.05, 60.0)),
    (
        "debug_offset_m",
        0.0,
        "shift every output point forward by this (tests only)",
        (-100.0, 100.0),
    ),
)


def default_checkpoint_path() -> Path:
    """The model shipped in ``models/`` (source tree or installed share folder)."""
    from maptr_ros.predictor import default_checkpoint

    return default_checkpoint()


class _LatestSetMailbox:
    """A one-slot mailbox: a new set replaces an unclaimed one, which counts as dropped.

    ``take`` also returns how long the set waited (ms): the queueing the node's latency
    figures keep apart from its own overhead.
    """

    def __init__(self, stats: NodeStats) -> None:
        self._cond = threading.Condition()
        self._set: CameraSet | None = None
        self._put_ns = 0
        self._closed = False
        self._stats = stats

    def put(self, camera_set: CameraSet) -> None:
        with self._cond:
            if self._set is not None:
                self._stats.count("sets_dropped")
            self._set, self._put_ns = camera_set, time.monotonic_ns()
            self._cond.notify()

    def take(self) -> tuple[CameraSet | None, float]:
        """Block until a set is there (returns it and its wait in ms) or the mailbox is
        closed (returns None)."""
        with self._cond:
            while self._set is None and not self._closed:
                self._cond.wait()
            camera_set, self._set = self._set, None
            return camera_set, (time.monotonic_ns() - self._put_ns) * 1e-6

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class MapperNode(Node):
    """Runs MapTR on synchronized camera sets and publishes the vector map."""

    def __init__(self, predictor_factory=None) -> None:
        super().__init__(NODE_NAME)
        self._declare_parameters()
        p = self._param
        self.cameras: list[str] = list(p("cameras"))
        self.output_frame: str = p("output_frame")
        self.rig = load_calibration(p("calibration_file") or default_calibration_path())

        from maptr_ros.predictor import Predictor

        checkpoint = p("checkpoint") or str(default_checkpoint_path())
        factory = predictor_factory or Predictor
        self.predictor = factory(
            checkpoint, device=p("device"), precision=p("precision"), backend=p("backend")
        )
        self.inference = MapInference(
            self.predictor, self.rig, self.output_frame, p("score_threshold"), p("debug_offset_m")
        )
        self.inference.check_cameras(self.cameras)
        self.model_id = self.inference.model_id
        config = self.predictor.config
        self.camera_input = CameraInput(self.rig, config.input_size)

        self.stats = NodeStats(self.cameras)
        self.sync = CameraSynchronizer(
            self.cameras,
            slop_s=p("sync_slop"),
            timeout_s=p("camera_timeout"),
            max_skew_s=p("max_stamp_skew"),
            min_cameras=p("min_cameras"),
        )
        self._sync_lock = threading.Lock()
        self._mailbox = _LatestSetMailbox(self.stats)

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.elements_pub = self.create_publisher(MapElementArray, ELEMENTS_TOPIC, reliable)
        self.markers_pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, reliable)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)

        compressed = p("input_type") == "compressed"
        input_qos = qos_profile_sensor_data
        if p("input_qos") == "reliable":
            input_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        for camera in self.cameras:
            info_topic = p("camera_info_topic").format(camera=camera)
            self.create_subscription(
                CameraInfo,
                info_topic,
                lambda msg, c=camera: self._on_camera_info(c, msg),
                input_qos,
            )
            if compressed:
                topic = p("compressed_topic").format(camera=camera)
                msg_type = CompressedImage
            else:
                topic = p("image_topic").format(camera=camera)
                msg_type = Image
            self.create_subscription(
                msg_type,
                topic,
                lambda msg, c=camera: self._on_image(c, msg),
                input_qos,
            )
        self.create_timer(p("diagnostics_period"), self._publish_diagnostics)
        self._worker = threading.Thread(target=self._run_worker, name="maptr-worker", daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"mapper ready: model {self.model_id} on {getattr(self.predictor, 'device', '?')}, "
            f"cameras {', '.join(self.cameras)} ({p('input_type')} images), "
            f"output {ELEMENTS_TOPIC} in {self.output_frame}"
        )

    # parameters -------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        for name, default, text, value_range in PARAMETERS:
            descriptor = ParameterDescriptor(description=text)
            if value_range is not None:
                low, high = value_range
                descriptor.floating_point_range = [
                    FloatingPointRange(from_value=low, to_value=high)
                ]
            self.declare_parameter(name, default, descriptor)
        for name, allowed in (("input_type", ("raw", "compressed")),
                              ("input_qos", ("sensor_data", "reliable"))):  # fmt: skip
            value = self._param(name)
            if value not in allowed:
                msg = f"parameter {name} must be {' or '.join(map(repr, allowed))}, not {value!r}"
                raise ValueError(msg)

    def _param(self, name: str):
        return self.get_parameter(name).value

    # callbacks --------------------------------------------------------------------------

    def _warn(self, kind: str, text: str) -> None:
        self.stats.count(kind)
        self.get_logger().warning(f"{text} (dropped)", throttle_duration_sec=5.0)

    def _on_camera_info(self, camera: str, msg: CameraInfo) -> None:
        try:
            self.camera_input.on_camera_info(camera, msg)
        except InvalidMessageError as exc:
            self._warn(exc.kind, f"{camera}: {exc}")

    def _on_image(self, camera: str, msg: Image | CompressedImage) -> None:
        self.stats.count_image(camera)
        try:
            frame = self.camera_input.frame(camera, msg, time.monotonic_ns())
            with self._sync_lock:
                camera_set = self.sync.add(frame)
        except (InvalidMessageError, FrameRejected) as exc:
            self._warn(exc.kind, f"{camera}: {exc}")
            return
        if camera_set is None:
            return
        self.stats.count("sets_formed")
        if camera_set.missing:
            self.stats.count("sets_with_missing_cameras")
            self.get_logger().warning(
                f"cameras {', '.join(camera_set.missing)} silent for more than "
                f"{self.sync.timeout_s:.2f} s: running with {len(camera_set.frames)} cameras",
                throttle_duration_sec=5.0,
            )
        self._mailbox.put(camera_set)

    # inference --------------------------------------------------------------------------

    def _run_worker(self) -> None:
        while True:
            camera_set, queued_ms = self._mailbox.take()
            if camera_set is None:
                return
            try:
                self._process(camera_set, queued_ms)
            except Exception as exc:  # a failure on one set must not stop the node
                self.stats.count("inference_errors")
                self.get_logger().error(
                    f"inference failed: {type(exc).__name__}: {exc}", throttle_duration_sec=5.0
                )

    def _process(self, camera_set: CameraSet, queued_ms: float = 0.0) -> None:
        out = self.inference.run(camera_set)
        self.elements_pub.publish(out)
        self.markers_pub.publish(elements_msg_to_markers(out))
        newest_arrival = max(f.received_ns for f in camera_set.frames)
        end_to_end_ms = (time.monotonic_ns() - newest_arrival) * 1e-6
        self.stats.record_result(out.inference_ms, end_to_end_ms, queued_ms)

    # diagnostics ------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        values = self.stats.snapshot()
        stamp_ns = self.get_clock().now().nanoseconds
        with self._sync_lock:
            now_ns = time.monotonic_ns()
            active = self.sync.active_cameras(now_ns)
            offsets = self.sync.latest_offsets_ms(now_ns)
        for camera, (offset_ms, age_ms) in offsets.items():
            values[f"stamp_offset_ms_{camera}"] = round(offset_ms, 1)
            values[f"age_ms_{camera}"] = round(age_ms, 1)
        missing = [c for c in self.cameras if c not in active]
        values["cameras_active"] = ",".join(active)
        values["cameras_missing"] = ",".join(missing)
        level = DiagnosticStatus.OK if not missing else DiagnosticStatus.WARN
        text = "ok" if not missing else f"missing cameras: {', '.join(missing)}"
        self.diagnostics_pub.publish(
            diagnostics_msg(stamp_ns, f"{NODE_NAME}: map inference", values, level, text)
        )

    def destroy_node(self) -> None:
        """Stop the worker (it finishes the set in progress) and destroy the node."""
        self._mailbox.close()
        self._worker.join(timeout=1.5)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Console script ``mapper`` (``ros2 run maptr_ros mapper``)."""
    rclpy.init(args=args)
    try:
        node = MapperNode()
    except KeyboardInterrupt:  # interrupted while loading the model
        rclpy.try_shutdown()
        return
    except Exception as exc:  # start-up errors: one clear line, no traceback
        if not rclpy.ok():  # SIGTERM while starting: a shutdown, not an error
            return
        print(f"[mapper] error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        sys.exit(1)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
