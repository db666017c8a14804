"""The map of a camera set: the predictor on the set's images and geometry, and the
``OutputMap`` the node publishes (the offline bag runner writes the same bytes).

Free of rclpy, so the offline path gives exactly what the node publishes.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from maptr_ros.camera.rig_calibration import CalibrationError, RigCalibration
from maptr_ros.elements import SCORE_THRESHOLD, MapElement
from maptr_ros.ros.camera_sync import CameraSet
from maptr_ros.ros.extrinsics import SetExtrinsics
from maptr_ros.ros.messages import OutputMap, output_map
from maptr_ros.runtime.predictor import CameraView, Predictor


class MapInference:
    """Runs the predictor on camera sets and builds the ``OutputMap`` to publish.

    Args:
        predictor: the network.
        rig: the calibration used when ``run`` is given no extrinsics; the output is then in
            ``rig.frame_id`` coordinates.
        output_frame: the ``frame_id`` written into the output header.
        score_threshold: elements scoring less are left out.
        debug_offset_m: shift every output point forward (for regression-check tests).
    """

    def __init__(
        self,
        predictor: Predictor,
        rig: RigCalibration,
        output_frame: str = "base_link",
        score_threshold: float = SCORE_THRESHOLD,
        debug_offset_m: float = 0.0,
    ) -> None:
        self.predictor = predictor
        self.last_predict_cpu_ns = 0
        self.rig = rig
        self.output_frame = output_frame
        self.score_threshold = float(score_threshold)
        self.debug_offset_m = float(debug_offset_m)
        self.model_cameras = list(predictor.config.camera_names)
        self.model_id = predictor.model_id
        self.rig_extrinsics = SetExtrinsics(
            {c: rig.T_camera_from_bev(c) for c in self.model_cameras if c in rig.cameras},
            rig.T_base_from_bev,
        )

    @property
    def uses_can_bus(self) -> bool:
        """Whether the model takes the ``can_bus`` input (models converted from MapTR's)."""
        return self.predictor.uses_can_bus

    def check_cameras(self, cameras: Sequence[str]) -> None:
        """Raise CalibrationError unless every camera is known to the rig and the model."""
        unknown = [c for c in cameras if c not in self.model_cameras]
        if unknown:
            msg = (
                f"cameras {', '.join(unknown)} are not cameras of the model "
                f"{self.model_cameras}: give a model trained for this rig (maptr-train --rig "
                "RIG.yaml, docs/training.md), or name the model's cameras"
            )
            raise CalibrationError(msg)
        uncalibrated = [c for c in cameras if c not in self.rig.cameras]
        if uncalibrated:
            msg = (
                f"cameras {', '.join(uncalibrated)} are not in the rig "
                f"({', '.join(self.rig.cameras)}): add them to the rig file"
            )
            raise CalibrationError(msg)

    def run(
        self,
        camera_set: CameraSet,
        extrinsics: SetExtrinsics | None = None,
        can_bus: np.ndarray | None = None,
    ) -> OutputMap:
        """The map for one camera set, as the node publishes it.

        Args:
            camera_set: the synchronized images.
            extrinsics: the set's geometry (from TF); None: the rig's.
            can_bus: ``(18,)`` ego pose and motion (``maptr_ros.can_bus``), passed to models
                that take it (``uses_can_bus``) and ignored for the others.
        """
        geometry = self.rig_extrinsics if extrinsics is None else extrinsics
        views = {}
        for frame in camera_set.frames:
            T = geometry.T_camera_from_bev.get(frame.camera)
            if T is None:
                T = self.rig_extrinsics.T_camera_from_bev.get(frame.camera, np.eye(4))
            views[frame.camera] = CameraView(frame.image, frame.intrinsics, T, frame.camera_size)
        vector = None
        if can_bus is not None and self.uses_can_bus:
            vector = np.asarray(can_bus, dtype=np.float64)
        start = time.perf_counter()
        cpu_start_ns = time.thread_time_ns()
        elements = self.predictor.predict(views, self.score_threshold, vector)
        #: This thread's CPU time in the network (its share of the inference), for the
        #: node's own CPU time per set (``NodeStats.record_node_cpu``).
        self.last_predict_cpu_ns = time.thread_time_ns() - cpu_start_ns
        inference_ms = (time.perf_counter() - start) * 1e3
        if self.debug_offset_m:
            shift = np.array([0.0, self.debug_offset_m])  # BEV y is base_link x (forward)
            elements = [
                MapElement(e.class_id, e.pts_bev + shift, e.score, e.closed) for e in elements
            ]
        return output_map(
            elements,
            geometry.T_output_from_bev,
            camera_set.stamp_ns,
            self.output_frame,
            self.model_id,
            camera_set.cameras,
            inference_ms,
        )
