"""The per-message work shared by the live node and the offline bag runner.

``CameraInput`` turns camera messages into ``CameraFrame`` s (decode, validate, intrinsics
for the decoded size); ``MapInference`` runs the predictor on a ``CameraSet`` (with the set's
extrinsics and, for models that take it, the ``can_bus``) and builds the output
``MapElementArray``. Both are free of rclpy, so the offline path gives exactly what the
node publishes.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from maptr_msgs.msg import MapElementArray

from maptr_ros.calibration import CalibrationError, RigCalibration
from maptr_ros.elements import MapElement
from maptr_ros.ros.camera_sync import CameraFrame, CameraSet
from maptr_ros.ros.extrinsics import SetExtrinsics
from maptr_ros.ros.images import (
    InvalidMessageError,
    compressed_image_to_rgb,
    intrinsics_from_camera_info,
    raw_image_to_rgb,
)
from maptr_ros.ros.messages import elements_to_msg, stamp_to_ns


class CameraInput:
    """Decodes camera messages for the network, with intrinsics from CameraInfo or the rig.

    Args:
        rig: the calibration (extrinsics, and intrinsics used until a CameraInfo arrives).
        input_size: the network's ``(H, W)`` input, to pick the JPEG decode reduction.
    """

    def __init__(self, rig: RigCalibration, input_size: Sequence[int]) -> None:
        self.rig = rig
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self._camera_info: dict[str, tuple[np.ndarray, int, int]] = {}

    def on_camera_info(self, camera: str, msg: Any) -> None:
        """Keep a camera's intrinsics; raises InvalidMessageError for a bad CameraInfo."""
        self._camera_info[camera] = intrinsics_from_camera_info(msg)

    def frame(self, camera: str, msg: Any, received_ns: int) -> CameraFrame:
        """A ``CameraFrame`` of an ``Image`` or ``CompressedImage``; InvalidMessageError if bad.

        The header's ``frame_id`` goes with the frame: where the camera is, is the
        extrinsics' business (``maptr_ros.ros.extrinsics``), not a reason to drop it.
        """
        if camera not in self.rig.cameras:
            msg_ = f"camera {camera!r} is not in the calibration"
            raise InvalidMessageError("unknown_camera", msg_)
        if hasattr(msg, "format"):
            image = compressed_image_to_rgb(msg, self._jpeg_reduction(camera))
        else:
            image = raw_image_to_rgb(msg)
        intrinsics = self._intrinsics(camera, image.shape[1], image.shape[0])
        stamp_ns = stamp_to_ns(msg.header.stamp)
        frame_id = str(msg.header.frame_id)
        return CameraFrame(camera, stamp_ns, image, intrinsics, received_ns, frame_id)

    def _full_size(self, camera: str) -> tuple[np.ndarray, int, int]:
        if camera in self._camera_info:
            return self._camera_info[camera]
        calib = self.rig.cameras[camera]
        if calib.intrinsics is None:
            msg = f"{camera}: no CameraInfo received yet and none in the calibration file"
            raise InvalidMessageError("no_camera_info", msg)
        return calib.camera_matrix, calib.width, calib.height

    def _jpeg_reduction(self, camera: str) -> int:
        """The largest JPEG decode reduction that still leaves at least the network's size."""
        try:
            _, width, height = self._full_size(camera)
        except InvalidMessageError:
            return 1
        # the predictor scales an image by s to fit the input; decoding at 1/r loses nothing
        # the network sees while r <= 1/s
        scale = min(self.input_size[1] / width, self.input_size[0] / height)
        for reduction in (8, 4, 2):
            if reduction * scale <= 1.0:
                return reduction
        return 1

    def _intrinsics(self, camera: str, width: int, height: int) -> np.ndarray:
        """The camera matrix for an image of ``width`` x ``height`` pixels."""
        k, full_w, full_h = self._full_size(camera)
        sx, sy = width / full_w, height / full_h
        if abs(height - full_h * sx) > 1.5 + 0.01 * height:  # reduced JPEGs round up a pixel
            msg = (
                f"{camera}: image {width}x{height} does not match the aspect of its "
                f"CameraInfo ({full_w}x{full_h})"
            )
            raise InvalidMessageError("bad_size", msg)
        scaled = k.copy()
        scaled[0] *= sx
        scaled[1] *= sy
        # pixel centres: (u' + 0.5) = (u + 0.5) * s
        scaled[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        scaled[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return scaled


class MapInference:
    """Runs the predictor on camera sets and builds the ``MapElementArray`` to publish.

    Args:
        predictor: a ``maptr_ros.predictor.Predictor``.
        rig: the calibration used when ``run`` is given no extrinsics; the output is then in
            ``rig.frame_id`` coordinates.
        output_frame: the ``frame_id`` written into the output header.
        score_threshold: elements scoring less are left out.
        debug_offset_m: shift every output point forward (for regression-check tests).
    """

    def __init__(
        self,
        predictor: Any,
        rig: RigCalibration,
        output_frame: str = "base_link",
        score_threshold: float = 0.3,
        debug_offset_m: float = 0.0,
    ) -> None:
        self.predictor = predictor
        self.rig = rig
        self.output_frame = output_frame
        self.score_threshold = float(score_threshold)
        self.debug_offset_m = float(debug_offset_m)
        self.model_cameras = list(predictor.config.camera_names)
        self.model_id = str(getattr(predictor, "model_id", "maptr"))
        self.rig_extrinsics = SetExtrinsics(
            {c: rig.T_camera_from_bev(c) for c in self.model_cameras if c in rig.cameras},
            rig.T_base_from_bev,
        )

    @property
    def uses_can_bus(self) -> bool:
        """Whether the model takes the ``can_bus`` input (models converted from MapTR's)."""
        return bool(getattr(self.predictor, "uses_can_bus", False))

    def check_cameras(self, cameras: Sequence[str]) -> None:
        """Raise CalibrationError unless every camera is known to the rig and the model."""
        unknown = [c for c in cameras if c not in self.model_cameras]
        if unknown:
            msg = f"cameras {', '.join(unknown)} are not cameras of the model {self.model_cameras}"
            raise CalibrationError(msg)
        uncalibrated = [c for c in cameras if c not in self.rig.cameras]
        if uncalibrated:
            msg = f"cameras {', '.join(uncalibrated)} are not in the calibration"
            raise CalibrationError(msg)

    def run(
        self,
        camera_set: CameraSet,
        extrinsics: SetExtrinsics | None = None,
        can_bus: np.ndarray | None = None,
    ) -> MapElementArray:
        """The map for one camera set, as the message the node publishes.

        Args:
            camera_set: the synchronized images.
            extrinsics: the set's geometry (from TF); None: the rig's.
            can_bus: ``(18,)`` ego pose and motion (``maptr_ros.can_bus``), passed to models
                that take it (``uses_can_bus``) and ignored for the others.
        """
        geometry = self.rig_extrinsics if extrinsics is None else extrinsics
        by_camera = {f.camera: f for f in camera_set.frames}
        images, intrinsics, T_camera_from_bev = [], [], []
        for camera in self.model_cameras:
            frame = by_camera.get(camera)
            images.append(None if frame is None else frame.image)
            intrinsics.append(np.eye(3) if frame is None else frame.intrinsics)
            T = geometry.T_camera_from_bev.get(camera)
            if T is None:
                T = self.rig_extrinsics.T_camera_from_bev.get(camera, np.eye(4))
            T_camera_from_bev.append(T)
        camera_mask = np.array([c in by_camera for c in self.model_cameras])
        extra = {}
        if can_bus is not None and self.uses_can_bus:
            extra["can_bus"] = np.asarray(can_bus, dtype=np.float64)
        start = time.perf_counter()
        elements = self.predictor.predict(
            images,
            intrinsics,
            T_camera_from_bev,
            camera_mask,
            score_threshold=self.score_threshold,
            **extra,
        )
        inference_ms = (time.perf_counter() - start) * 1e3
        if self.debug_offset_m:
            shift = np.array([0.0, self.debug_offset_m])  # BEV y is base_link x (forward)
            elements = [
                MapElement(e.class_id, e.pts_bev + shift, e.score, e.closed) for e in elements
            ]
        return elements_to_msg(
            elements,
            geometry.T_output_from_bev,
            camera_set.stamp_ns,
            self.output_frame,
            self.model_id,
            camera_set.cameras,
            inference_ms,
        )
