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

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from maptr_msgs.msg import MapElementArray
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from visualization_msgs.msg import MarkerArray

from maptr_ros.calibration import (
    CalibrationError,
    RigCalibration,
    default_calibration_path,
    load_calibration,
)
from maptr_ros.rig import CAMERA_NAMES
from maptr_ros.ros.camera_sync import CameraFrame, CameraSet, CameraSynchronizer, FrameRejected
from maptr_ros.ros.images import (
    InvalidMessageError,
    compressed_image_to_rgb,
    intrinsics_from_camera_info,
    raw_image_to_rgb,
)
from maptr_ros.ros.messages import (
    diagnostics_msg,
    elements_msg_to_markers,
    elements_to_msg,
    stamp_to_ns,
)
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
    ("checkpoint", "", "model checkpoint; empty: the model shipped in models/", None),
    ("device", "auto", "'auto' (CUDA when present), 'cpu', 'cuda' or 'cuda:N'", None),
    ("precision", "auto", "'auto', 'fp32', 'bf16' or 'fp16'", None),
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
    from maptr_ros.predictor import DEFAULT_CHECKPOINT

    return Path(DEFAULT_CHECKPOINT)


class _LatestSetMailbox:
    """A one-slot mailbox: a new set replaces an unclaimed one, which counts as dropped."""

    def __init__(self, stats: NodeStats) -> None:
        self._cond = threading.Condition()
        self._set: CameraSet | None = None
        self._closed = False
        self._stats = stats

    def put(self, camera_set: CameraSet) -> None:
        with self._cond:
            if self._set is not None:
                self._stats.count("sets_dropped")
            self._set = camera_set
            self._cond.notify()

    def take(self) -> CameraSet | None:
        """Block until a set is there (returns it) or the mailbox is closed (returns None)."""
        with self._cond:
            while self._set is None and not self._closed:
                self._cond.wait()
            camera_set, self._set = self._set, None
            return camera_set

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
        self.score_threshold: float = p("score_threshold")
        self.debug_offset_m: float = p("debug_offset_m")
        self.rig = self._load_rig(p("calibration_file"))
        missing = [c for c in self.cameras if c not in self.rig.cameras]
        if missing:
            msg = f"cameras {', '.join(missing)} are not in the calibration file"
            raise CalibrationError(msg)

        from maptr_ros.predictor import Predictor

        checkpoint = p("checkpoint") or str(default_checkpoint_path())
        factory = predictor_factory or Predictor
        self.predictor = factory(checkpoint, device=p("device"), precision=p("precision"))
        model_cameras = list(self.predictor.config.camera_names)
        unknown = [c for c in self.cameras if c not in model_cameras]
        if unknown:
            msg = f"cameras {', '.join(unknown)} are not cameras of the model ({model_cameras})"
            raise CalibrationError(msg)
        self.model_cameras = model_cameras
        self.model_id = str(getattr(self.predictor, "model_id", Path(checkpoint).stem))
        self.T_camera_from_bev = {c: self.rig.T_camera_from_bev(c) for c in self.cameras}

        self.stats = NodeStats(self.cameras)
        self.sync = CameraSynchronizer(
            self.cameras,
            slop_s=p("sync_slop"),
            timeout_s=p("camera_timeout"),
            max_skew_s=p("max_stamp_skew"),
            min_cameras=p("min_cameras"),
        )
        self._sync_lock = threading.Lock()
        self._camera_info: dict[str, tuple[np.ndarray, int, int]] = {}
        self._mailbox = _LatestSetMailbox(self.stats)

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.elements_pub = self.create_publisher(MapElementArray, ELEMENTS_TOPIC, reliable)
        self.markers_pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, reliable)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)

        compressed = p("input_type") == "compressed"
        for camera in self.cameras:
            info_topic = p("camera_info_topic").format(camera=camera)
            self.create_subscription(
                CameraInfo,
                info_topic,
                lambda msg, c=camera: self._on_camera_info(c, msg),
                qos_profile_sensor_data,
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
                qos_profile_sensor_data,
            )
        self.create_timer(p("diagnostics_period"), self._publish_diagnostics)
        self._worker = threading.Thread(target=self._run_worker, name="maptr-worker", daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"mapper ready: model {self.model_id} on {getattr(self.predictor, 'device', '?')}, "
            f"cameras "
            f"{', '.join(self.cameras)} ({p('input_type')} images), output {ELEMENTS_TOPIC} "
            f"in {self.output_frame}"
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
        input_type = self._param("input_type")
        if input_type not in {"raw", "compressed"}:
            msg = f"parameter input_type must be 'raw' or 'compressed', not {input_type!r}"
            raise ValueError(msg)

    def _param(self, name: str):
        return self.get_parameter(name).value

    def _load_rig(self, path: str) -> RigCalibration:
        return load_calibration(path or default_calibration_path())

    # callbacks --------------------------------------------------------------------------

    def _warn(self, kind: str, text: str) -> None:
        self.stats.count(kind)
        self.get_logger().warning(f"{text} (dropped)", throttle_duration_sec=5.0)

    def _on_camera_info(self, camera: str, msg: CameraInfo) -> None:
        try:
            self._camera_info[camera] = intrinsics_from_camera_info(msg)
        except InvalidMessageError as exc:
            self._warn(exc.kind, f"{camera}: {exc}")

    def _intrinsics(self, camera: str, width: int, height: int) -> np.ndarray:
        """The camera matrix for an image of ``width`` x ``height`` (CameraInfo, else file)."""
        if camera in self._camera_info:
            k, info_w, info_h = self._camera_info[camera]
        else:
            calib = self.rig.cameras[camera]
            if calib.intrinsics is None:
                msg = f"{camera}: no CameraInfo received yet and none in the calibration file"
                raise InvalidMessageError("no_camera_info", msg)
            k, info_w, info_h = calib.camera_matrix, calib.width, calib.height
        sx, sy = width / info_w, height / info_h
        if abs(sx - sy) > 0.02:
            msg = (
                f"{camera}: image {width}x{height} does not have the aspect of its CameraInfo "
                f"{info_w}x{info_h}"
            )
            raise InvalidMessageError("bad_size", msg)
        scaled = k.copy()
        scaled[0] *= sx
        scaled[1] *= sy
        # pixel centres: u' + 0.5 = (u + 0.5) * s
        scaled[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        scaled[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return scaled

    def _jpeg_reduction(self, camera: str) -> int:
        """The largest JPEG decode reduction that still leaves at least the input size."""
        if camera in self._camera_info:
            _, width, height = self._camera_info[camera]
        else:
            width, height = self.rig.cameras[camera].width, self.rig.cameras[camera].height
        input_h, input_w = self.predictor.config.input_size
        scale = self.predictor.config.image_scale
        need_w, need_h = min(input_w, width * scale), min(input_h, height * scale)
        for reduction in (8, 4, 2):
            if width / reduction >= need_w and height / reduction >= need_h:
                return reduction
        return 1

    def _on_image(self, camera: str, msg: Image | CompressedImage) -> None:
        received_ns = time.monotonic_ns()
        self.stats.count_image(camera)
        try:
            if isinstance(msg, CompressedImage):
                image = compressed_image_to_rgb(msg, self._jpeg_reduction(camera))
            else:
                image = raw_image_to_rgb(msg)
            intrinsics = self._intrinsics(camera, image.shape[1], image.shape[0])
            frame = CameraFrame(
                camera, stamp_to_ns(msg.header.stamp), image, intrinsics, received_ns
            )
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
            camera_set = self._mailbox.take()
            if camera_set is None:
                return
            try:
                self._process(camera_set)
            except Exception as exc:  # a failure on one set must not stop the node
                self.stats.count("inference_errors")
                self.get_logger().error(
                    f"inference failed: {type(exc).__name__}: {exc}", throttle_duration_sec=5.0
                )

    def _process(self, camera_set: CameraSet) -> None:
        by_camera = {f.camera: f for f in camera_set.frames}
        images, intrinsics, extrinsics = [], [], []
        eye = np.eye(4)
        for camera in self.model_cameras:
            frame = by_camera.get(camera)
            images.append(None if frame is None else frame.image)
            intrinsics.append(np.eye(3) if frame is None else frame.intrinsics)
            extrinsics.append(self.T_camera_from_bev.get(camera, eye))
        camera_mask = np.array([c in by_camera for c in self.model_cameras])
        start = time.perf_counter()
        elements = self.predictor.predict(
            images, intrinsics, extrinsics, camera_mask, score_threshold=self.score_threshold
        )
        inference_ms = (time.perf_counter() - start) * 1e3
        if self.debug_offset_m:
            from maptr_ros.elements import MapElement

            shift = np.array([0.0, self.debug_offset_m])  # BEV y is base_link x (forward)
            elements = [
                MapElement(e.class_id, e.pts_bev + shift, e.score, e.closed) for e in elements
            ]
        out = elements_to_msg(
            elements,
            self.rig.T_base_from_bev,
            camera_set.stamp_ns,
            self.output_frame,
            self.model_id,
            camera_set.cameras,
            inference_ms,
        )
        self.elements_pub.publish(out)
        self.markers_pub.publish(elements_msg_to_markers(out))
        newest_arrival = max(f.received_ns for f in camera_set.frames)
        self.stats.record_result(inference_ms, (time.monotonic_ns() - newest_arrival) * 1e-6)

    # diagnostics ------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        values = self.stats.snapshot()
        now_ns = self.get_clock().now().nanoseconds
        with self._sync_lock:
            active = self.sync.active_cameras(time.monotonic_ns())
        missing = [c for c in self.cameras if c not in active]
        values["cameras_active"] = ",".join(active)
        values["cameras_missing"] = ",".join(missing)
        level = DiagnosticStatus.OK if not missing else DiagnosticStatus.WARN
        text = "ok" if not missing else f"missing cameras: {', '.join(missing)}"
        self.diagnostics_pub.publish(
            diagnostics_msg(now_ns, f"{NODE_NAME}: map inference", values, level, text)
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
    except Exception as exc:  # start-up errors: one clear line, no traceback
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
