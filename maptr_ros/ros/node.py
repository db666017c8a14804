"""The ``mapper`` node: a rig's cameras in (nuScenes' six, or the rig a model was trained
for), a vectorized HD map out.

Camera callbacks decode and validate each message and hand it to the synchroniser; complete
camera sets go into a one-slot mailbox (``maptr_ros.ros.mailbox``) that a worker thread
drains, so the newest set always wins and latency stays bounded when the network is slower
than the cameras. For each set the worker takes the extrinsics from TF keyed by the images'
``frame_id``, at the set's stamp (or from a calibration file; ``maptr_ros.ros.extrinsics``,
``maptr_ros.ros.stamped_tf``; the BEV frame is the checkpoint's, fixed to ``base_link``)
and, for models that take it, the ``can_bus`` from the ego pose in TF
(``maptr_ros.ros.ego_pose``); the elements get their track ids and, with ``local_map``, go
into the local map (``maptr_ros.ros.element_tracking``). Results go out
as ``maptr_msgs/MapElementArray`` on ``/hd_map/elements`` and RViz markers on
``/hd_map/markers``; ``/diagnostics`` reports rates, per-camera loss, latencies, the set
accounting, where the extrinsics and can_bus come from, and bad input. Input QoS follows the
publishers' offers (``maptr_ros.ros.qos_match``).

A managed (lifecycle) node: configure loads the rig and the model, activate subscribes and
publishes, deactivate stops that and keeps the model, cleanup unloads it; ``autostart``
(the default) runs configure and activate at start-up. The transitions are the
``on_<transition>`` methods; what each builds or tears down is in ``_configure``,
``_activate``, ``_deactivate`` and ``_release``.
"""

from __future__ import annotations

import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from maptr_msgs.msg import MapElementArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from visualization_msgs.msg import MarkerArray

from maptr_ros.camera.bev_frame import describe_bev_frame
from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.camera.rig_calibration import RigCalibration, load_calibration
from maptr_ros.data.calibration_frames import RENDERED_FRAMES
from maptr_ros.errors import MaptrError, first_line, report_error
from maptr_ros.ros.camera_health import CameraHealth
from maptr_ros.ros.camera_input import CameraInput, CameraMessages
from maptr_ros.ros.camera_sync import CameraSet, CameraSynchronizer, FrameRejected
from maptr_ros.ros.cdr import map_elements_cdr, markers_cdr
from maptr_ros.ros.ego_pose import DEFAULT_ODOM_FRAMES, CanBusInput
from maptr_ros.ros.element_tracking import MapTracking, tracking_from_params
from maptr_ros.ros.extrinsics import RigExtrinsics, TfExtrinsics
from maptr_ros.ros.images import InvalidMessageError
from maptr_ros.ros.mailbox import LatestSetMailbox
from maptr_ros.ros.map_inference import MapInference
from maptr_ros.ros.memory import limit_malloc_arenas, start_memory_trace
from maptr_ros.ros.messages import diagnostics_msg, stamp_to_ns
from maptr_ros.ros.node_diagnostics import node_diagnostics
from maptr_ros.ros.node_params import (
    PARAMETERS,
    RUNTIME,
    declare_parameters,
    unknown_parameter_warning,
)
from maptr_ros.ros.qos_match import MatchedSubscription
from maptr_ros.ros.shutdown import shutdown_rclpy, spin_until_done
from maptr_ros.ros.stamped_tf import StampedTf
from maptr_ros.ros.stats import NodeStats, SetCpuTime
from maptr_ros.ros.tf_listener import TransformLookup, tf_listener
from maptr_ros.ros.topics import (
    DIAGNOSTICS_TOPIC,
    ELEMENTS_TOPIC,
    LOCAL_MAP_TOPIC,
    MARKERS_TOPIC,
)
from maptr_ros.runtime.predictor import Predictor, default_checkpoint

