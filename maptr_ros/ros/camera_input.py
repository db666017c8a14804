"""Camera messages in: the one path that the live node and the bag tools share.

``CameraInput`` turns an ``Image`` or ``CompressedImage`` into a ``CameraFrame`` (decoded,
validated, with the camera matrix of the size it was calibrated at, from ``CameraInfo`` or
the rig); ``CameraMessages`` adds the synchroniser, so that a message goes in and, now and
then, a ``CameraSet`` comes out. Free of rclpy, so the offline runner forms exactly the sets
the node forms.

Intrinsics are never rescaled here: a frame keeps its camera's calibrated matrix and size,
and the network's one projection rule (``maptr_ros.camera.preprocess.lidar2img_matrix``)
maps them to the network's image. A camera sent raw or compressed (a JPEG decoded at a
reduced size) therefore reaches the network with the same ``lidar2img``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from maptr_ros.camera.preprocess import jpeg_reduction, network_image_size
from maptr_ros.camera.rig_calibration import RigCalibration
from maptr_ros.ros.camera_sync import CameraFrame, CameraSet, CameraSynchronizer
from maptr_ros.ros.images import InvalidMessageError, image_decoder, intrinsics_from_camera_info
from maptr_ros.ros.messages import stamp_to_ns


class CameraInput:
    """Decodes camera messages for the network, with intrinsics from CameraInfo or the rig.

    Args:
        rig: the calibration (extrinsics, and intrinsics used until a CameraInfo arrives).
        input_size: the network's ``(H, W)`` input, to pick the JPEG decode reduction.
        resize_filter: the network's ``resize_filter``: the reduction is one its resize
            chain allows (``maptr_ros.camera.preprocess.jpeg_reduction``), so a JPEG reaches
            the network as its full decode would.
    """

    def __init__(
        self, rig: RigCalibration, input_size: Sequence[int], resize_filter: str = "area"
    ) -> None:
        self.rig = rig
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.resize_filter = resize_filter
        self._camera_info: dict[str, tuple[np.ndarray, int, int]] = {}

    def on_camera_info(self, camera: str, msg: Any) -> None:
        """Keep a camera's intrinsics; raises InvalidMessageError for a bad CameraInfo."""
        self._camera_info[camera] = intrinsics_from_camera_info(msg)

    def frame(
        self, camera: str, msg: Any, received_ns: int, input_type: str = "raw"
    ) -> CameraFrame:
        """A ``CameraFrame`` of an ``Image`` (``input_type`` ``raw``) or ``CompressedImage``
        (``compressed``); InvalidMessageError if bad.

        The input type is the subscription's (the node's ``input_type`` parameter, a bag
        topic's message type), never guessed from the message. The header's ``frame_id``
        goes with the frame: where the camera is, is the extrinsics' business
        (``maptr_ros.ros.extrinsics``), not a reason to drop it.
        """
        decode = image_decoder(input_type)
        if camera not in self.rig.cameras:
            msg_ = f"camera {camera!r} is not in the calibration"
            raise InvalidMessageError("unknown_camera", msg_)
        image = decode(msg, self._jpeg_reduction(camera))
        intrinsics, width, height = self._calibration(camera)
        self._check_aspect(camera, image, width, height)
        stamp_ns = stamp_to_ns(msg.header.stamp)
        frame_id = str(msg.header.frame_id)
        return CameraFrame(
            camera, stamp_ns, image, intrinsics, received_ns, frame_id, (width, height)
        )

    def _calibration(self, camera: str) -> tuple[np.ndarray, int, int]:
        """A camera's matrix and the ``(width, height)`` it refers to: its latest CameraInfo,
        else the calibration file's; InvalidMessageError when neither has one."""
        if camera in self._camera_info:
            return self._camera_info[camera]
        calib = self.rig.cameras[camera]
        if calib.intrinsics is None:
            msg = f"{camera}: no CameraInfo received yet and none in the calibration file"
            raise InvalidMessageError("no_camera_info", msg)
        return calib.camera_matrix, calib.width, calib.height

    def _jpeg_reduction(self, camera: str) -> int:
        """The JPEG decode reduction whose decode enters the network's resize chain."""
        try:
            _, width, height = self._calibration(camera)
        except InvalidMessageError:
            return 1
        size = network_image_size((width, height), self.input_size)
        return jpeg_reduction((width, height), size, self.resize_filter)

    @staticmethod
    def _check_aspect(camera: str, image: np.ndarray, full_w: int, full_h: int) -> None:
        """InvalidMessageError unless the image has its CameraInfo's aspect ratio."""
        height, width = image.shape[:2]
        if abs(height - full_h * width / full_w) > 1.5 + 0.01 * height:  # reduced JPEGs round
            msg = (
                f"{camera}: image {width}x{height} does not match the aspect of its "
                f"CameraInfo ({full_w}x{full_h})"
            )
            raise InvalidMessageError("bad_size", msg)


class CameraMessages:
    """A rig's camera messages into camera sets: ``CameraInfo`` keeps a camera's intrinsics,
    an image becomes a ``CameraFrame`` (``CameraInput``) and goes to the synchroniser.

    Args:
        camera_input: decodes and validates the messages.
        sync: forms the sets.
        lock: held while the synchroniser takes a frame (the node shares it with the threads
            that read the synchroniser's state); None: no lock.

    The methods raise ``InvalidMessageError`` (a message that cannot be used) and
    ``FrameRejected`` (a frame the synchroniser will not take); both carry a ``kind`` for the
    diagnostics counters.
    """

    def __init__(
        self,
        camera_input: CameraInput,
        sync: CameraSynchronizer,
        lock: contextlib.AbstractContextManager[Any] | None = None,
    ) -> None:
        self.camera_input = camera_input
        self.sync = sync
        self._lock = lock if lock is not None else contextlib.nullcontext()

    def on_camera_info(self, camera: str, msg: Any) -> None:
        """Keep a camera's intrinsics."""
        self.camera_input.on_camera_info(camera, msg)

    def on_image(
        self, camera: str, msg: Any, received_ns: int, input_type: str = "raw"
    ) -> CameraSet | None:
        """Decode an image of ``input_type`` (``CameraInput.frame``) and give it to the
        synchroniser; the set it completes, if any."""
        frame = self.camera_input.frame(camera, msg, received_ns, input_type)
        with self._lock:
            return self.sync.add(frame)

    def on_message(
        self, camera: str, kind: str, msg: Any, received_ns: int, input_type: str = "raw"
    ) -> CameraSet | None:
        """``on_camera_info`` or ``on_image`` by ``kind`` (``info`` or ``image``, as
        ``maptr_ros.ros.topics.parse_camera_topic`` names a topic); ``input_type`` of an
        image as in ``CameraInput.frame``."""
        if kind == "info":
            self.on_camera_info(camera, msg)
            return None
        return self.on_image(camera, msg, received_ns, input_type)