NODE_NAME = "mapper"
#: Seconds between re-reads of the input publishers' QoS offers.
QOS_REFRESH_S = 1.0
#: The interpreter's thread switch interval in the node process, seconds.
GIL_SWITCH_INTERVAL_S = 0.0005
#: How long deactivate waits for the camera set in progress, seconds.
DRAIN_TIMEOUT_S = 10.0
#: How long cleanup waits for the worker thread to end, seconds.
WORKER_JOIN_S = 1.5
#: How long the process lives on after the shutdown transition, seconds: the answer to the
#: ``change_state`` request that asked for it is still to be delivered.
SHUTDOWN_GRACE_S = 1.0
#: The synchroniser's attribute for each run-time sync parameter.
_SYNC_ATTRIBUTES = {
    "sync_slop": "slop_s",
    "camera_timeout": "timeout_s",
    "max_stamp_skew": "max_skew_s",
    "min_cameras": "min_cameras",
}

__all__ = ["NODE_NAME", "PARAMETERS", "MapperNode", "main"]


class MapperNode(LifecycleNode):
    """Runs MapTR on synchronized camera sets and publishes the vector map.

    A managed node: constructed, it has its parameters and nothing else (unconfigured);
    ``configure`` loads the rig and the model and creates the publishers and the worker
    (inactive); ``activate`` subscribes to the cameras and publishes (active); ``deactivate``
    stops that and keeps the model; ``cleanup`` unloads it. ``start`` does configure and
    activate at once (the ``autostart`` parameter).
    """

    def __init__(self, predictor_factory=None, context: Context | None = None) -> None:
        super().__init__(
            NODE_NAME, context=context, automatically_declare_parameters_from_overrides=True
        )
        #: The table's parameters given to the node (``cameras`` not given: the model's).
        self._given: set[str] = set()
        for name in declare_parameters(self, self._given):
            self.get_logger().warning(unknown_parameter_warning(name))
        self.autostart: bool = bool(self._param("autostart"))
        self._predictor_factory = predictor_factory or Predictor
        #: Models loaded by this node so far (one per configure; ``/diagnostics``).
        self.model_loads = 0
        #: What the last configure that failed raised (None: none failed).
        self.configure_error: BaseException | None = None
        self._log_configure_errors = True
        #: Done when the node has been shut down (``finalized``): ``main`` then exits.
        self.finalized = Future()
        self._sync_lock = threading.Lock()
        self._clear_configured()
        self._clear_active()
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _param(self, name: str):
        return self.get_parameter(name).value

    def start(self) -> None:
        """Configure and activate now (``autostart``).

        Raises:
            MaptrError: what configure raised (a bad checkpoint, calibration file, cameras);
                the node is left unconfigured.
        """
        self._log_configure_errors = False  # the caller reports it
        try:
            configured = self.trigger_configure() == TransitionCallbackReturn.SUCCESS
        finally:
            self._log_configure_errors = True
        if not configured:
            raise self.configure_error or MaptrError("configure failed")
        self.trigger_activate()

    # lifecycle transitions (the standard lifecycle_msgs services call these) --------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the rig and the model; a failure leaves the node unconfigured, said in one
        line."""
        try:
            self._configure()
        except Exception as exc:  # a bad file must not end the node: it stays unconfigured
            self._release()
            self.configure_error = exc
            if self._log_configure_errors:
                reason = first_line(exc)
                if not isinstance(exc, MaptrError):
                    reason = f"{type(exc).__name__}: {reason}"
                self.get_logger().error(f"configure failed, still unconfigured: {reason}")
            return TransitionCallbackReturn.FAILURE
        self.configure_error = None
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Enable the publishers, subscribe to the cameras, start the timers."""
        super().on_activate(state)  # the lifecycle publishers
        self._activate()
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop taking images and publishing; the model stays loaded."""
        self._deactivate()
        super().on_deactivate(state)
        self.get_logger().info("mapper inactive: model kept, not subscribed, not publishing")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Unload the model and destroy the publishers."""
        self._release()
        self.get_logger().info("mapper unconfigured: model unloaded")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop and unload, from any state; ``main`` then exits."""
        self._deactivate()
        self._release()
        self.get_logger().info("mapper shut down")
        self.finalized.set_result(True)
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition raised: stop and unload, back to unconfigured."""
        self.get_logger().error(f"transition from {state.label} failed: the node is unconfigured")
        self._deactivate()
        self._release()
        return TransitionCallbackReturn.SUCCESS

    # what the transitions do ------------------------------------------------------------

    def _clear_configured(self) -> None:
        """What configure builds, absent (unconfigured)."""
        self.predictor = self.inference = self.rig = None
        self.rig_name = self.model_id = ""
        self.cameras: list[str] = []
        self.stats: NodeStats | None = None
        self.tf: TransformLookup | None = None
        self.extrinsics = self.stamped_tf = self.can_bus = None
        self._mailbox: LatestSetMailbox | None = None
        self._worker: threading.Thread | None = None
        self._publishers: list = []  # made by configure, destroyed by cleanup
        self.elements_pub = self.markers_pub = self.diagnostics_pub = None
        self.tracking: MapTracking | None = None
        self.local_map_pub = None

    def _clear_active(self) -> None:
        """What activate builds, absent (inactive)."""
        self.sync: CameraSynchronizer | None = None
        self.camera_messages: CameraMessages | None = None
        self.health: CameraHealth | None = None
        self.inputs: dict[str, MatchedSubscription] = {}
        self._qos_timer = self._diagnostics_timer = None

    def _configure(self) -> None:
        """Load the rig and the model, check them against each other, create the publishers
        (not publishing until activated) and start the worker.

        Raises:
            MaptrError: a bad checkpoint or calibration file, cameras the model or the rig
                does not have.
        """
        p = self._param
        self.output_frame: str = p("output_frame")
        calibration_file = p("calibration_file")
        rig_file = p("rig") or calibration_file
        # a bad rig file fails before the model loads (the cheap check first)
        file_rig = load_calibration(rig_file) if rig_file else None
        checkpoint = p("checkpoint") or str(default_checkpoint())
        load_start = time.monotonic()
        self.predictor = self._predictor_factory(
            checkpoint,
            device=p("device"),
            precision=p("precision"),
            backend=p("backend"),
            calibration_frames=RENDERED_FRAMES,
        )
        load_s = time.monotonic() - load_start
        self.model_loads += 1
        self.rig, self.rig_name = self._rig(file_rig, rig_file)
        model_cameras = list(self.predictor.config.camera_names)
        self.cameras = list(p("cameras")) if "cameras" in self._given else model_cameras
        self.inference = MapInference(
            self.predictor, self.rig, self.output_frame, p("score_threshold"), p("debug_offset_m")
        )
        self.inference.check_cameras(self.cameras)
        self.model_id = self.inference.model_id

        self.stats = NodeStats(self.cameras)
        self.cpu_per_set = SetCpuTime()
        self._geometry_sources(calibration_file)
        self.tracking = tracking_from_params(p, self.tf, self._report, self.rig.T_base_from_bev)
        self._mailbox = LatestSetMailbox()

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.elements_pub = self._publisher(MapElementArray, ELEMENTS_TOPIC, reliable)
        self.markers_pub = self._publisher(MarkerArray, MARKERS_TOPIC, reliable)
        self.diagnostics_pub = self._publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        if self.tracking is not None and self.tracking.local_map is not None:
            self.local_map_pub = self._publisher(MapElementArray, LOCAL_MAP_TOPIC, reliable)
        self._worker = threading.Thread(
            target=self._run_worker, args=(self._mailbox,), name="maptr-worker", daemon=True
        )
        self._worker.start()
        self.get_logger().info(
            f"mapper configured: model {self.model_id} on "
            f"{getattr(self.predictor, 'device', '?')} loaded in {load_s:.1f} s "
            f"(model loads: {self.model_loads})"
        )
        int8_calibration = getattr(self.predictor, "int8_calibration", None)
        if int8_calibration:
            self.get_logger().info(f"int8 backbone and neck: {int8_calibration}")

    def _publisher(self, msg_type: type, topic: str, qos: QoSProfile | int):
        """A lifecycle publisher (publishes only while active), destroyed by cleanup."""
        publisher = self.create_lifecycle_publisher(msg_type, topic, qos)
        self._publishers.append(publisher)
        return publisher

    def _activate(self) -> None:
        """A fresh synchroniser and camera health, the camera subscriptions and the timers."""
        p = self._param
        with self._sync_lock:
            self.sync = CameraSynchronizer(
                self.cameras,
                slop_s=p("sync_slop"),
                timeout_s=p("camera_timeout"),
                max_skew_s=p("max_stamp_skew"),
                min_cameras=p("min_cameras"),
            )
        config = self.predictor.config
        self.camera_messages = CameraMessages(
            CameraInput(self.rig, config.input_size, config.resize_filter),
            self.sync,
            self._sync_lock,
        )
        self.health = CameraHealth(self.cameras)
        if self.tracking is not None:
            self.tracking.reset()  # tracks from before a deactivation are stale
        self.inputs = self._subscribe_inputs()
        self._qos_timer = self.create_timer(QOS_REFRESH_S, self._refresh_qos)
        self._diagnostics_timer = self.create_timer(
            p("diagnostics_period"), self._publish_diagnostics
        )
        self.get_logger().info(
            f"mapper ready: model {self.model_id} on {getattr(self.predictor, 'device', '?')}, "
            f"cameras {', '.join(self.cameras)} ({p('input_type')} images, input_qos "
            f"{p('input_qos')}), extrinsics from {self.extrinsics_source} ({self.tf.backend}), "
            f"output {ELEMENTS_TOPIC} in {self.output_frame}; {self.rig_name}, BEV "
            f"frame {describe_bev_frame(self.rig.bev)}"
        )

    def _deactivate(self) -> None:
        """Unsubscribe, stop the timers, drop the set waiting and let the worker finish the
        one in progress (its map still goes out). Does nothing when not active."""
        for subscription in self.inputs.values():
            subscription.close()
        for timer in (self._qos_timer, self._diagnostics_timer):
            if timer is not None:
                self.destroy_timer(timer)
        if self._mailbox is not None and not self._mailbox.drain(DRAIN_TIMEOUT_S):
            self.get_logger().warning(
                f"the camera set in progress did not finish within {DRAIN_TIMEOUT_S:.0f} s: "
                "its map is not published"
            )
        with self._sync_lock:
            self._clear_active()

    def _release(self) -> None:
        """Stop the worker, destroy the publishers and TF listener, drop the model. Does
        nothing when unconfigured."""
        if self._mailbox is not None:
            self._mailbox.close()
        if self._worker is not None:
            self._worker.join(timeout=WORKER_JOIN_S)
        for publisher in self._publishers:
            self.destroy_lifecycle_publisher(publisher)
        if self.tf is not None:
            self.tf.close()
        self._clear_configured()

    def _rig(self, file_rig: RigCalibration | None, rig_file: str) -> tuple[RigCalibration, str]:
        """The rig (camera names, fallback intrinsics and mountings) and how messages name
        it: the file's (``rig``, else ``calibration_file``), else the checkpoint's; its BEV
        frame is always the checkpoint's (the frame the model predicts in)."""
        if file_rig is not None:
            rig, name = file_rig, f"rig file {rig_file}"
        else:
            rig = self.predictor.rig
            name = "nuScenes rig" if rig.camera_names == CAMERA_NAMES else "checkpoint's rig"
        return rig.with_bev(self.predictor.bev_frame), name

    def _geometry_sources(self, calibration_file: str) -> None:
        """TF, where the extrinsics come from, and the can_bus input (models that take it)."""
        self.tf = tf_listener(self)
        tf_timeout = self._param("tf_timeout")
        self.stamped_tf = StampedTf(self.tf, tf_timeout, self._report)
        self.extrinsics: RigExtrinsics | TfExtrinsics
        if calibration_file:
            self.extrinsics_source = f"calibration file {calibration_file}"
            self.extrinsics = RigExtrinsics(
                self.rig, self._report, self.extrinsics_source, self.output_frame, self.stamped_tf
            )
        else:
            self.extrinsics_source = "tf"
            self.extrinsics = TfExtrinsics(
                self.stamped_tf, self.rig, self.output_frame, self._report, self.rig_name
            )
        self.can_bus: CanBusInput | None = None
        if self.inference.uses_can_bus:
            odom_frame = self._param("odom_frame")
            odom_frames = (odom_frame,) if odom_frame else DEFAULT_ODOM_FRAMES
            self.can_bus = CanBusInput(
                self.tf, self.rig.frame_id, odom_frames, self._report, tf_timeout
            )

    def _subscribe_inputs(self) -> dict[str, MatchedSubscription]:
        """Image and CameraInfo subscriptions of every camera, keyed ``image_<camera>`` and
        ``info_<camera>``."""
        p = self._param
        input_type = p("input_type")  # the image decoder of every camera, chosen here
        compressed = input_type == "compressed"
        pattern = p("compressed_topic") if compressed else p("image_topic")
        image_type = CompressedImage if compressed else Image
        inputs = {}
        for camera in self.cameras:
            inputs[f"info_{camera}"] = MatchedSubscription(
                self,
                CameraInfo,
                p("camera_info_topic").format(camera=camera),
                lambda msg, c=camera: self._on_camera_info(c, msg),
                p("input_qos"),
            )
            inputs[f"image_{camera}"] = MatchedSubscription(
                self,
                image_type,
                pattern.format(camera=camera),
                lambda msg, c=camera: self._on_image(c, msg, input_type),
                p("input_qos"),
            )
        return inputs

    def _refresh_qos(self) -> None:
        for subscription in self.inputs.values():
            change = subscription.refresh()
            if change is not None:
                self.stats.count("qos_changes")
                self.get_logger().info(change)

    # parameters -------------------------------------------------------------------------

    def _check_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate run-time changes (ranges and read-only flags are checked by rclpy)."""
        # configured: the cameras in use; unconfigured: those given (else the model's, unknown)
        cameras = len(self.cameras)
        if not cameras and "cameras" in self._given:
            cameras = len(self._param("cameras"))
        for param in params:
            if param.name == "min_cameras" and cameras and int(param.value) > cameras:
                reason = f"min_cameras {param.value} is more than the {cameras} cameras"
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        """Put run-time changes into effect (from the next camera set on; what is not built
        yet, unconfigured or inactive, reads them when it is)."""
        for param in params:
            name, value = param.name, param.value
            if name not in RUNTIME:
                continue
            if name == "score_threshold" and self.inference is not None:
                self.inference.score_threshold = float(value)
            elif name == "debug_offset_m" and self.inference is not None:
                self.inference.debug_offset_m = float(value)
            elif name in _SYNC_ATTRIBUTES:
                with self._sync_lock:
                    if self.sync is not None:
                        setattr(self.sync, _SYNC_ATTRIBUTES[name], value)
            elif name == "diagnostics_period" and self._diagnostics_timer is not None:
                self.destroy_timer(self._diagnostics_timer)
                self._diagnostics_timer = self.create_timer(
                    float(value), self._publish_diagnostics
                )
            self.get_logger().info(f"parameter {name} is now {value!r}")

    # callbacks --------------------------------------------------------------------------

    def _warn(self, kind: str, text: str) -> None:
        self.stats.count(kind)
        self.get_logger().warning(f"{text} (dropped)", throttle_duration_sec=5.0)

    def _report(self, kind: str, message: str) -> None:
        """A change of where extrinsics or can_bus come from (said once per change)."""
        if kind.endswith("_from_tf"):
            self.get_logger().info(message)
        else:
            self.get_logger().warning(message)

    def _on_camera_info(self, camera: str, msg: CameraInfo) -> None:
        try:
            self.camera_messages.on_camera_info(camera, msg)
        except InvalidMessageError as exc:
            self._warn(exc.kind, f"{camera}: {exc}")

    def _on_image(self, camera: str, msg: Image | CompressedImage, input_type: str) -> None:
        cpu_start_ns = time.thread_time_ns()
        received_ns = time.monotonic_ns()
        self.stats.count_image(camera)
        stamp_ns = stamp_to_ns(msg.header.stamp)
        self.health.on_image(camera, stamp_ns, received_ns)
        try:
            camera_set = self.camera_messages.on_image(camera, msg, received_ns, input_type)
        except (InvalidMessageError, FrameRejected) as exc:
            self._warn(exc.kind, f"{camera}: {exc}")
            return
        callback_cpu_ns = time.thread_time_ns() - cpu_start_ns
        self.cpu_per_set.add_image(camera, stamp_ns, callback_cpu_ns)
        if camera_set is None:
            return
        self.cpu_per_set.complete(camera_set, callback_cpu_ns)
        if camera_set.missing:
            self.stats.count("sets_with_missing_cameras")
            self.get_logger().warning(
                f"cameras {', '.join(camera_set.missing)} silent for more than "
                f"{self.sync.timeout_s:.2f} s: running with {len(camera_set.frames)} cameras",
                throttle_duration_sec=5.0,
            )
        self._mailbox.put(camera_set)

    # inference --------------------------------------------------------------------------

    def _run_worker(self, mailbox: LatestSetMailbox) -> None:
        """The worker thread, from configure to cleanup: runs the sets of ``mailbox``."""
        while True:
            camera_set, queued_ms = mailbox.take()
            if camera_set is None:
                return
            try:
                self._process(camera_set, queued_ms)
            except Exception as exc:  # a failure on one set must not stop the node
                mailbox.done(ok=False)
                self.get_logger().error(
                    f"inference failed: {type(exc).__name__}: {exc}", throttle_duration_sec=5.0
                )
            else:
                mailbox.done(ok=True)

    def _process(self, camera_set: CameraSet, queued_ms: float = 0.0) -> None:
        cpu_start_ns = time.thread_time_ns()
        extrinsics = self.extrinsics.resolve(camera_set.frames, camera_set.stamp_ns)
        can_bus = None if self.can_bus is None else self.can_bus.vector(camera_set.stamp_ns)
        out = self.inference.run(camera_set, extrinsics, can_bus)
        if self.tracking is not None:
            out = self.tracking.track(out)
        # Serialised here from arrays (maptr_ros.ros.cdr): rclpy messages would cost one
        # Python object per point, and converting them back to C as much again.
        self.elements_pub.publish(map_elements_cdr(out))
        if self.local_map_pub is not None and (local := self.tracking.local_map_output(out)):
            self.local_map_pub.publish(map_elements_cdr(local))
        if self.markers_pub.get_subscription_count() > 0:  # RViz markers only for listeners
            self.markers_pub.publish(markers_cdr(out))
        newest_arrival = max(f.received_ns for f in camera_set.frames)
        end_to_end_ms = (time.monotonic_ns() - newest_arrival) * 1e-6
        self.stats.record_result(out.inference_ms, end_to_end_ms, queued_ms)
        worker_cpu_ns = time.thread_time_ns() - cpu_start_ns - self.inference.last_predict_cpu_ns
        images_cpu_ns, completing_cpu_ns = self.cpu_per_set.take(camera_set.stamp_ns)
        self.stats.record_node_cpu(
            (worker_cpu_ns + images_cpu_ns) * 1e-6, (worker_cpu_ns + completing_cpu_ns) * 1e-6
        )

    # diagnostics ------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        stamp_ns = self.get_clock().now().nanoseconds
        values, problems = node_diagnostics(self)
        level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        text = "; ".join(problems) or "ok"
        name = f"{NODE_NAME}: map inference"
        self.diagnostics_pub.publish(diagnostics_msg(stamp_ns, name, values, level, text))

    def destroy_node(self) -> None:
        """Stop the worker (it finishes the set in progress) and destroy the node."""
        self._deactivate()
        self._release()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Console script ``mapper`` (``ros2 run maptr_ros mapper``): configured and active at
    once (``autostart``), or waiting for lifecycle transitions; it exits when shut down."""
    # The worker's Python (between torch kernels) holds the GIL for up to a switch interval
    # whenever the executor wants it; at Python's default 5 ms, 60 images/s of callbacks
    # starve and the subscriptions' histories overflow. 0.5 ms keeps them served.
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    limit_malloc_arenas()  # before rclpy's and the worker's threads
    argv = sys.argv if args is None else args
    unknown = remove_ros_args(argv)[1:]
    if unknown:
        message = (
            f"unrecognized arguments: {' '.join(unknown)} (parameters go after --ros-args -p)"
        )
        sys.exit(report_error(NODE_NAME, MaptrError(message)))
    rclpy.init(args=argv)
    executor = SingleThreadedExecutor()  # before the node: a signal may come any time after
    try:
        node = MapperNode()
        start_memory_trace(node.get_logger().info)
        if node.autostart:
            node.start()
    except KeyboardInterrupt:  # interrupted while loading the model
        shutdown_rclpy()
        return
    except MaptrError as exc:  # start-up errors: one clear line, no traceback
        if not rclpy.ok():  # SIGTERM while starting: a shutdown, not an error
            return
        report_error(NODE_NAME, exc)
        shutdown_rclpy()
        sys.exit(1)
    except Exception:
        if not rclpy.ok():  # SIGTERM while starting: a shutdown, not an error
            return
        raise
    try:
        executor.add_node(node)
        spin_until_done(executor, node.finalized)
        if node.finalized.done():  # shut down through lifecycle_msgs: answer, then exit
            executor.spin_until_future_complete(Future(), timeout_sec=SHUTDOWN_GRACE_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # a signal shut the context down between the node's start and the spin: a shutdown
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        shutdown_rclpy()
